"""`callibench data synth`: build a CalliTraj-synth dataset root (registered by cli.py)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add ``data synth`` to the ``data`` group."""
    p = groups["data"].add_parser(
        "synth",
        help="generate CalliTraj-synth: synthetic calligraphers writing 6-DoF trajectories, with world-brush scans",
        description="Generate a CalliTraj-synth dataset root: N characters written by the synthetic "
        "calligraphers (Regular and Running), each a CalliTraj MCAP log with the 6-DoF trajectory and a "
        "scan rendered by the calligrapher's world brush (v2: a footprint brush, not the scoring simulator; "
        "--world-gap picks which gap sources are on), the recorded trajectory as a motion-capture rig logs it, plus index.csv and calligrapher-disjoint "
        "splits.json with the `collected` split. Resumable: logs already written are skipped. "
        "Same --seed, same bytes. Needs the stroke data (`callibench data prepare`).",
    )
    p.add_argument("--n", type=int, required=True, help="number of characters (samples) to write")
    p.add_argument("--out", type=Path, required=True, help="dataset root to write (logs/<calligrapher>/<sample>.mcap)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--rate", type=float, default=120.0, help="motion-capture rate in Hz, 100-240 (default 120)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--passes", type=int, default=1, help="simulate-and-compare correction passes per character (default 1)")
    p.add_argument("--world-gap", default="all", metavar="NAME",
                   help="sources of the sim-to-real gap in the world that writes the scans: none (the evaluator's own "
                   "particle brush, v1 ink, exact measurement: the control), brush (footprint world brush), ink (ink load, "
                   "dry-brush streaks, fibre spread), measurement (mocap noise, latency, registration), all (default)")
    p.add_argument("--data", type=Path, default=None, help="data directory with the stroke data (default: the callibench data dir)")
    p.add_argument("--keep-test-chars", action="store_true",
                   help="do not exclude the script test sets' characters (by default they are excluded, and the sets must be built)")
    p.add_argument("--stats", type=Path, default=None, help="also write per-sample stats of this run as JSON")
    p.add_argument("--quiet", "--no-progress", dest="no_progress", action="store_true",
                   help="no progress bar (--no-progress is an alias)")
    p.set_defaults(func=_synth)


def _synth(args: argparse.Namespace) -> int:
    from .synth import WORLD_GAPS, SynthConfig, build_dataset

    if args.world_gap not in WORLD_GAPS:
        raise ValueError(f"--world-gap {args.world_gap!r} is not a world-gap setting: choose one of {', '.join(WORLD_GAPS)}")
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    cfg = SynthConfig(seed=args.seed, rate_hz=args.rate, passes=args.passes, world_gap=args.world_gap)
    t0 = time.perf_counter()
    out = build_dataset(args.out, args.n, cfg, workers=args.workers, data=args.data, progress=not args.no_progress,
                        exclude_test=not args.keep_test_chars)
    dt = time.perf_counter() - t0
    n_new = len(out["written"])
    per = f", {dt / n_new:.1f} s per character" if n_new else ""
    print(f"CalliTraj-synth: {n_new} written, {out['skipped']} already there, {dt:.0f} s{per} -> {args.out}")
    if args.stats is not None:
        args.stats.write_text(json.dumps(out["stats"], indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    return 0
