"""Rerun the first samples of every committed results line through the evaluation runner and
check that the new rows reproduce the committed ones.

Every field must be equal except ``timings`` (wall-clock), ``limit`` (the rerun is limited),
and what a later change adds: metrics (and their ``metric_versions`` entries) that the
committed row does not have, and then ``metric_suite_hash``. Metric values must agree within
``--tol`` (default 1e-6: the Enc metric is a float32 torch network whose sums vary by ~1e-8
with the thread count; every other value and every hash, prediction hashes included, must
be identical). A line whose data root is not available here is
reported as skipped, never as passed.

    .venv/bin/python scripts/check_rerun.py leaderboard/results [--n 5] [--only fonts__regular]
        [--root callitraj-synth-n1000-seed0-v1.0=/work/data/synth-n1000-v1]

Exit 0 when every line that ran reproduces, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from callibench.eval.results import group_lines, line_label, read_rows

IGNORED = {"timings", "limit"}


def _root_of(dataset: str, roots: dict[str, str]) -> Path | None:
    from callibench.eval.splits import demo_data_root

    if dataset == "fonts":
        return None  # the font sets live in the callibench data dir
    if dataset == "callibench-demo":
        return demo_data_root()
    p = roots.get(dataset)
    if p is None or not (Path(p) / "splits.json").exists():
        raise FileNotFoundError(f"no data root for dataset {dataset!r} here (give --root {dataset}=PATH)")
    return Path(p)


def rerun_line(rows: list[dict[str, Any]], n: int, roots: dict[str, str], work: Path) -> list[dict[str, Any]]:
    """The rows of the first ``n`` samples of the line, made again by the runner into ``work``."""
    from callibench.eval.runner import evaluate
    from callibench.eval.splits import load_split
    from callibench.methods import get_method
    from callibench.protocols import get_protocol

    r0 = rows[0]
    data = _root_of(r0["dataset"], roots)
    proto = r0["protocol"]
    if proto == "forward":
        from callibench.eval.table1 import make_models, run_table1

        # Each surrogate line with its own committed checkpoint (table1.SURROGATE_CHECKPOINTS).
        models = make_models(None, seed=r0["seed"], names=[r0["method"]])
        res = run_table1(data, models, work, split=r0["split"], seed=r0["seed"], limit=n, log=lambda m: None)
        return res["rows"][r0["method"]]
    source = load_split(r0["split"], data)
    method = get_method(r0["method"])
    if proto == "robot":
        from callibench.robot.replay_eval import RobotProtocol, replay_evaluate, robot_result_filename

        rp = RobotProtocol(render=get_protocol("s", calibration=r0.get("calibration")))
        out = work / robot_result_filename(method.name, source.dataset, source.split, rp, r0.get("calibration"))
        return replay_evaluate(method, source, out, rp, seed=r0["seed"], limit=n, progress=False)
    from callibench.eval.results import result_filename

    protocol = get_protocol(proto, calibration=r0.get("calibration") if proto == "s" else None)
    out = work / result_filename(method.name, source.dataset, source.split, protocol, r0.get("calibration"))
    return evaluate(method, source, protocol, out, seed=r0["seed"], limit=n, progress=False)


def differences(old: dict[str, Any], new: dict[str, Any], tol: float) -> list[str]:
    """The fields in which ``new`` does not reproduce ``old`` (see the module docstring)."""
    out = []
    added = set(new.get("metric_versions", {})) - set(old.get("metric_versions", {}))
    for k in sorted(set(old) | set(new)):
        if k in IGNORED or (k == "metric_suite_hash" and added):
            continue
        a, b = old.get(k), new.get(k)
        if k == "metrics":
            for m, va in (a or {}).items():
                vb = (b or {}).get(m)
                if va is None or vb is None:
                    if va != vb:
                        out.append(f"metrics.{m}: {va!r} -> {vb!r}")
                elif not math.isclose(va, vb, rel_tol=0.0, abs_tol=tol):
                    out.append(f"metrics.{m}: {va!r} -> {vb!r} (diff {vb - va:+.3g})")
            continue
        if k == "metric_versions":
            b = {m: v for m, v in (b or {}).items() if m not in added}
        if k == "robot":  # numbers within tol, like the metrics; wall-clock time ignored, like timings
            a, b = dict(a or {}), dict(b or {})
            for f in sorted(set(a) | set(b)):
                va, vb = a.pop(f, None), b.pop(f, None)
                if f == "wall_time_s":
                    continue
                num = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (va, vb))
                if (num and not math.isclose(va, vb, rel_tol=0.0, abs_tol=tol)) or (not num and va != vb):
                    out.append(f"robot.{f}: {va!r} -> {vb!r}")
        if json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
            out.append(f"{k}: {json.dumps(a, sort_keys=True)[:120]} -> {json.dumps(b, sort_keys=True)[:120]}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="committed results folder")
    ap.add_argument("--n", type=int, default=5, help="samples per line (the first N of the split's order)")
    ap.add_argument("--only", action="append", default=[], help="only files whose name contains this (repeatable)")
    ap.add_argument("--root", action="append", default=[], metavar="DATASET=PATH", help="data root of a dataset")
    ap.add_argument("--tol", type=float, default=1e-6, help="absolute tolerance on metric values (default 1e-6)")
    args = ap.parse_args(argv)
    roots = dict(r.split("=", 1) for r in args.root)
    failed = ran = skipped = 0
    for f in sorted(args.results.glob("*.jsonl")):
        if args.only and not any(s in f.name for s in args.only):
            continue
        for key, rows in group_lines(read_rows(f)).items():
            label, t0 = line_label(key), time.perf_counter()
            with tempfile.TemporaryDirectory(prefix="rerun.") as tmp:
                try:
                    new = rerun_line(rows, args.n, roots, Path(tmp))
                except FileNotFoundError as e:
                    print(f"SKIP {label}: {e}")
                    skipped += 1
                    continue
            old = {r["sample_id"]: r for r in rows}
            problems = [f"{r['sample_id']}: not a committed sample" for r in new if r["sample_id"] not in old]
            for r in new:
                if r["sample_id"] in old:
                    problems += [f"{r['sample_id']}: {d}" for d in differences(old[r["sample_id"]], r, args.tol)]
            ran += 1
            status = "ok  " if not problems and new else "FAIL"
            failed += status == "FAIL"
            print(f"{status} {label}: {len(new)} rows rerun in {time.perf_counter() - t0:.0f} s", flush=True)
            for p in problems[:12]:
                print(f"     {p}")
    print(f"{ran} line(s) rerun, {failed} failed, {skipped} skipped")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
