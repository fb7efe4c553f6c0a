"""Paired comparison of two result runs (callibench.compare, `callibench compare`)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from callibench.compare import compare_rows, paired_bootstrap_ci, to_markdown
from callibench.leaderboard import bootstrap_ci


def _rows(method: str, values: dict[str, list[float | None]], *, failed: set[int] = frozenset(),
          ids: list[str] | None = None, **over):
    n = len(next(iter(values.values())))
    ids = ids or [f"s{i:03d}" for i in range(n)]
    rows = []
    for i, sid in enumerate(ids):
        r = {"sample_id": sid, "method": method, "protocol": "s", "dataset": "toy", "split": "collected",
             "dataset_hash": "abc", "metric_versions": {"iou": "1", "rmse": "1"}, "synthetic": True,
             "output_kind": "6dof", "calibration": None, "failure": None,
             "metrics": {k: v[i] for k, v in values.items()}}
        if i in failed:
            r["failure"] = {"stage": "predict", "reason": "boom"}
            r["metrics"] = {k: None for k in values}
        r.update(over)
        rows.append(r)
    return rows


def test_paired_ci_matches_normal_approximation():
    # Closed form: for n large the bootstrap interval of a mean difference is close to
    # mean +- 1.96 sd / sqrt(n) of the paired differences.
    rng = np.random.default_rng(1)
    x = rng.normal(size=400)
    a, b = x + rng.normal(0.05, 0.1, size=400), x
    d = a - b
    mean, lo, hi = paired_bootstrap_ci(a, b, n_boot=4000, seed=3)
    half = 1.96 * d.std(ddof=1) / math.sqrt(d.size)
    assert mean == pytest.approx(d.mean(), abs=1e-15)
    assert lo == pytest.approx(d.mean() - half, rel=0.05, abs=0.002)
    assert hi == pytest.approx(d.mean() + half, rel=0.05, abs=0.002)


def test_pairing_narrows_the_interval_for_correlated_runs():
    # A and B share per-sample difficulty (x); the per-run intervals overlap widely while the
    # paired interval of their small constant-ish difference excludes zero.
    rng = np.random.default_rng(2)
    x = rng.uniform(0.3, 0.9, size=60)
    a, b = x + 0.01 + rng.normal(0, 0.002, size=60), x
    _, alo, ahi = bootstrap_ci(a)
    _, blo, bhi = bootstrap_ci(b)
    assert alo < bhi and blo < ahi  # the leaderboard intervals overlap
    _, lo, hi = paired_bootstrap_ci(a, b)
    assert lo > 0 and hi - lo < 0.1 * (ahi - alo)


def test_paired_ci_rejects_bad_input():
    with pytest.raises(ValueError, match="equal lengths"):
        paired_bootstrap_ci([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="at least one"):
        paired_bootstrap_ci([], [])
    assert paired_bootstrap_ci([2.0], [0.5]) == (1.5, 1.5, 1.5)


def test_verdicts_follow_the_metric_direction_and_the_exact_wilcoxon_p():
    # Six samples, A better on every one: iou higher, rmse lower. The exact two-sided
    # signed-rank p for 6 same-sign differences is 2 / 2**6 = 0.03125.
    iou_b = [0.5, 0.6, 0.7, 0.55, 0.65, 0.75]
    rmse_b = [3.0, 2.0, 4.0, 5.0, 1.0, 6.0]
    a = _rows("m1", {"iou": [v + 0.01 * (i + 1) for i, v in enumerate(iou_b)],
                     "rmse": [v - 0.1 * (i + 1) for i, v in enumerate(rmse_b)]})
    b = _rows("m2", {"iou": iou_b, "rmse": rmse_b})
    c = compare_rows(a, b)
    by = {m.metric: m for m in c.metrics}
    assert [m.metric for m in c.metrics] == ["iou", "rmse"]
    for name in ("iou", "rmse"):
        m = by[name]
        assert (m.wins_a, m.ties, m.wins_b) == (6, 0, 0)
        assert m.verdict == "A better"
        assert m.wilcoxon_p == pytest.approx(0.03125)
    assert by["iou"].diff == pytest.approx(0.035)
    assert by["rmse"].diff == pytest.approx(-0.35)
    # Swapping the runs swaps the verdict and the sign.
    c2 = compare_rows(b, a)
    assert {m.metric: m.verdict for m in c2.metrics} == {"iou": "B better", "rmse": "B better"}
    assert c2.metrics[0].diff == pytest.approx(-0.035)


def test_identical_runs_are_all_ties():
    a = _rows("m1", {"iou": [0.5, 0.6, 0.7]})
    c = compare_rows(a, _rows("m2", {"iou": [0.5, 0.6, 0.7]}))
    m = c.metrics[0]
    assert (m.wins_a, m.ties, m.wins_b, m.diff, m.wilcoxon_p, m.verdict) == (0, 3, 0, 0.0, None, "no clear difference")


def test_failures_missing_values_and_unpaired_samples_are_counted():
    a = _rows("m1", {"iou": [0.5, 0.6, 0.7, None]}, failed={1}, ids=["a", "b", "c", "d"])
    b = _rows("m2", {"iou": [0.4, 0.5, 0.6]}, ids=["a", "b", "e"])
    c = compare_rows(a, b)
    assert (c.n_a, c.n_b, c.n_common, c.only_a, c.only_b, c.failed_a, c.failed_b) == (4, 3, 2, 2, 1, 1, 0)
    m = c.metrics[0]
    assert m.n_pairs == 1 and m.n_missing_a == 1 and m.n_missing_b == 0
    text = to_markdown(c)
    assert "only in A 2, only in B 1" in text and "failed: A 1, B 0" in text and "no value: A 1, B 0" in text


def test_runs_on_different_data_are_refused():
    a = _rows("m1", {"iou": [0.5, 0.6]})
    b = _rows("m2", {"iou": [0.5, 0.6]}, dataset_hash="zzz")
    with pytest.raises(ValueError, match="dataset_hash"):
        compare_rows(a, b)
    dup = a + a[:1]
    with pytest.raises(ValueError, match="appears twice"):
        compare_rows(dup, a)


def test_cli_compare_writes_json_and_plot(tmp_path):
    fa, fb = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    fa.write_text("".join(json.dumps(r) + "\n" for r in _rows("m1", {"iou": [0.6, 0.7, 0.8, 0.9]})))
    fb.write_text("".join(json.dumps(r) + "\n" for r in _rows("m2", {"iou": [0.5, 0.6, 0.7, 0.85]})))
    out = subprocess.run([sys.executable, "-m", "callibench", "compare", str(fa), str(fb), "--json",
                          str(tmp_path / "c.json"), "--plot", str(tmp_path / "c.png")],
                         capture_output=True, text=True, check=True)
    assert "A = m1/s, B = m2/s" in out.stdout and "(synthetic)" in out.stdout
    got = json.loads((tmp_path / "c.json").read_text())
    assert got["metrics"][0]["wins_a"] == 4
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    bad = subprocess.run([sys.executable, "-m", "callibench", "compare", str(fa), str(tmp_path / "nope.jsonl")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "nope.jsonl" in bad.stderr


def test_reference_comparisons_pair_lines_by_family():
    from callibench.compare import reference_comparisons

    ref = _rows("oracle", {"iou": [0.9, 0.8, 0.85, 0.95]}, is_reference=True)
    worse = _rows("meth", {"iou": [0.7, 0.6, 0.66, 0.8]}, protocol="m", output_kind="centerline")
    tied = _rows("other", {"iou": [0.91, 0.79, 0.86, 0.94]})
    robot_ref = _rows("oracle", {"iou": [0.5, 0.5, 0.5, 0.5]}, protocol="robot", is_reference=True)
    fwd = _rows("particle", {"iou": [0.1, 0.1, 0.1, 0.1]}, protocol="forward")
    text = reference_comparisons(ref + worse + tied + robot_ref + fwd, n_boot=500)
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")][1:]
    assert len(lines) == 2, text  # the /m and /s lines against oracle/s; robot ref has no robot method; forward skipped
    by = {ln.split(" | ")[0][2:]: ln for ln in lines}
    assert "▼" in by["meth/m"] and "-0.1850" in by["meth/m"]  # (-0.2 - 0.2 - 0.19 - 0.15) / 4
    assert "≈" in by["other/s"]
    assert "(synthetic)" in text
    assert reference_comparisons(worse + tied) == ""  # no reference: nothing to pair
