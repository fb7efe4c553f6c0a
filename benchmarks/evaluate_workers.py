"""Wall time of ``callibench evaluate`` with ``--workers N`` against ``--workers 1`` on the same samples,
in one run, and whether the two results files are equal except timings.

    .venv/bin/python benchmarks/evaluate_workers.py --split regular --limit 40 --protocol m [--workers 2]
    .venv/bin/python benchmarks/evaluate_workers.py --split collected --data ROOT --limit 8 --protocol s \\
        --method skeleton

Prints both wall times (s), the ratio N-workers / 1-worker, the 1-minute load average before and
after (the machine may be shared: a ratio measured under load is not the pool's alone) and the
row equality. Worker start-up (a fresh interpreter per worker, the method's setup) is included.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def _rows(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    for r in rows:
        r.pop("timings")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run both and print the ratio; exit 1 when the files differ beyond timings."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", default="skeleton")
    ap.add_argument("--split", default="regular")
    ap.add_argument("--data", default=None)
    ap.add_argument("--protocol", default="m")
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    from callibench.eval.runner import evaluate
    from callibench.eval.splits import load_split
    from callibench.methods import get_method
    from callibench.protocols import get_protocol

    src = load_split(args.split, args.data)
    proto = get_protocol(args.protocol)
    load0 = os.getloadavg()[0]
    wall = {}
    with tempfile.TemporaryDirectory() as d:
        for w in (1, args.workers):
            out = Path(d) / f"w{w}" / "rows.jsonl"
            t0 = time.perf_counter()
            evaluate(get_method(args.method), src, proto, out, limit=args.limit, progress=False, workers=w)
            wall[w] = time.perf_counter() - t0
        a, b = _rows(Path(d) / "w1" / "rows.jsonl"), _rows(Path(d) / f"w{args.workers}" / "rows.jsonl")
    same = a == b
    print(f"{args.method} /{args.protocol} on {src.dataset} {src.split}, {len(a)} samples, {os.cpu_count()} CPUs")
    print(f"workers 1: {wall[1]:.1f} s   workers {args.workers}: {wall[args.workers]:.1f} s   "
          f"ratio {wall[args.workers] / wall[1]:.2f}   (load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after)")
    print(f"rows equal except timings: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
