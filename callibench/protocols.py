"""The two rendering protocols that turn a prediction into an ink image (paper Sec. IV).

``/m`` (:class:`ProtocolM`) draws a :class:`Centerline` with its widths on the Canvas:
every stroke is a chain of tapered capsules (discs swept along each segment, radius
interpolated between its ends), anti-aliased with a one-pixel ramp at the edge; strokes
combine by maximum, so coverage saturates at 1 where they overlap. Only centerline
methods can be scored under /m.

``/s`` (:class:`ProtocolS`) renders through the particle brush simulator
(:mod:`callibench.sim`), the same physics for every method:

* a :class:`Trajectory` is resampled in time to ``rate_hz`` (240 Hz), with extra substeps
  in any frame where the tip would move more than ``max_step_mm`` (0.3 mm);
* a :class:`Centerline` first becomes a vertical-brush Trajectory (identity orientation):
  the tip descends from ``lift_mm`` (10 mm) above each stroke's start, follows the stroke
  with its widths turned into press depths by a width -> depth calibration, rises back to
  ``lift_mm`` at the end and moves through the air to the next stroke; the whole path is
  travelled at ``speed_mm_s`` (40 mm/s) and sampled at ``rate_hz`` (so 0.17 mm a frame).

The calibrations are the width -> tip-height maps of :mod:`callibench.sim.calibration`
(one source, regenerated with ``python -m callibench.sim.calibration --write``): ``sim``
(default) follows CalliRewrite's procedure on our default brush (straight strokes at fixed
press depths, widths measured, made monotone, inverted piecewise-linearly), and
``callirewrite`` is CalliRewrite's published curve rescaled to our brush. A brush other than
the default gets its ``sim`` table measured on the fly (:func:`load_calibration`). Rows made
with a calibration record its name and :func:`calibration_hash`.

Protocol settings are frozen dataclasses with a ``version``; every result row records
``to_dict()`` and ``settings_hash()`` so rows made under different settings never mix.

The registry (:data:`PROTOCOL_REGISTRY`) names every protocol a row can carry: ``m``, ``s``,
``robot`` (:class:`callibench.robot.replay_eval.RobotProtocol`: /s ink of what a simulated
arm executed) and ``forward`` (:class:`callibench.eval.table1.ForwardProtocol`: Table I's
forward models). Each entry declares its settings class (imported only when asked for),
version and the output kinds it scores; :func:`get_protocol` looks a name up with
"did you mean".
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any, Union

import numpy as np

from .canvas import DEFAULT_CANVAS, Canvas
from .errors import suggest
from .sim.calibration import WidthDepthMap
from .trajectory import Centerline, Trajectory, arc_length
from .hashing import json_hash

__all__ = [
    "ProtocolM",
    "ProtocolS",
    "Protocol",
    "PROTOCOLS",
    "PROTOCOL_REGISTRY",
    "ProtocolEntry",
    "UnknownProtocolError",
    "CALIBRATIONS",
    "get_protocol",
    "brush_hash",
    "calibration_hash",
    "load_calibration",
    "render_centerline",
    "centerline_to_trajectory",
    "resample_for_simulation",
    "simulate_ink",
    "render",
]

CALIBRATIONS: tuple[str, ...] = ("sim", "callirewrite")  # the maps of callibench.sim.calibration.width_map
VERTICAL = np.array([0.0, 0.0, 0.0, 1.0])  # identity quaternion xyzw: the brush stands upright


def brush_hash(params: Any) -> str:
    """16-hex-digit hash of a BrushParams (its ``to_dict()``), recorded with calibrations and rows."""
    return json_hash(params.to_dict())


def _default_brush() -> Any:
    from .sim import BrushParams

    return BrushParams()


@dataclass(frozen=True)
class ProtocolM:
    """Settings of ``/m`` (direct centerline drawing).

    Attributes:
        edge_px: width of the anti-aliasing ramp at a stroke's edge, px. Coverage of a pixel
            centre at distance d from the centerline where the local radius is r is
            clip((r - d) / edge_px + 0.5, 0, 1), so a band's summed coverage equals its width.
    """

    name: str = field(default="m", init=False)
    version: str = field(default="1", init=False)
    edge_px: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings, including name and version."""
        return asdict(self)

    def settings_hash(self) -> str:
        return json_hash(self.to_dict())

    def accepts(self, output: str) -> bool:
        """Whether a method of this output kind can be scored under this protocol."""
        return output == "centerline"


