"""Leaderboard: bootstrap intervals, grouping, failures counted, formats, committed tables current."""

import copy
from pathlib import Path

import numpy as np
import pytest

from callibench.leaderboard import bootstrap_ci, load_result_rows, render_tables, summarize

REPO = Path(__file__).resolve().parents[1]
LB = REPO / "leaderboard"


def _row(sid, method="m1", protocol="m", iou=0.5, failure=None, ref=False):
    return {
        "sample_id": sid, "method": method, "method_version": "1", "is_reference": ref, "dataset": "d",
        "dataset_hash": "h", "synthetic": True, "split": "collected", "protocol": protocol, "protocol_version": "1",
        "protocol_hash": "p", "calibration": None, "seed": 0, "metric_versions": {"iou": "1"},
        "metrics": {"iou": None if failure else iou, "rmse": None}, "failure": failure,
    }


def test_bootstrap_ci_contains_the_mean_and_narrows():
    rng = np.random.default_rng(1)
    small, large = rng.normal(1.0, 1.0, 10), rng.normal(1.0, 1.0, 1000)
    m, lo, hi = bootstrap_ci(small, seed=0)
    assert lo <= m <= hi and m == pytest.approx(small.mean())
    M, LO, HI = bootstrap_ci(large, seed=0)
    assert LO <= M <= HI and (HI - LO) < (hi - lo) / 4
    assert bootstrap_ci(small, seed=0) == (m, lo, hi)  # seeded
    assert bootstrap_ci([2.0]) == (2.0, 2.0, 2.0)
    with pytest.raises(ValueError):
        bootstrap_ci([])


def test_summary_counts_failures_marks_references_and_is_deterministic():
    rows = [_row(f"s{i}", iou=0.1 * i) for i in range(5)] + [_row("s5", failure={"stage": "predict", "error": "x"})]
    rows += [_row(f"s{i}", method="oracle", protocol="s", iou=0.9, ref=True) for i in range(6)]
    rows += [_row(f"s{i}", method="m2", iou=0.2) for i in range(6)]
    summ = summarize(rows, n_boot=500)
    g = {x.label: x for x in summ}
    assert g["m1/m"].n == 6 and g["m1/m"].n_failed == 1 and g["m1/m"].stats["iou"].n == 5
    assert g["oracle/s"].is_reference
    md = render_tables(summ, "md")
    assert "CalliTraj-synth" in md and "iou ↑" in md and "oracle/s (reference)" in md and "rmse" not in md
    assert md.index("*references*") < md.index("oracle/s (reference)")
    assert "**0.2000" in md and "**0.9000" not in md  # best method bold; a reference never is
    for fmt in ("md", "tex", "html", "csv"):
        assert render_tables(summarize(copy.deepcopy(rows), n_boot=500), fmt) == render_tables(summ, fmt)
    assert "\\textbf{0.2000" in render_tables(summ, "tex") and "<caption>" in render_tables(summ, "html")
    with pytest.raises(ValueError, match="more than once"):
        summarize(rows + [_row("s0")])
    bad = copy.deepcopy(rows)
    bad[0]["protocol_version"] = "2"
    with pytest.raises(ValueError, match="not comparable"):
        summarize(bad)


def test_committed_tables_are_current_with_the_committed_rows():
    files = sorted((LB / "results").glob("*.jsonl"))
    assert files, "leaderboard/results/ holds the committed rows"
    summ = summarize(load_result_rows(files))
    for fmt, name in (("md", "README.md"), ("tex", "leaderboard.tex"), ("html", "index.html"), ("csv", "leaderboard.csv")):
        assert (LB / name).read_text(encoding="utf-8") == render_tables(summ, fmt), f"rebuild with bash leaderboard/make.sh"
    g = {x.label: x for x in summ}
    assert g["oracle/s"].stats["rmse"].mean == pytest.approx(0.0, abs=1e-9)
    assert g["oracle/s"].stats["orientation_mae"].mean == pytest.approx(0.0, abs=1e-6)
