"""Results that fit in git: the committed leaderboard stays under its budget, keeps predictions
only for the documented subset, and every committed row is vouched for by its prediction hash."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from callibench.eval.budget import BUDGET_BYTES, PAIR_MODELS, committed_ids, prediction_files, tree_bytes
from callibench.eval.check import check_results
from callibench.eval.results import group_lines, read_rows

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "leaderboard" / "results"
TABLES_ROWS = 15_000  # rows of Tables I-V complete (issue 13)

pytestmark = pytest.mark.skipif(not RESULTS.is_dir(), reason="no committed leaderboard/results")


def _lines():
    for f in sorted(RESULTS.glob("*.jsonl")):
        for rows in group_lines(read_rows(f)).values():
            yield f, rows


def test_leaderboard_is_under_budget_now_and_projected_with_tables_one_to_five():
    now = tree_bytes(REPO / "leaderboard")
    assert now < BUDGET_BYTES, f"leaderboard/ is {now / 2**20:.1f} MiB"
    line_bytes, pair_bytes, n_rows = 0, 0, 0
    for f, rows in _lines():
        kept = [p for r in rows if r["sample_id"] in committed_ids(rows) for p in prediction_files(f, r) if p.exists()]
        size = sum(len(json.dumps(r, sort_keys=True)) + 1 for r in rows) + sum(p.stat().st_size for p in kept)
        if rows[0]["protocol"] == "forward" and rows[0]["method"] in PAIR_MODELS:
            pair_bytes += size  # Table I is complete already: one split, every pair kept
        else:
            line_bytes, n_rows = line_bytes + size, n_rows + len(rows)
    # Projection: Tables I-V at 15,000 rows, the other lines at today's bytes per row (its row
    # and its share of its line's committed predictions), Table I's pairs as committed, and
    # everything else in leaderboard/ (tables, figures) as it is.
    other = tree_bytes(REPO / "leaderboard") - tree_bytes(RESULTS)
    projected = line_bytes / n_rows * TABLES_ROWS + pair_bytes + other
    print(f"now {now / 2**20:.1f} MiB, projected {projected / 2**20:.1f} MiB "
          f"({line_bytes / n_rows:.0f} B per row, pairs {pair_bytes / 2**20:.1f} MiB, other {other / 2**20:.1f} MiB)")
    assert projected < BUDGET_BYTES, f"projected {projected / 2**20:.1f} MiB"


def test_only_the_documented_subset_of_predictions_is_committed():
    named = set()
    for f, rows in _lines():
        keep = committed_ids(rows)
        for r in rows:
            for p in prediction_files(f, r):
                named.add(p.resolve())
                if p.exists():
                    assert r["sample_id"] in keep, f"{p} is outside the committed subset of its line"
        if not (rows[0]["protocol"] == "forward" and rows[0]["method"] in PAIR_MODELS):
            assert all((f.parent / r["prediction"]).exists() for r in rows if r["sample_id"] in keep)
    stray = [p for p in RESULTS.rglob("*") if p.is_file() and p.suffix != ".jsonl" and p.resolve() not in named]
    assert stray == [], f"files no row names: {stray[:3]}"


def test_committed_rows_pass_check_results_with_absent_predictions():
    files = sorted(RESULTS.glob("*.jsonl"))
    rows = [r for f in files for r in read_rows(f)]
    assert rows and all(r["prediction"] is None or len(r["prediction_sha256"]) == 16 for r in rows)
    problems, summary = check_results(files)
    assert problems == [] and summary["rows"] == len(rows)
