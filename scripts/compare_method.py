#!/usr/bin/env python3
"""Paired comparisons of one method's lines against every other method's line on the same
dataset, split, protocol and calibration, over the committed rows (``callibench compare`` per pair).

Usage: scripts/compare_method.py METHOD [--results leaderboard/results] [--metric M ...] [--out FILE.md]

Writes a Markdown table: one row per (line, other method), per metric the mean difference
METHOD - other with its paired bootstrap 95 % interval and the number of paired samples.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from callibench.eval.results import parse_result_filename
from callibench.atomic import atomic_write_text


def _row(cb: str, mine: Path, other_file: Path, other: str, metrics: list[str]) -> str:
    """One Markdown row: ``callibench compare mine other_file`` on ``metrics``."""
    with tempfile.TemporaryDirectory() as td:
        j = Path(td) / "c.json"
        cmd = [cb, "compare", str(mine), str(other_file), "--json", str(j)] + sum((["--metric", m] for m in metrics), [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            return f"| {mine.stem} | {other} | – | " + " | ".join("error" for _ in metrics) + " |"
        data = json.loads(j.read_text())
    cells, n = [], "–"
    for m in metrics:
        d = next((x for x in data.get("metrics", []) if x.get("metric") == m), None)
        if not d or d.get("diff") is None:
            cells.append("–")
            continue
        n = d.get("n_pairs", n)
        cells.append(f"{d['diff']:+.4f} [{d['diff_low']:+.4f}, {d['diff_high']:+.4f}]")
    return f"| {mine.stem} | {other} | {n} | " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("method")
    ap.add_argument("--results", default="leaderboard/results")
    ap.add_argument("--metric", action="append", default=None)
    ap.add_argument("--out", default=None, help="Markdown file to write (default: print)")
    args = ap.parse_args(argv)
    metrics = args.metric or ["iou", "cldice", "psnr", "enc", "boundary_f"]
    lines: dict[tuple, dict[str, Path]] = {}
    for f in sorted(Path(args.results).glob("*.jsonl")):
        try:
            key = parse_result_filename(f.name)
        except ValueError:
            continue
        if key.shard != (0, 1):
            continue
        # A 6-DoF line (no calibration) is paired with every calibration of the centerline lines.
        rest = (key.dataset, key.split, key.protocol, key.arm or "")
        label = key.method + (f" ({key.calibration})" if key.calibration else "")
        lines.setdefault(rest, {})[label] = f
    out = ["| line | other | n | " + " | ".join(f"Δ{m} [95% CI]" for m in metrics) + " |",
           "|---|---|---:|" + "---:|" * len(metrics)]
    cb = str(Path(sys.executable).with_name("callibench"))
    for rest, by_method in sorted(lines.items()):
        for mine_label, mine in sorted(by_method.items()):
          if mine_label.split(" (")[0] != args.method:
            continue
          for other, f in sorted(by_method.items()):
            if other.split(" (")[0] == args.method:
                continue
            if "(" in mine_label and "(" in other and mine_label.split(" (")[1] != other.split(" (")[1]:
                continue  # centerline vs centerline: same calibration only
            out.append(_row(cb, mine, f, other, metrics))
    text = "\n".join(out) + "\n"
    if args.out:
        atomic_write_text(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
