"""Per-sample cost of a /s evaluation by stage, today's simulator path against the one it
replaced, measured in one run and reported as ratios.

    .venv/bin/python benchmarks/evaluate.py [--split collected] [--data ROOT] [--fonts regular]
        [--methods oracle,skeleton] [--n 10] [--repeats 1] [--json out.json]
    .venv/bin/python benchmarks/evaluate.py --predictions leaderboard/results/<line>.predictions [...]

For each (split, method) the first ``--n`` samples are predicted once, then each prediction
is rendered under /s twice, alternating the order per sample: with
``simulate(..., engine="reference")`` (the loop that rendered the committed rows: every frame
integrated; footprints frame by frame with the frozen section code of the issue's start,
``callibench/sim/reference_section.py``, so later section speed-ups do not reach it; ink frame
by frame with ``InkAccumulator.add``, whose scanline fill is session 4's) and with the default
fast engine (closed-form air, the upper levels in closed form while the tip works, the
level-major loop, the footprint outlines, layout and ink of all frames at once, and the
compiled passes of ``callibench.sim.kernels`` where numba is installed: the output's
``kernels`` says which). Stages, in seconds per sample: ``predict`` (once),
``resample`` (Centerline -> trajectory, or the 240 Hz / 0.3 mm resampling of a trajectory),
``particles``, ``sections``, ``ink`` (from ``SimResult.timings``) and ``metrics`` (every image
metric against the sample's ink). ``render`` = resample + simulate, what the evaluation times
as ``render_s``; with ``--repeats R`` the fastest of R renders per engine counts. ``--predictions``
times committed prediction files (their saved input ink as the target) where the data root is
not at hand. Printed: medians per stage and the median over samples of new / old render
time. The machine may be shared: only ratios from one run mean anything.

Robot replay stages (IK, MuJoCo, re-ink) are timed by ``benchmarks/robot.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from callibench.metrics import metrics_of_kind  # noqa: E402
from callibench.protocols import ProtocolS, centerline_to_trajectory, load_calibration, resample_for_simulation  # noqa: E402
from callibench.sim import simulate  # noqa: E402
from callibench.trajectory import Centerline  # noqa: E402

STAGES = ("resample", "particles", "sections", "ink", "metrics", "render")


def _render(pred: Any, proto: ProtocolS, cal: Any, canvas: Any, image: np.ndarray | None, engine: str) -> dict[str, float]:
    t0 = time.perf_counter()
    traj = centerline_to_trajectory(pred, proto, cal) if isinstance(pred, Centerline) else resample_for_simulation(pred, proto.rate_hz, proto.max_step_mm)
    t1 = time.perf_counter()
    res = simulate(traj, proto.brush, canvas, seed=0, engine=engine)  # type: ignore[arg-type]
    t2 = time.perf_counter()
    if image is not None:
        for spec in metrics_of_kind("image"):
            spec(res.ink, image)
    t3 = time.perf_counter()
    return {"resample": t1 - t0, "particles": res.timings["particles_s"], "sections": res.timings["sections_s"],
            "ink": res.timings["ink_s"], "metrics": t3 - t2, "render": t2 - t0, "frames": float(len(traj)),
            "air_frames": float(res.timings.get("air_frames", 0))}


def _summary(label: str, method_name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Print and return the per-stage medians and the median new / old render ratio."""
    med = {side: {s: float(np.median([row[side][s] for row in rows])) for s in STAGES} for side in ("old", "new")}
    ratio = float(np.median([row["new"]["render"] / row["old"]["render"] for row in rows]))
    print(f"{label} / {method_name}: {len(rows)} samples, median s per sample (old -> new, ratio):")
    print(f"    predict    {np.median([r['predict'] for r in rows]):8.3f}")
    for s in STAGES:
        o, w = med["old"][s], med["new"][s]
        print(f"    {s:10s} {o:8.3f} -> {w:8.3f}   {w / o if o > 0 else float('nan'):6.3f}")
    print(f"    median over samples of render new / old: {ratio:.3f}")
    return {"label": label, "method": method_name, "n": len(rows), "median": med, "median_render_ratio": ratio, "samples": rows}


def _best(pred: Any, proto: ProtocolS, cal: Any, canvas: Any, image: Any, engine: str, repeats: int) -> dict[str, float]:
    """The fastest of ``repeats`` renders (a shared machine only ever adds time)."""
    runs = [_render(pred, proto, cal, canvas, image, engine) for _ in range(repeats)]
    return min(runs, key=lambda r: r["render"])


