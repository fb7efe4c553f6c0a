"""`callibench check-results`: schema, coverage of the split, duplicates, consistent versions."""

import json

import pytest

from callibench.cli import main
from callibench.data.demo import write_demo_root
from callibench.eval.check import check_results
from callibench.eval.runner import evaluate
from callibench.eval.splits import load_split
from callibench.methods import get_method
from callibench.protocols import ProtocolM


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """The two shards of skeleton /m on the demo's collected split (5 samples)."""
    d = tmp_path_factory.mktemp("res")
    src = load_split("collected", write_demo_root(d / "demo"))
    paths = []
    for i in range(2):
        p = d / f"skeleton__callibench-demo__collected__m__shard-{i}-of-2.jsonl"
        evaluate(get_method("skeleton"), src, ProtocolM(), p, shard=(i, 2), progress=False)
        paths.append(p)
    return paths


def _lines(p):
    return [json.loads(x) for x in p.read_text().splitlines()]


def _write(p, rows, tail=""):
    p.write_text("".join(json.dumps(r) + "\n" for r in rows) + tail)


def test_both_shards_together_pass(shards, capsys):
    problems, summary = check_results(shards)
    assert problems == [] and summary["rows"] == 5
    assert list(summary["runs"].values()) == [{"n": 5, "expected": 5, "failed": 0, "metric_failures": 0}]
    assert main(["check-results", *map(str, shards)]) == 0
    assert "ok: 5 rows, 1 run(s)" in capsys.readouterr().out


def test_one_shard_alone_is_not_full_coverage(shards):
    problems, _ = check_results(shards[:1])
    assert len(problems) == 1 and "3 of 5 samples present (shards given: 0/2)" in problems[0]


def test_every_problem_is_listed_and_exit_1(shards, tmp_path, capsys):
    a, b = _lines(shards[0]), _lines(shards[1])
    bad = tmp_path / "bad.jsonl"
    rows = a + b + [dict(b[0])]  # a duplicate
    rows[0] = dict(rows[0], method_version="2")  # inconsistent version
    rows[1] = {k: v for k, v in rows[1].items() if k != "seed"}  # schema: missing field
    rows[2] = dict(rows[2], metrics=dict(rows[2]["metrics"], iou="high"))  # not a number
    rows[3] = dict(rows[3], prediction=f"nowhere/{rows[3]['sample_id']}.npz", prediction_sha256=None)  # missing, no hash
    _write(bad, rows, tail='{"sample_id": "cut sh')  # a truncated last line
    problems, _ = check_results([bad], check_names=False)
    text = "\n".join(problems)
    for want in ("last line has no newline", "missing field 'seed'", "metric 'iou' = 'high'",
                 f"saved prediction nowhere/{rows[3]['sample_id']}.npz is missing", "twice", "rows disagree on 'method_version'"):
        assert want in text, want
    assert main(["check-results", "--any-name", str(bad)]) == 1
    out = capsys.readouterr().out
    assert out.count("problem: ") == len(problems) >= 6


def test_file_names_are_parsed_and_held_to_their_rows(shards, tmp_path):
    rows = _lines(shards[0]) + _lines(shards[1])
    odd = tmp_path / "bad.jsonl"
    _write(odd, rows)
    (problem,) = check_results([odd])[0]
    assert str(odd) in problem and "file name does not parse" in problem
    assert check_results([odd], check_names=False)[0] == []
    wrong = tmp_path / "skeleton__callibench-demo__collected__s__sim.jsonl"  # rows are /m, no calibration
    _write(wrong, rows)
    problems = check_results([wrong])[0]
    assert problems and all(str(wrong) in p for p in problems)
    assert "'protocol', 'calibration'" in problems[0] and "protocol='m'" in problems[0]


def test_absent_predictions_are_accepted_when_their_hash_is_recorded(shards, tmp_path):
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(shards[0].parent, d)
    files = sorted(d.glob("*.jsonl"))
    rows = [r for f in files for r in _lines(f)]
    assert all(len(r["prediction_sha256"]) == 16 for r in rows)
    gone = d / rows[0]["prediction"]
    gone.unlink()  # not committed: the recorded hash vouches for it
    assert check_results(files)[0] == []
    other = d / rows[1]["prediction"]
    shutil.copy(d / rows[2]["prediction"], other)  # a file that is not the row's prediction
    (problem,) = check_results(files)[0]
    assert rows[1]["prediction"] in problem and "content hash" in problem


def test_rows_of_another_split_version_do_not_merge(shards, tmp_path):
    a, b = _lines(shards[0]), _lines(shards[1])
    other = tmp_path / "other.jsonl"
    _write(other, [dict(r, dataset_hash="0" * 16) for r in b])
    problems, _ = check_results([shards[0], other])
    assert any("rows disagree on 'dataset_hash'" in p for p in problems)
    assert main(["check-results", str(tmp_path / "missing.jsonl")]) == 1