@dataclass(frozen=True)
class ProtocolS:
    """Settings of ``/s`` (particle-simulator rendering).

    Attributes:
        rate_hz: simulation frame rate every trajectory is resampled to, Hz.
        max_step_mm: largest tip displacement within one frame; longer moves get substeps, mm.
        speed_mm_s: writing speed of a Centerline converted to a trajectory, mm/s (pen-down
            and air moves alike).
        lift_mm: tip height between strokes of a converted Centerline, mm.
        calibration: width -> tip-height map used for Centerlines (see :data:`CALIBRATIONS`).
        brush: the simulator's BrushParams (default brush when None).
    """

    name: str = field(default="s", init=False)
    # 3: the simulator's ink is weighted by frame exposure (callibench.sim SIM_VERSION 2).
    version: str = field(default="3", init=False)
    rate_hz: float = 240.0
    max_step_mm: float = 0.3
    speed_mm_s: float = 40.0
    lift_mm: float = 10.0
    calibration: str = "sim"
    brush: Any = None

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and self.max_step_mm > 0 and self.speed_mm_s > 0 and self.lift_mm > 0):
            raise ValueError("ProtocolS: rate_hz, max_step_mm, speed_mm_s and lift_mm must be > 0")
        if self.calibration not in CALIBRATIONS:
            hint = suggest(self.calibration, CALIBRATIONS, n=2, cutoff=0.4)
            raise ValueError(f"unknown calibration {self.calibration!r}{hint} (have: {', '.join(CALIBRATIONS)})")
        if self.brush is None:
            object.__setattr__(self, "brush", _default_brush())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings: name, version, rates, calibration, the brush's hash and the
        simulator's declared output version (``callibench.sim.SIM_VERSION``)."""
        from .sim import SIM_VERSION

        d = {k: getattr(self, k) for k in ("name", "version", "rate_hz", "max_step_mm", "speed_mm_s", "lift_mm", "calibration")}
        d["brush_hash"] = brush_hash(self.brush)
        d["simulator_version"] = SIM_VERSION
        return d

    def settings_hash(self) -> str:
        return json_hash(self.to_dict())

    def accepts(self, output: str) -> bool:
        """Both 6-DoF and centerline methods are scored under /s."""
        return output in ("6dof", "centerline")


Protocol = Union[ProtocolM, ProtocolS]


class UnknownProtocolError(ValueError):
    """No protocol is registered under the requested name (the message names the closest)."""


@dataclass(frozen=True)
class ProtocolEntry:
    """One registered protocol.

    Attributes:
        name: registry name, recorded as ``row["protocol"]``.
        target: ``"module:Class"`` of its frozen settings dataclass (imported on first use).
        outputs: the method output kinds it scores.
        summary: one line for ``--help`` and the docs.
        run_by: the command that makes its rows.
    """

    name: str
    target: str
    outputs: tuple[str, ...]
    summary: str
    run_by: str

    def settings_class(self) -> type:
        """The settings dataclass (its fields are the protocol's settings, ``version`` its version)."""
        mod, _, attr = self.target.partition(":")
        return getattr(importlib.import_module(mod), attr)

    @property
    def version(self) -> str:
        """The protocol's current version (the settings class's default ``version``)."""
        from dataclasses import fields

        cls = self.settings_class()
        return str(next(f.default for f in fields(cls) if f.name == "version"))

    def settings(self) -> tuple[str, ...]:
        """Names of the settings a caller may set (the init fields of the settings class)."""
        from dataclasses import fields

        return tuple(f.name for f in fields(self.settings_class()) if f.init)