def bench_saved(folder: str, n: int, repeats: int) -> dict[str, Any]:
    """Render committed prediction files (``<line>.predictions/*.npz``: prediction, input ink) on
    the default canvas, for lines whose data root is not here."""
    import glob

    from callibench.canvas import DEFAULT_CANVAS
    from callibench.eval.predictions import load_saved_prediction

    proto = ProtocolS()
    cal = load_calibration(proto.calibration, proto.brush)
    rows = []
    for i, f in enumerate(sorted(glob.glob(os.path.join(folder, "*.npz")))[:n]):
        pred, _, image = load_saved_prediction(f)
        order = ("reference", "fast") if i % 2 == 0 else ("fast", "reference")
        r = {eng: _best(pred, proto, cal, DEFAULT_CANVAS, image, eng, repeats) for eng in order}
        rows.append({"sample_id": os.path.basename(f)[:-4], "predict": 0.0, "old": r["reference"], "new": r["fast"]})
        print(f"  {rows[-1]['sample_id']:28s} frames {int(r['fast']['frames']):6d} (air {int(r['fast']['air_frames']):5d})  render old "
              f"{r['reference']['render']:6.2f} s new {r['fast']['render']:6.2f} s  ({r['fast']['render'] / r['reference']['render']:.3f})", flush=True)
    return _summary(os.path.basename(os.path.normpath(folder)), "saved predictions", rows)


def bench(label: str, source: Any, method_name: str, n: int, repeats: int = 1) -> dict[str, Any]:
    from callibench.methods import get_method

    method = get_method(method_name)
    if hasattr(method, "setup"):
        method.setup("cpu")
    proto = ProtocolS()
    cal = load_calibration(proto.calibration, proto.brush)
    rows = []
    for i, sid in enumerate(source.ids[:n]):
        sample = source.load(sid)
        kw = {"reference": sample} if getattr(method, "uses_reference", False) else {}
        t0 = time.perf_counter()
        pred = method.predict(sample.image, sample.canvas, sample_id=sid, **kw)
        t_pred = time.perf_counter() - t0
        order = ("reference", "fast") if i % 2 == 0 else ("fast", "reference")
        r = {eng: _best(pred, proto, cal, sample.canvas, sample.image, eng, repeats) for eng in order}
        rows.append({"sample_id": sid, "predict": t_pred, "old": r["reference"], "new": r["fast"]})
        print(f"  {sid:28s} frames {int(r['fast']['frames']):6d} (air {int(r['fast']['air_frames']):5d})  render old "
              f"{r['reference']['render']:6.2f} s new {r['fast']['render']:6.2f} s  ({r['fast']['render'] / r['reference']['render']:.3f})", flush=True)
    return _summary(label, method_name, rows)


def main() -> int:
    from callibench.eval.splits import demo_data_root, load_split

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="collected", help="split of the CalliTraj root (default collected)")
    ap.add_argument("--data", default=None, help="CalliTraj root (default: the demo root)")
    ap.add_argument("--fonts", default="regular", help="font script set to time too ('' for none)")
    ap.add_argument("--methods", default="oracle,skeleton", help="comma-separated methods (default oracle,skeleton)")
    ap.add_argument("--n", type=int, default=10, help="samples per split and method (default 10)")
    ap.add_argument("--repeats", type=int, default=1, help="renders per engine and sample, the fastest kept (default 1)")
    ap.add_argument("--predictions", action="append", default=[],
                    help="a committed <line>.predictions folder to time instead of a split (repeatable; no data root needed)")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args()
    if args.n < 1 or args.repeats < 1:
        ap.error("--n and --repeats must be >= 1")
    from callibench.sim import kernels

    out: dict[str, Any] = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
                           "kernels": "numba" if kernels.AVAILABLE else "numpy",
                           "old": "engine='reference': reference particle loop, frozen sections (sim/reference_section.py), "
                                  "frame-by-frame InkAccumulator.add",
                           "load_before": os.getloadavg()[0], "runs": []}
    print(f"fast engine's per-frame passes: {out['kernels']}", flush=True)
    if args.predictions:
        for folder in args.predictions:
            print(folder, flush=True)
            out["runs"].append(bench_saved(folder, args.n, args.repeats))
        out["load_after"] = os.getloadavg()[0]
        print(f"load average (1 min): {out['load_before']:.1f} before, {out['load_after']:.1f} after", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(out, f, indent=2)
        return 0
    root = args.data or str(demo_data_root())
    sources = [(f"{os.path.basename(os.path.normpath(root))}:{args.split}", load_split(args.split, root), args.methods.split(","))]
    if args.fonts:
        # Fonts carry no trajectory: only methods that read the image.
        sources.append((f"fonts:{args.fonts}", load_split(args.fonts), [m for m in args.methods.split(",") if m != "oracle"]))
    for label, src, methods in sources:
        for m in methods:
            print(f"{label} / {m}", flush=True)
            out["runs"].append(bench(label, src, m, args.n, args.repeats))
    out["load_after"] = os.getloadavg()[0]
    print(f"load average (1 min): {out['load_before']:.1f} before, {out['load_after']:.1f} after", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
