"""``<run>.summary.json`` beside a run's rows: written by the runner, numbers equal to the
leaderboard's, partial runs marked, provenance (versions, command, git, date) recorded."""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
from pathlib import Path

import pytest

from callibench.cli import main
from callibench.eval.summary import run_summary, summary_path, write_run_summary
from callibench.leaderboard import load_result_rows, summarize

REPO = Path(__file__).resolve().parents[1]


def test_summary_path():
    assert summary_path("runs/a__b.jsonl") == Path("runs/a__b.summary.json")


def test_evaluate_writes_summary_beside_rows(demo_root, tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)  # a git checkout: the revision is recorded
    old = os.umask(0o022)
    try:
        out = tmp_path / "run.jsonl"
        assert main(["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m", "--data",
                     str(demo_root), "--out", str(out), "--limit", "2", "--quiet"]) == 0
    finally:
        os.umask(old)
    path = tmp_path / "run.summary.json"
    assert stat.S_IMODE(path.stat().st_mode) & 0o044 == 0o044  # readable by group and others
    s = json.loads(path.read_text())
    rows = load_result_rows([out])
    assert s["results"] == "run.jsonl" and s["n"] == 2 == len(rows)
    assert s["split_n"] == rows[0]["split_n"] > 2 and s["partial"] is True and s["limit"] == 2
    assert s["line"] == {"dataset": "callibench-demo", "split": "collected", "method": "skeleton", "protocol": "m",
                         "calibration": None, "synthetic": True, "is_reference": False}
    with pytest.warns(UserWarning):
        (g,) = summarize(rows)
    assert set(s["metrics"]) == set(g.stats)
    for name, st in g.stats.items():  # the leaderboard's numbers, bootstrap included
        assert s["metrics"][name] == {"mean": st.mean, "ci_low": st.low, "ci_high": st.high, "n": st.n}
    assert s["failures"]["count"] == sum(1 for r in rows if r["failure"])
    assert s["settings"]["method_version"] == rows[0]["method_version"]
    assert s["versions"]["callibench"] == rows[0]["callibench_version"]
    assert s["command"].startswith("callibench evaluate --method skeleton --split collected --protocol m")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert s["git"]["revision"] == head and isinstance(s["git"]["dirty"], bool)
    when = dt.datetime.fromisoformat(s["date"])
    assert when.tzinfo is not None and abs((dt.datetime.now(dt.timezone.utc) - when).total_seconds()) < 3600

    # the rest of the split: the summary is rewritten, no longer partial
    assert main(["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m", "--data",
                 str(demo_root), "--out", str(out), "--quiet"]) == 0
    s2 = json.loads(path.read_text())
    assert s2["partial"] is False and s2["n"] == s2["split_n"] == len(load_result_rows([out]))


def test_summary_counts_failures_by_stage_and_refuses_mixed_lines():
    rows = [json.loads(x) for x in (REPO / "leaderboard" / "results" / "oracle__callibench-demo__collected__s.jsonl")
            .read_text().splitlines()]
    rows[1] = {**rows[1], "failure": {"stage": "predict", "error": "boom"}, "metrics": {}}
    s = run_summary(rows, n_boot=50, git_dir="/")
    assert s["failures"]["count"] == 1 and s["failures"]["by_stage"] == {"predict": 1}
    assert s["failures"]["first"] == [{"sample_id": rows[1]["sample_id"], "stage": "predict", "error": "boom"}]
    assert s["partial"] is False and s["git"] is None  # / is not a git checkout
    other = {**rows[0], "method": "other"}
    with pytest.raises(ValueError, match="2 lines"):
        run_summary(rows + [other])
    assert write_run_summary("x.jsonl", []) is None
