"""Bring committed result rows to row schema 3: record each row's ``prediction_sha256``.

Schema 3 adds one field, the content hash of the saved prediction
(:func:`callibench.eval.predictions.prediction_sha256`), computed here from the prediction
files as they are on disk (run this BEFORE pruning them); every other field is unchanged.
Rows already at schema 3 are left as they are. Files are rewritten atomically.

    .venv/bin/python scripts/results_schema3.py leaderboard/results
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from callibench.atomic import atomic_write_text
from callibench.eval.predictions import prediction_sha256
from callibench.eval.results import ROW_SCHEMA, read_rows
from callibench.leaderboard import result_files


def upgrade(path: Path) -> int:
    """Rewrite one results file at schema 3; returns the number of rows changed."""
    rows, changed = read_rows(path), 0
    for r in rows:
        if r.get("schema") == 2:
            pf = path.parent / r["prediction"] if r.get("prediction") else None
            if pf is not None and not pf.exists():
                raise SystemExit(f"{path}: row {r['sample_id']}: prediction {r['prediction']} is missing; "
                                 f"restore it (callibench leaderboard --pack archive) before upgrading")
            r["prediction_sha256"] = prediction_sha256(pf) if pf is not None else None
            r["schema"] = ROW_SCHEMA
            changed += 1
    if changed:
        atomic_write_text(path, "".join(json.dumps(r, ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n"
                                        for r in rows))
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="results files or folders")
    args = ap.parse_args(argv)
    for f in result_files(args.paths):
        n = upgrade(f)
        print(f"{f}: {n} row(s) upgraded to schema {ROW_SCHEMA}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
