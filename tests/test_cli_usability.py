"""What a new user meets at the command line (issue 22): suggestions, help text, one-line
warnings, the limit of a partial run named, one flag name per idea."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from callibench.cli import build_parser, main
from callibench.errors import suggest

REPO = Path(__file__).resolve().parents[1]
DEMO_ROWS = REPO / "leaderboard" / "results" / "oracle__callibench-demo__collected__s.jsonl"


def _limited_run(folder: Path, n: int = 2) -> Path:
    """The first ``n`` committed demo rows, as `evaluate --limit n` writes them."""
    rows = [json.loads(x) for x in DEMO_ROWS.read_text().splitlines()[:n]]
    assert rows and rows[0]["split_n"] > n  # the split is bigger: the run is partial
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / DEMO_ROWS.name
    out.write_text("".join(json.dumps({**r, "limit": n}) + "\n" for r in rows))
    return out


def test_misspelt_subcommand_is_suggested(capsys):
    with pytest.raises(SystemExit) as e:
        main(["evalute"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'evalute'; did you mean 'evaluate'?" in err


def test_misspelt_group_subcommand_is_suggested(capsys):
    with pytest.raises(SystemExit):
        main(["data", "valdate"])
    assert "did you mean 'validate'?" in capsys.readouterr().err


def test_no_suggestion_without_a_shared_character(capsys):
    # 'x' shares nothing with m, s, robot, forward: no "did you mean 's'"
    assert suggest("x", ["m", "s", "robot", "forward"]) == ""
    with pytest.raises(ValueError, match="cutoff"):
        suggest("x", ["s"], cutoff=0.0)
    assert main(["evaluate", "--split", "collected", "--method", "oracle", "--protocol", "x"]) == 2
    err = capsys.readouterr().err
    assert "unknown protocol 'x'" in err and "did you mean" not in err


def test_help_texts_have_no_doubled_percent_and_descriptions(capsys):
    parser = build_parser()
    sub = {a.dest: a for a in parser._actions if a.dest == "command"}["command"]
    with pytest.raises(SystemExit):
        main(["compare", "--help"])
    out = capsys.readouterr().out
    assert "95% interval" in out and "%%" not in out
    data = {a.dest: a for a in sub.choices["data"]._actions if a.dest == "data_command"}["data_command"]
    for p in (sub.choices["demo"], data.choices["info"], data.choices["validate"], data.choices["index"]):
        assert p.description and len(p.description) > 60, p.prog


def test_leaderboard_partial_run_warns_in_one_plain_line(tmp_path, capsys):
    _limited_run(tmp_path / "res")
    assert main(["leaderboard", str(tmp_path / "res"), "--n-boot", "50"]) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert lines == ["callibench: warning: callibench-demo/collected/oracle/s: 2 of 5 samples have rows "
                     "(a shard or part of the run is missing)"]
    assert "UserWarning" not in err and ".py:" not in err


def test_check_results_names_the_limit(tmp_path, capsys):
    _limited_run(tmp_path / "res")
    assert main(["check-results", str(tmp_path / "res")]) == 1
    out = capsys.readouterr().out
    assert "2 of 5 samples present" in out and "--limit 2" in out


@pytest.mark.parametrize("argv,dest,value", [
    (["convert", "csv", "a.csv", "--time-unit", "s", "--position-unit", "mm", "--out", "o.mcap"], "output", Path("o.mcap")),
    (["convert", "csv", "a.csv", "--time-unit", "s", "--position-unit", "mm", "--output", "o.mcap"], "output", Path("o.mcap")),
    (["convert", "csv", "a.csv", "--time-unit", "s", "--position-unit", "mm", "-o", "o.mcap"], "output", Path("o.mcap")),
    (["data", "synth", "--n", "1", "--out", "r", "--quiet"], "no_progress", True),
    (["data", "synth", "--n", "1", "--out", "r", "--no-progress"], "no_progress", True),
    (["data", "synth", "--n", "1", "--out", "r"], "no_progress", False),
])
def test_one_flag_name_per_idea_old_spellings_kept(argv, dest, value):
    assert getattr(build_parser().parse_args(argv), dest) == value