PROTOCOL_REGISTRY: dict[str, ProtocolEntry] = {
    "m": ProtocolEntry("m", "callibench.protocols:ProtocolM", ("centerline",),
                       "draw the Centerline with its widths", "callibench evaluate"),
    "s": ProtocolEntry("s", "callibench.protocols:ProtocolS", ("6dof", "centerline"),
                       "render through the particle brush simulator", "callibench evaluate"),
    "robot": ProtocolEntry("robot", "callibench.robot.replay_eval:RobotProtocol", ("6dof", "centerline"),
                           "CalliTraj-synth world ink of what a simulated arm executed", "callibench robot evaluate"),
    "forward": ProtocolEntry("forward", "callibench.eval.table1:ForwardProtocol", ("trajectory",),
                             "Table I: a forward model driven by the recorded trajectory", "scripts/table1_forward_models.py"),
}
PROTOCOLS: tuple[str, ...] = tuple(PROTOCOL_REGISTRY)


def get_protocol(name: str, *, calibration: str | None = None, brush: Any = None, **settings: Any) -> Any:
    """The protocol registered as ``name`` (a leading "/" is accepted) with default settings.

    ``calibration`` and ``brush`` apply to /s (and the robot's /s render); other keyword
    settings go to the protocol's settings class. Raises :class:`UnknownProtocolError` with
    the closest names for an unknown name, ValueError for a setting the protocol does not take.
    """
    key = name.lstrip("/")
    entry = PROTOCOL_REGISTRY.get(key)
    if entry is None:
        raise UnknownProtocolError(f"unknown protocol {name!r}{suggest(key, PROTOCOL_REGISTRY, n=2)} "
                                   f"(have: {', '.join(PROTOCOL_REGISTRY)})")
    if key == "m":
        if calibration is not None:
            raise ValueError("--calibration applies to protocol /s only; /m draws widths directly")
        return ProtocolM(**settings)
    if key == "s":
        return ProtocolS(calibration=calibration or "sim", brush=brush, **settings)
    if key == "robot" and (calibration is not None or brush is not None):
        settings["render"] = ProtocolS(calibration=calibration or "sim", brush=brush)
    unknown = sorted(set(settings) - set(entry.settings()))
    if unknown:
        raise ValueError(f"protocol {key!r} has no setting(s) {unknown} (settings: {', '.join(entry.settings())})")
    return entry.settings_class()(**settings)


# --------------------------------------------------------------------------- /m


def render_centerline(cl: Centerline, canvas: Canvas = DEFAULT_CANVAS, edge_px: float = 1.0) -> np.ndarray:
    """Draw ``cl`` (strokes and full widths in mm) on ``canvas`` -> float32 (H, W) coverage.

    Each segment is a capsule whose radius runs linearly from one end's half-width to the
    other's; a one-point stroke is a disc. Coverage is the maximum over all capsules.
    """
    img = np.zeros(canvas.shape, dtype=np.float32)
    H, W = canvas.shape
    s = 1.0 / canvas.mm_per_px
    for pts, widths in cl:
        uv = canvas.mm_to_px(pts)
        r = 0.5 * np.asarray(widths, dtype=np.float64) * s
        if len(uv) == 1:
            uv, r = np.vstack([uv, uv]), np.concatenate([r, r])
        for k in range(len(uv) - 1):
            a, b, ra, rb = uv[k], uv[k + 1], r[k], r[k + 1]
            reach = max(ra, rb) + edge_px
            u0 = max(int(np.floor(min(a[0], b[0]) - reach)), 0)
            u1 = min(int(np.ceil(max(a[0], b[0]) + reach)), W)
            v0 = max(int(np.floor(min(a[1], b[1]) - reach)), 0)
            v1 = min(int(np.ceil(max(a[1], b[1]) + reach)), H)
            if u0 >= u1 or v0 >= v1:
                continue
            pu, pv = np.meshgrid(np.arange(u0, u1) + 0.5, np.arange(v0, v1) + 0.5)
            ab = b - a
            L2 = float(ab @ ab)
            t = np.zeros_like(pu) if L2 == 0 else np.clip(((pu - a[0]) * ab[0] + (pv - a[1]) * ab[1]) / L2, 0.0, 1.0)
            d = np.hypot(pu - (a[0] + t * ab[0]), pv - (a[1] + t * ab[1]))
            cov = np.clip((ra + t * (rb - ra) - d) / edge_px + 0.5, 0.0, 1.0).astype(np.float32)
            np.maximum(img[v0:v1, u0:u1], cov, out=img[v0:v1, u0:u1])
    return img


