"""Width-depth calibration of a simulated brush, and the width -> tip-height maps that the
/s protocol uses to turn a Centerline's widths into a vertical-brush Trajectory.

Procedure (CalliRewrite's, done on our brush): draw straight lines at fixed press depths,
measure each line's width on the ink, make the widths monotone in depth (isotonic, by a
running maximum) and fit a monotone piecewise-linear map width -> tip height z (mm,
z < 0 is press depth).

Two maps are offered:

* ``"sim"`` (the default): fitted on our default brush; its table is stored in
  :data:`DEFAULT_SIM_TABLE` and regenerated with
  ``python -m callibench.sim.calibration --write`` (which also writes the table and plot
  under ``docs/``).
* ``"callirewrite"``: the shape of CalliRewrite's published piecewise-linear z(r) for a
  real brush (r = width / 2), with its z zero moved to first contact at their smallest
  measured radius (0.125 mm) and its radius axis scaled by our widest calibrated stroke over
  their 9 mm. An approximation: their brush, paper and ink are not ours.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..canvas import Canvas
from .params import BrushParams
from .scenes import straight_stroke
from .simulator import simulate_batch

__all__ = [
    "WidthDepthMap",
    "measure_width_depth",
    "fit_width_map",
    "callirewrite_map",
    "width_map",
    "DEFAULT_SIM_TABLE",
]

# CalliRewrite's fitted curve (its repository's calibration code): z(r) piecewise linear in
# the brush radius r (mm) with segments ending at these radii, these slopes, and through
# these points; z = -6 mm beyond 4.5 mm, then lowered by 0.9 mm.
_CR_R_END = (0.773, 1.781, 2.459, 4.5)
_CR_SLOPE = (-5.970, -1.538, -6.028, -2.378)
_CR_ANCHOR = ((0.773, 4.350), (1.781, 2.798), (2.459, -1.285))
_CR_R_MIN = 0.125  # their smallest measured radius: first contact
_CR_WIDEST_MM = 9.0
_CR_OFFSET = -0.9

# Measured by ``python -m callibench.sim.calibration --write`` on BrushParams() with seed 0,
# vertical brush, 20 mm/s at 100 Hz: press depth (mm) -> stroke width (mm).
DEFAULT_SIM_TABLE: dict[str, list[float]] = {
    "depth_mm": [0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0],
    "width_mm": [0.4849, 1.1278, 1.2365, 1.5021, 1.8598, 2.3833, 2.7378, 3.3373, 3.9044, 4.551, 5.9427, 7.9012, 10.5424, 14.2273],
}


@dataclass(frozen=True)
class WidthDepthMap:
    """A monotone piecewise-linear map from stroke width (mm) to tip height z (mm).

    Attributes:
        name: "sim" or "callirewrite" (or a user's name).
        width_mm: (K,) strictly increasing knot widths, mm.
        z_mm: (K,) non-increasing tip heights at the knots, mm (negative = pressed in).
        note: where the map comes from.
    Widths below the first knot give the first height (first contact); above the last, the last.
    """

    name: str
    width_mm: tuple[float, ...]
    z_mm: tuple[float, ...]
    note: str = ""

    def __post_init__(self) -> None:
        w, z = np.asarray(self.width_mm, float), np.asarray(self.z_mm, float)
        if w.ndim != 1 or w.shape != z.shape or len(w) < 2:
            raise ValueError("WidthDepthMap needs width_mm and z_mm of the same length >= 2")
        if np.any(np.diff(w) <= 0) or np.any(np.diff(z) > 0):
            raise ValueError("WidthDepthMap knots must have increasing widths and non-increasing heights")

    def __call__(self, width_mm: np.ndarray | float) -> np.ndarray:
        """Tip height z (mm) for stroke widths (mm), any shape."""
        return np.interp(np.asarray(width_mm, float), self.width_mm, self.z_mm)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "width_mm": list(self.width_mm), "z_mm": list(self.z_mm), "note": self.note}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "WidthDepthMap":
        return cls(str(d["name"]), tuple(map(float, d["width_mm"])), tuple(map(float, d["z_mm"])), str(d.get("note", "")))


def measure_width_depth(
    depths_mm: Sequence[float],
    params: BrushParams = BrushParams(),
    *,
    tilt: float = 0.0,
    seed: int = 0,
    speed_mm_s: float = 20.0,
    rate_hz: float = 100.0,
    canvas: Canvas = Canvas(size_mm=80.0, px=1024),
) -> np.ndarray:
    """Stroke width (mm) of straight +x lines pressed to each depth (mm), with the handle
    tilted by ``tilt`` rad against the motion (leaning back toward -x, as when pulling a stroke).

    Width is measured on the ink of the held part of each line as the coverage summed
    across the line, averaged over the middle 30 % of its length (sub-pixel exact).
    Returns (len(depths_mm),) widths in mm.
    """
    length = 40.0
    n = max(int(round(length / speed_mm_s * rate_hz)), 20)
    trs = [
        straight_stroke(float(d), n_frames=n, rate_hz=rate_hz, tilt=tilt, tilt_dir=np.pi)
        for d in depths_mm
    ]
    res = simulate_batch(trs, params, canvas, seed)
    x0, x1 = 20.0 + 0.35 * length, 20.0 + 0.65 * length
    cols = np.arange(int(x0 / canvas.mm_per_px), int(x1 / canvas.mm_per_px))
    return np.array([float(r.ink[:, cols].sum(axis=0).mean() * canvas.mm_per_px) for r in res])


def fit_width_map(depths_mm: Sequence[float], widths_mm: Sequence[float], name: str = "sim", note: str = "") -> WidthDepthMap:
    """Monotone piecewise-linear width -> z fit of measured (depth, width) pairs.

    Widths are made non-decreasing in depth by a running maximum (isotonic for a
    monotone physical response with small noise); knots of equal width keep the shallowest
    depth, so the map is a function. A knot (width 0, z 0), first contact, is added when
    all depths are > 0, so thin lines map to a touch rather than to the shallowest press.
    """
    d = np.asarray(depths_mm, float)
    w = np.asarray(widths_mm, float)
    order = np.argsort(d)
    d, w = d[order], np.maximum.accumulate(w[order])
    if d[0] > 0 and w[0] > 0:
        d, w = np.concatenate([[0.0], d]), np.concatenate([[0.0], w])
    keep = np.concatenate([[True], np.diff(w) > 1e-9])
    return WidthDepthMap(name, tuple(w[keep]), tuple(-d[keep]), note)


def _callirewrite_z(r: np.ndarray) -> np.ndarray:
    """CalliRewrite's z(r), mm, for brush radius r (mm), before our re-zeroing."""
    r = np.asarray(r, float)
    z = np.empty_like(r)
    # Segment k covers (r_end[k-1], r_end[k]] and passes through its anchor.
    starts = (-np.inf,) + _CR_R_END[:-1]
    anchors = (_CR_ANCHOR[0], _CR_ANCHOR[0], _CR_ANCHOR[1], _CR_ANCHOR[2])
    for lo, hi, s, (ra, za) in zip(starts, _CR_R_END, _CR_SLOPE, anchors):
        m = (r > lo) & (r <= hi)
        z[m] = za + s * (r[m] - ra)
    z[r > _CR_R_END[-1]] = -6.0
    return z + _CR_OFFSET


def callirewrite_map(widest_mm: float) -> WidthDepthMap:
    """CalliRewrite's curve rescaled to a brush whose widest calibrated stroke is ``widest_mm``."""
    if not widest_mm > 0:
        raise ValueError(f"widest_mm must be > 0 mm, got {widest_mm}")
    r = np.concatenate([[_CR_R_MIN], _CR_R_END])
    z = _callirewrite_z(r) - _callirewrite_z(np.array([_CR_R_MIN]))[0]
    scale = widest_mm / _CR_WIDEST_MM
    return WidthDepthMap(
        "callirewrite",
        tuple(2.0 * r * scale),
        tuple(z),
        f"CalliRewrite's piecewise-linear z(r), zero at first contact (r = {_CR_R_MIN} mm), radius axis x {scale:.4g} "
        f"(our widest stroke {widest_mm:.3g} mm / their {_CR_WIDEST_MM} mm); an approximation",
    )


def width_map(name: str = "sim") -> WidthDepthMap:
    """The stored map ``"sim"`` (default brush, simulator-fitted) or ``"callirewrite"``."""
    tab = DEFAULT_SIM_TABLE
    if not tab["depth_mm"]:
        raise RuntimeError("the default calibration table is empty; run python -m callibench.sim.calibration --write")
    sim = fit_width_map(tab["depth_mm"], tab["width_mm"], "sim", "fitted on BrushParams() by callibench.sim.calibration")
    if name == "sim":
        return sim
    if name == "callirewrite":
        return callirewrite_map(max(tab["width_mm"]))
    raise ValueError(f"unknown width map {name!r}; use 'sim' or 'callirewrite'")


CAL_DEPTHS_MM = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0)
CAL_TILTS_DEG = (0.0, 20.0, 40.0)


