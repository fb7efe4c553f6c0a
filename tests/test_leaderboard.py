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
        "sample_id": sid, "method": method, "method_version": "1", "is_reference": ref, "dataset": "callitraj-synth-d",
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
    assert "CalliTraj-synth" in md and "mIoU ↑" in md and "oracle/s (reference)" in md and "RMSE" not in md
    assert md.index("*references*") < md.index("oracle/s (reference)")
    assert "**0.2000" in md and "**0.9000" not in md  # best method bold; a reference never is
    assert "| m1/m | 6 (1) |" in md  # n (failed)
    for fmt in ("md", "tex", "html", "csv"):
        assert render_tables(summarize(copy.deepcopy(rows), n_boot=500), fmt) == render_tables(summ, fmt)
    assert "\\textbf{0.2000" in render_tables(summ, "tex") and "<caption>" in render_tables(summ, "html")
    with pytest.raises(ValueError, match="more than once"):
        summarize(rows + [_row("s0")])
    bad = copy.deepcopy(rows)
    bad[0]["protocol_version"] = "2"
    with pytest.raises(ValueError, match="not comparable"):
        summarize(bad)


def test_paper_layouts_forward_ink_trajectory_robot():
    rows = []
    for sp in ("regular", "collected"):
        for i in range(3):
            r = _row(f"{sp}{i}", protocol="s", iou=0.5 + 0.1 * i)
            r["split"] = sp
            r["metrics"].update(cldice=0.8, psnr=20.0 + i, rmse=1.0 + i if sp == "collected" else None)
            rows.append(r)
    for model in ("centerline", "particle"):
        for i in range(3):
            r = _row(f"c{i}", method="oracle", protocol=f"forward:{model}", iou=0.7, ref=False)
            rows.append(r)
    for i in range(3):  # the other accepted form: method = forward model, protocol = "forward"
        rows.append(_row(f"c{i}", method="surrogate", protocol="forward", iou=0.6))
    for i in range(4):
        r = _row(f"c{i}", method="m1", protocol="robot", iou=0.6, failure={"stage": "ik", "error": "x"} if i == 3 else None)
        r["robot"] = {"pos_err_mean_mm": 0.2 * (i + 1), "pos_err_max_mm": 1.0, "ori_err_mean_deg": 0.5,
                      "reachability": 1.0, "limit_violations": 0, "arm": "ur5e", "control_rate_hz": 100.0}
        rows.append(r)
    summ = summarize(rows, n_boot=200)
    md = render_tables(summ, "md")
    heads = [line for line in md.splitlines() if line.startswith("### ")]
    assert [h.split(".")[0].split(":")[0] for h in heads] == ["### Table I", "### Table II", "### Table III", "### Table IV",
                                                "### All metrics", "### All metrics"]
    t1 = md[md.index("### Table I."):md.index("### Table II.")]
    assert "| centerline |" in t1 and "| particle |" in t1 and "| surrogate |" in t1 and "mIoU ↑" in t1
    t2 = md[md.index("### Table II."):md.index("### Table III.")]
    assert "regular: clDice ↑" in t2 and "collected (CalliTraj-synth callitraj-synth-d): PSNR (dB) ↑" in t2
    assert "| m1/s | 3 (0) |" in t2
    t3 = md[md.index("### Table III."):md.index("### Table IV.")]
    assert "RMSE (mm) ↓" in t3 and "regular" not in t3
    t4 = md[md.index("### Table IV."):md.index("### All metrics")]
    assert "| m1 on ur5e, 100 Hz | 4 (1) |" in t4 and "pos_err_mean (mm) ↓" in t4 and "reachability ↑" in t4
    assert "**0.50 [0.30, 0.70]**" in t4  # mean of 0.2, 0.4, 0.6, 0.8 over all four rows with a value, bold (best)
    tex, page, csv = (render_tables(summ, f) for f in ("tex", "html", "csv"))
    assert tex.count("\\begin{table}") == md.count("### ") and "RMSE (mm) $\\downarrow$" in tex
    assert page.count("<table class=\"lb\">") == md.count("### ")
    assert "robot.reachability" in csv and ",ur5e,100," in csv


def test_committed_tables_are_current_with_the_committed_rows(tmp_path, monkeypatch):
    """Rebuild every committed table from the committed rows in tmp and compare the bytes."""
    from callibench.cli import main

    monkeypatch.chdir(REPO)
    assert main(["leaderboard", "--results", "leaderboard/results", "--write", str(tmp_path)]) == 0
    for name in ("README.md", "leaderboard.tex", "index.html", "leaderboard.csv", "comparisons.md"):
        assert (tmp_path / name).read_bytes() == (LB / name).read_bytes(), f"{name}: rebuild with bash leaderboard/make.sh"
    summ = summarize(load_result_rows(sorted((LB / "results").glob("*.jsonl"))))
    g = {x.label: x for x in summ}
    assert g["oracle/s"].stats["rmse"].mean == pytest.approx(0.0, abs=1e-9)
    assert g["oracle/s"].stats["orientation_mae"].mean == pytest.approx(0.0, abs=1e-6)
    assert {"skeleton/m", "skeleton/s", "skeleton/s (callirewrite)"} <= set(g)


def test_demo_data_is_not_called_callitraj_synth():
    rows = [_row(f"s{i}", iou=0.5) for i in range(3)]
    for r in rows:
        r["dataset"] = "callibench-demo"
    md = render_tables(summarize(rows, n_boot=50), "md")
    assert "synthetic demo set (synthetic; dataset callibench-demo)" in md and "CalliTraj-synth" not in md
    for r in rows:
        r["dataset"] = "fonts"
    md = render_tables(summarize(rows, n_boot=50), "md")
    assert "synthetic set (synthetic; dataset fonts)" in md and "CalliTraj-synth" not in md


def test_table_five_holds_callimaster_and_its_ablations_on_collected_only():
    def line(method, split="collected", protocol="s", iou=0.5):
        out = []
        for i in range(3):
            r = _row(f"{split}{i}", method=method, protocol=protocol, iou=iou + 0.01 * i)
            r["split"] = split
            r["metrics"].update(cldice=0.8, psnr=20.0, boundary_f=0.3)
            out.append(r)
        return out

    only_full = line("callimaster") + line("skeleton")
    assert "### Table V" not in render_tables(summarize(only_full, n_boot=100), "md")  # nothing to compare with
    rows = only_full + line("callimaster-nomi", iou=0.2) + line("callimaster-nomi", split="regular")
    rows += line("callimaster-nopt", protocol="m")  # /m is not Table V
    md = render_tables(summarize(rows, n_boot=100), "md")
    t5 = md[md.index("### Table V."):md.index("### All metrics")]
    assert "| callimaster/s | 3 (0) |" in t5 and "| callimaster-nomi/s | 3 (0) |" in t5
    assert "skeleton" not in t5 and "callimaster-nopt" not in t5 and "regular" not in t5
    assert "mIoU ↑" in t5 and "boundary" in t5.lower()
    assert "**0.5100 [" in t5  # the full method's mean IoU (0.50, 0.51, 0.52) is the best, bold
