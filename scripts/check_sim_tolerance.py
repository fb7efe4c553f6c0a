"""Tolerance of the fast simulator against the reference loop on the committed /s rows.

    .venv/bin/python scripts/check_sim_tolerance.py [--results leaderboard/results] [--n 20]
        [--synth-root /work/data/synth-n1000-v1] [--lines GLOB] [--json report.json]

For every committed /s line (``*__s*.jsonl``) and the particle forward line of Table I
(``particle__*__forward.jsonl``, rendered exactly as /s renders a 6-DoF trajectory), the
first ``--n`` rows are rendered twice in one process, with ``simulate(..., engine="reference")``
(the loop that made the rows) and with the default fast engine (cheap air, level-major loop,
batched ink), and both renders are scored against the sample's ink. A line passes when every
sample has |dIoU| <= 0.002, |dclDice| <= 0.002 and |dPSNR| <= 0.05 dB (issue 15).

The prediction of a row is its saved ``.predictions/<id>.npz`` where committed, else it is
made again (the oracle reads the sample's trajectory; other methods run on the sample's image;
predictions are deterministic). The reference render is also scored against the row's own
metrics (``repro``): a large value there means the prediction or the data are not the row's.
Lines whose data root is missing (a CalliTraj-synth root not built here) are checked on their
committed prediction files alone (the first few rows: prediction, uint8 input ink and render),
after the reference engine has reproduced each saved render to 1/255 (``saved_only`` in the
report); with none, the line is skipped.
Exit status 0 when every checked line passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from callibench.atomic import atomic_write  # noqa: E402
from callibench.metrics import get_metric  # noqa: E402
from callibench.protocols import ProtocolS, brush_hash, centerline_to_trajectory, load_calibration, resample_for_simulation  # noqa: E402
from callibench.sim import BrushParams, simulate  # noqa: E402
from callibench.trajectory import Centerline, Trajectory  # noqa: E402

TOL = {"iou": 0.002, "cldice": 0.002, "psnr": 0.05}


def _split_source(row: dict[str, Any], synth_root: Path | None) -> Any:
    from callibench.eval.splits import demo_data_root, load_split

    ds = row["dataset"]
    if ds == "fonts":
        return load_split(row["split"])
    if ds == "callibench-demo":
        return load_split(row["split"], demo_data_root())
    if ds.startswith("callitraj-synth"):
        if synth_root is None or not (synth_root / "index.parquet").exists() and not any(synth_root.glob("index*")):
            return None
        return load_split(row["split"], synth_root)
    raise ValueError(f"{row['method']} row of dataset {ds!r}: no known data root")


def _prediction(row: dict[str, Any], results: Path, sample: Any, methods: dict[str, Any]) -> Trajectory | Centerline:
    from callibench.eval.predictions import load_prediction

    rel = row.get("prediction")
    if rel and (results / rel).exists() and row["protocol"] != "forward":
        return load_prediction(results / rel)
    if row["protocol"] == "forward" or row["method"] == "oracle":
        if sample.trajectory is None:
            raise ValueError(f"{row['sample_id']}: the sample has no trajectory to render")
        return sample.trajectory
    from callibench.methods import get_method

    name = row["method"]
    if name not in methods:
        methods[name] = get_method(name)
        if hasattr(methods[name], "setup"):
            methods[name].setup("cpu")
    m = methods[name]
    kw = {"reference": sample} if getattr(m, "uses_reference", False) else {}
    return m.predict(sample.image, sample.canvas, sample_id=row["sample_id"], **kw)


class _SavedSample:
    """A committed prediction file seen as a sample: its input ink, canvas and saved render."""

    def __init__(self, path: Path) -> None:
        from callibench.canvas import DEFAULT_CANVAS
        from callibench.eval.predictions import load_saved_prediction

        self.prediction, self.render, self.image = load_saved_prediction(path)
        if self.image is None or self.render is None:
            raise ValueError(f"{path}: no saved input or render to check against")
        self.canvas = DEFAULT_CANVAS  # the committed rows' canvas; verified against the render
        if self.image.shape != self.canvas.shape:
            raise ValueError(f"{path}: input of shape {self.image.shape}, not the default canvas {self.canvas.shape}")


def _saved_sample(path: Path) -> _SavedSample:
    return _SavedSample(path)


def _sim_input(pred: Trajectory | Centerline, row: dict[str, Any]) -> tuple[Trajectory, BrushParams]:
    ps = row["protocol_settings"]
    brush = BrushParams()
    if ps.get("brush_hash") != brush_hash(brush):
        raise ValueError(f"row {row['sample_id']} was rendered with another brush ({ps.get('brush_hash')}); not supported here")
    cal_name = ps.get("calibration") or "sim"
    proto = ProtocolS(calibration=cal_name, brush=brush)
    if isinstance(pred, Centerline):
        return centerline_to_trajectory(pred, proto, load_calibration(cal_name, brush)), brush
    return resample_for_simulation(pred, proto.rate_hz, proto.max_step_mm), brush


def _scores(ink: np.ndarray, image: np.ndarray) -> dict[str, float]:
    return {k: float(get_metric(k)(ink, image)) for k in TOL}


def check_line(path: Path, results: Path, n: int, synth_root: Path | None, methods: dict[str, Any]) -> dict[str, Any]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    out: dict[str, Any] = {"line": path.name, "n": 0, "samples": []}
    if rows and rows[0].get("protocol") not in ("s", "forward"):
        out["skipped"] = f"protocol {rows[0].get('protocol')!r} is not rendered by /s"
        return out
    rows = [r for r in rows if not r.get("failure")][:n]
    if not rows:
        out["skipped"] = "no rows"
        return out
    src = _split_source(rows[0], synth_root)
    if src is None:
        # No data root here: the rows whose prediction file was committed carry the prediction
        # and the input ink (uint8); the canvas is checked by reproducing the saved render.
        rows = [r for r in rows if r.get("prediction") and (results / r["prediction"]).exists()]
        out["saved_only"] = f"data root of {path.name.split('__')[1]} not available: {len(rows)} committed prediction files"
        if not rows:
            out["skipped"] = out["saved_only"]
            return out
    for row in rows:
        if src is None:
            sample = _saved_sample(results / row["prediction"])
            pred = sample.prediction
        else:
            sample = src.load(row["sample_id"])
            pred = _prediction(row, results, sample, methods)
        traj, brush = _sim_input(pred, row)
        seed = int(row.get("seed") or 0)
        t0 = time.perf_counter()
        old = simulate(traj, brush, sample.canvas, seed=seed, engine="reference")
        t1 = time.perf_counter()
        new = simulate(traj, brush, sample.canvas, seed=seed)
        t2 = time.perf_counter()
        so, sn = _scores(old.ink, sample.image), _scores(new.ink, sample.image)
        if src is None:
            # The saved render is the row's own (uint8): the reference engine must reproduce it.
            err = float(np.abs(old.ink - sample.render).max())
            if err > 1.0 / 255.0 + 1e-6:
                raise ValueError(f"{row['sample_id']}: the reference render differs from the saved one by {err:.3g}; wrong canvas?")
        rec = {
            "sample_id": row["sample_id"],
            "frames": len(traj),
            "air_frames": int(new.air.sum()),
            "old_s": t1 - t0,
            "new_s": t2 - t1,
            "old": so,
            "new": sn,
            "delta": {k: sn[k] - so[k] for k in TOL},
            "repro": {k: so[k] - row["metrics"][k] for k in TOL if row["metrics"].get(k) is not None},
            "ink_max_abs": float(np.abs(new.ink - old.ink).max()),
        }
        out["samples"].append(rec)
        print(f"  {row['sample_id']:28s} frames {len(traj):6d} (air {rec['air_frames']:5d})  "
              + "  ".join(f"d{k} {rec['delta'][k]:+.2e}" for k in TOL)
              + f"  repro dIoU {rec['repro'].get('iou', float('nan')):+.1e}  old {rec['old_s']:.2f} s new {rec['new_s']:.2f} s",
              flush=True)
    s = out["samples"]
    out["n"] = len(s)
    out["max_abs_delta"] = {k: max(abs(r["delta"][k]) for r in s) for k in TOL}
    out["max_abs_repro"] = {k: max((abs(r["repro"][k]) for r in s if k in r["repro"]), default=None) for k in TOL}
    out["median_ratio_new_old"] = float(np.median([r["new_s"] / r["old_s"] for r in s]))
    out["median_old_s"] = float(np.median([r["old_s"] for r in s]))
    out["median_new_s"] = float(np.median([r["new_s"] for r in s]))
    out["pass"] = all(out["max_abs_delta"][k] <= TOL[k] for k in TOL)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path(__file__).resolve().parents[1] / "leaderboard" / "results")
    ap.add_argument("--n", type=int, default=20, help="first N rows of each line (default 20)")
    ap.add_argument("--synth-root", type=Path, default=None, help="the CalliTraj-synth root of the n1000 lines")
    ap.add_argument("--lines", default=None, help="only result files matching this glob (e.g. 'skeleton__fonts__*')")
    ap.add_argument("--json", type=Path, default=None, help="write the report here (atomically)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")
    if not args.results.is_dir():
        ap.error(f"--results {args.results}: no such folder")
    # /s lines are named <method>__<dataset>__<split>__s[__<calibration>].jsonl (robot lines
    # __robot__<cal> are skipped by their rows' protocol).
    paths = sorted(set(glob.glob(str(args.results / "*__s.jsonl"))) | set(glob.glob(str(args.results / "*__s__*.jsonl")))
                   | set(glob.glob(str(args.results / "particle__*__forward.jsonl"))))
    if args.lines:
        paths = [p for p in paths if Path(p).match(args.lines)]
    report: dict[str, Any] = {"tolerance": TOL, "n": args.n, "lines": []}
    methods: dict[str, Any] = {}
    for p in paths:
        print(Path(p).name, flush=True)
        res = check_line(Path(p), args.results, args.n, args.synth_root, methods)
        report["lines"].append(res)
        if "skipped" in res:
            print(f"  skipped: {res['skipped']}")
        else:
            print(f"  -> {'PASS' if res['pass'] else 'FAIL'}  max |d| " + "  ".join(f"{k} {v:.2e}" for k, v in res["max_abs_delta"].items())
                  + f"  median render new/old {res['median_ratio_new_old']:.3f}")
    if args.json:
        with atomic_write(args.json, "w") as f:
            json.dump(report, f, indent=2)
    checked = [r for r in report["lines"] if "skipped" not in r]
    bad = [r["line"] for r in checked if not r["pass"]]
    print(f"{len(checked)} lines checked, {len(report['lines']) - len(checked)} skipped, {len(bad)} beyond tolerance{': ' + ', '.join(bad) if bad else ''}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