# --------------------------------------------------------------------------- calibration


def _sample_path(xyz: np.ndarray, step_mm: float, speed_mm_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Points equally spaced by at most ``step_mm`` along a 3D polyline (N, 3) mm, all
    corners kept, and their times (s) at constant ``speed_mm_s``."""
    s = arc_length(xyz)
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    xyz, s = xyz[keep], s[keep]
    if len(xyz) == 1:
        xyz, s = np.vstack([xyz, xyz + [0.0, 0.0, 1e-6]]), np.array([0.0, 1e-6])
    pieces = [np.array([0.0])]
    for a, b in zip(s[:-1], s[1:]):  # keep every corner so a stroke's ends are hit exactly
        n = max(1, int(np.ceil((b - a) / step_mm - 1e-9)))
        pieces.append(np.linspace(a, b, n + 1)[1:])
    target = np.concatenate(pieces)
    out = np.column_stack([np.interp(target, s, xyz[:, d]) for d in range(3)])
    return out, target / speed_mm_s


def _stroke_path(xy: np.ndarray, z: np.ndarray, lift_mm: float) -> np.ndarray:
    """One stroke with its descent and lift: (N + 2, 3) mm."""
    return np.vstack([[xy[0, 0], xy[0, 1], lift_mm], np.column_stack([xy, z]), [xy[-1, 0], xy[-1, 1], lift_mm]])


def calibration_hash(cal: WidthDepthMap) -> str:
    """16-hex-digit hash of a width -> height map (its knots and name), recorded in /s rows."""
    return json_hash(cal.to_dict())


@lru_cache(maxsize=8)
def _fitted_on_the_fly(name: str, brush_key: str, brush: Any) -> WidthDepthMap:
    from .sim.calibration import CAL_DEPTHS_MM, callirewrite_map, fit_width_map, measure_width_depth

    widths = measure_width_depth(CAL_DEPTHS_MM, brush)
    sim = fit_width_map(CAL_DEPTHS_MM, widths, "sim", f"fitted on the fly on brush {brush_key}")
    return sim if name == "sim" else callirewrite_map(float(np.max(widths)))


def load_calibration(name: str = "sim", brush: Any = None) -> WidthDepthMap:
    """The width -> tip-height map ``name`` (see :data:`CALIBRATIONS`) for ``brush``.

    Delegates to :func:`callibench.sim.calibration.width_map`, whose table was measured on the
    default :class:`~callibench.sim.BrushParams` (regenerated with
    ``python -m callibench.sim.calibration --write``). For any other brush (another
    :func:`brush_hash`) the same measurement runs on the fly (warned, cached per process),
    since one brush's table would give another brush's widths wrong.

    Returns a :class:`~callibench.sim.calibration.WidthDepthMap`: width (mm) -> z (mm, < 0 pressed).
    """
    from .sim.calibration import width_map

    if name not in CALIBRATIONS:
        hint = suggest(name, CALIBRATIONS, n=2, cutoff=0.4)
        raise ValueError(f"unknown calibration {name!r}{hint} (have: {', '.join(CALIBRATIONS)})")
    brush = brush if brush is not None else _default_brush()
    key = brush_hash(brush)
    if key == brush_hash(_default_brush()):
        return width_map(name)
    warnings.warn(
        f"calibration {name!r}: the stored table is for the default brush, not brush {key}; measuring one on the fly",
        stacklevel=2,
    )
    return _fitted_on_the_fly(name, key, brush)


# --------------------------------------------------------------------------- /s


def centerline_to_trajectory(
    cl: Centerline, protocol: ProtocolS, calibration: WidthDepthMap | None = None
) -> Trajectory:
    """A vertical-brush Trajectory that writes ``cl`` (see the module docstring).

    Frames are sampled ``speed_mm_s / rate_hz`` mm apart along the 3D tip path (descents,
    strokes, lifts and air moves alike) and timed at ``speed_mm_s``; ``contact`` marks
    frames below the paper. Raises ValueError for an empty Centerline.
    """
    if len(cl) == 0:
        raise ValueError("cannot convert an empty Centerline (no strokes) into a trajectory")
    cal = calibration if calibration is not None else load_calibration(protocol.calibration, protocol.brush)
    parts = [_stroke_path(xy, np.minimum(cal(w), 0.0), protocol.lift_mm) for xy, w in cl]
    pos, t = _sample_path(np.vstack(parts), protocol.speed_mm_s / protocol.rate_hz, protocol.speed_mm_s)
    return Trajectory(t, pos, np.repeat(VERTICAL[None], len(t), 0), pos[:, 2] < 0.0)


def resample_for_simulation(traj: Trajectory, rate_hz: float = 240.0, max_step_mm: float = 0.3) -> Trajectory:
    """Resample ``traj`` uniformly in time at ``rate_hz``, then split every frame interval in
    which the tip moves more than ``max_step_mm`` into equal substeps (times interpolated)."""
    if len(traj) < 2:
        raise ValueError(f"a trajectory needs at least 2 frames to be simulated, got {len(traj)}")
    grid = traj.resample_time(rate_hz)
    step = np.linalg.norm(np.diff(grid.pos, axis=0), axis=-1)
    n_sub = np.maximum(1, np.ceil(step / max_step_mm - 1e-9).astype(int))
    if np.all(n_sub == 1):
        return grid
    t = [grid.t[:1]]
    for a, b, n in zip(grid.t[:-1], grid.t[1:], n_sub):
        t.append(np.linspace(a, b, n + 1)[1:])
    return traj.at_times(np.concatenate(t))


def simulate_ink(traj: Trajectory, brush: Any, canvas: Canvas, seed: int) -> np.ndarray:
    """The one call into the particle simulator: ink coverage float32 (H, W) of ``traj``."""
    from .sim import simulate

    return simulate(traj, brush, canvas, seed=seed).ink


def render(
    prediction: Trajectory | Centerline,
    protocol: Protocol,
    canvas: Canvas = DEFAULT_CANVAS,
    *,
    seed: int = 0,
    calibration: WidthDepthMap | None = None,
) -> np.ndarray:
    """Render a prediction under ``protocol`` -> float32 (H, W) coverage in [0, 1].

    Raises ValueError when the protocol does not accept the prediction (a Trajectory under /m).
    """
    if isinstance(protocol, ProtocolM):
        if not isinstance(prediction, Centerline):
            raise ValueError("protocol /m draws centerlines; a 6-DoF trajectory is scored under /s only")
        return render_centerline(prediction, canvas, protocol.edge_px)
    if isinstance(prediction, Centerline):
        traj = centerline_to_trajectory(prediction, protocol, calibration)
    else:
        traj = resample_for_simulation(prediction, protocol.rate_hz, protocol.max_step_mm)
    return simulate_ink(traj, protocol.brush, canvas, seed)
