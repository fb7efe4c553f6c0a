"""Largest metric differences between the rows of a committed results line and a rerun of it.

    .venv/bin/python scripts/compare_result_rows.py COMMITTED.jsonl RERUN.jsonl [--json report.json]

Rows are paired by ``sample_id`` (every rerun row must have a committed row; the rerun may be
limited to the first N samples, e.g. ``scripts/table1_forward_models.py --limit 5 --out DIR``).
For every metric the script prints the largest |rerun - committed| over the pairs and the sample
where it occurs. The line reproduces when |dIoU| <= 0.002, |dclDice| <= 0.002 and |dPSNR| <= 0.05 dB
on every pair (the project's /s tolerance, ``scripts/check_sim_tolerance.py``); the other metrics
are reported only. Unlike ``scripts/check_rerun.py`` (exact hashes, one tolerance for all metrics),
this is for reruns whose predictions legitimately moved at float rounding.
Exit status 0 when the line reproduces, 1 otherwise, 2 when the rerun holds a sample the committed line lacks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from callibench.atomic import atomic_write_text
from callibench.eval.results import read_rows

TOL = {"iou": 0.002, "cldice": 0.002, "psnr": 0.05}


def max_deltas(committed: list[dict[str, Any]], rerun: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per metric: {"max_abs": float, "sample_id": str, "n": pairs with both values, "none_mismatch": int}.

    ``none_mismatch`` counts pairs where exactly one side has no value (a metric that failed or is new).
    Raises ValueError naming the sample when the rerun has a sample the committed line does not.
    """
    old = {r["sample_id"]: r for r in committed}
    out: dict[str, dict[str, Any]] = {}
    for r in rerun:
        if r["sample_id"] not in old:
            raise ValueError(f"rerun sample {r['sample_id']!r} is not in the committed line: compare a rerun of the same line")
        o = old[r["sample_id"]]
        for m, vb in (r.get("metrics") or {}).items():
            va = (o.get("metrics") or {}).get(m)
            d = out.setdefault(m, {"max_abs": 0.0, "sample_id": None, "n": 0, "none_mismatch": 0})
            if va is None or vb is None:
                d["none_mismatch"] += (va is None) != (vb is None)
                continue
            d["n"] += 1
            if abs(vb - va) >= d["max_abs"]:
                d["max_abs"], d["sample_id"] = abs(vb - va), r["sample_id"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("committed", type=Path)
    ap.add_argument("rerun", type=Path)
    ap.add_argument("--json", type=Path, help="also write the per-metric maxima here")
    args = ap.parse_args(argv)
    rerun = [r for r in read_rows(args.rerun) if not r.get("failure")]
    try:
        deltas = max_deltas(read_rows(args.committed), rerun)
    except ValueError as e:
        print(f"compare_result_rows: {args.rerun} against {args.committed}: {e}", file=sys.stderr)
        return 2
    ok = bool(rerun)
    print(f"{args.rerun.name}: {len(rerun)} rerun rows against {args.committed}")
    for m in sorted(deltas):
        d = deltas[m]
        tol = TOL.get(m)
        bad = tol is not None and (d["max_abs"] > tol or d["none_mismatch"])
        ok &= not bad
        flag = "" if tol is None else (" FAIL" if bad else f" ok (tol {tol})")
        print(f"  {m:16s} max |d| {d['max_abs']:.3g} over {d['n']} pairs ({d['sample_id']}){flag}"
              + (f", {d['none_mismatch']} value/None mismatches" if d["none_mismatch"] else ""))
    if args.json:
        atomic_write_text(args.json, json.dumps({"ok": ok, "n": len(rerun), "metrics": deltas}, indent=2) + "\n")
    print("reproduces" if ok else "does NOT reproduce")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