def _write(docs: Path) -> None:
    """Measure the default brush, rewrite DEFAULT_SIM_TABLE in this file, write docs table and plot."""
    rows = {}
    for tilt in CAL_TILTS_DEG:
        rows[tilt] = measure_width_depth(CAL_DEPTHS_MM, BrushParams(), tilt=np.radians(tilt))
        print(f"tilt {tilt:4.0f} deg: " + " ".join(f"{w:.2f}" for w in rows[tilt]))
    here = Path(__file__)
    src = here.read_text()
    a = src.index("DEFAULT_SIM_TABLE: dict[str, list[float]] = {")
    b = src.index("}\n", a) + 2
    table = {"depth_mm": list(CAL_DEPTHS_MM), "width_mm": [round(float(w), 4) for w in rows[0.0]]}
    body = "DEFAULT_SIM_TABLE: dict[str, list[float]] = {\n"
    body += f'    "depth_mm": {json.dumps(table["depth_mm"])},\n    "width_mm": {json.dumps(table["width_mm"])},\n}}\n'
    from ..atomic import atomic_write_text

    # Atomic: an interrupted --write must not leave this module (imported by the whole package) half written.
    atomic_write_text(here, src[:a] + body + src[b:])
    docs.mkdir(parents=True, exist_ok=True)
    lines = ["depth_mm," + ",".join(f"width_mm_tilt{int(t)}deg" for t in CAL_TILTS_DEG)]
    lines += [f"{d}," + ",".join(f"{rows[t][i]:.4f}" for t in CAL_TILTS_DEG) for i, d in enumerate(CAL_DEPTHS_MM)]
    atomic_write_text(docs / "sim_width_depth.csv", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim = fit_width_map(CAL_DEPTHS_MM, rows[0.0])
    cr = callirewrite_map(float(np.max(rows[0.0])))
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    for t in CAL_TILTS_DEG:
        ax[0].plot(CAL_DEPTHS_MM, rows[t], "o-", ms=3, label=f"tilt {t:.0f} deg")
    ax[0].set_xlabel("press depth (mm)")
    ax[0].set_ylabel("stroke width (mm)")
    ax[0].set_title("default brush (simulated)")
    ax[0].legend()
    w = np.linspace(0, max(sim.width_mm) * 1.05, 200)
    ax[1].plot(w, sim(w), label="sim (default)")
    ax[1].plot(w, cr(w), "--", label="callirewrite (rescaled)")
    ax[1].set_xlabel("stroke width (mm)")
    ax[1].set_ylabel("tip height z (mm)")
    ax[1].set_title("width -> tip height maps")
    ax[1].legend()
    fig.tight_layout()
    (docs / "img").mkdir(exist_ok=True)
    fig.savefig(docs / "img" / "sim_width_depth.png", dpi=110)
    print(f"wrote {docs / 'sim_width_depth.csv'}, {docs / 'img' / 'sim_width_depth.png'} and DEFAULT_SIM_TABLE in {here}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Width-depth calibration of the default simulated brush")
    ap.add_argument("--write", action="store_true", help="measure, rewrite DEFAULT_SIM_TABLE, write docs/ table and plot")
    ap.add_argument("--docs", type=Path, default=Path(__file__).resolve().parents[2] / "docs")
    args = ap.parse_args(argv)
    if args.write:
        _write(args.docs)
    else:
        for name in ("sim", "callirewrite"):
            print(json.dumps(width_map(name).to_dict()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
