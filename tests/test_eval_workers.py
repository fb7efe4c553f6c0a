"""--workers and --shard of the evaluation: a pool's file equals one process's except timings,
resume and bad values behave as in one process, a killed worker costs one failure row, and
shard files run as separate processes merge into a single run's file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from callibench.cli import main
from callibench.eval.merge import merge_result_files
from callibench.eval.pool import WORKER_STAGE, check_workers
from callibench.eval.results import read_rows
from callibench.eval.runner import evaluate
from callibench.eval.splits import load_split
from callibench.methods import get_method
from callibench.methods_builtin.oracle import OracleMethod
from callibench.protocols import ProtocolM, ProtocolS
from callibench.sim import BrushParams

TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)
CLI = [sys.executable, "-m", "callibench.cli"]


class FaultyOracle(OracleMethod):
    """The oracle, except on ``bad_id``: ``mode`` "kill" SIGKILLs its own process, "raise" raises.
    At module level so that spawned workers can unpickle it."""

    name = "faulty-oracle"

    def __init__(self, bad_id: str | None = None, mode: str = "kill") -> None:
        self.bad_id, self.mode = bad_id, mode

    def predict(self, image, canvas, *, sample_id, reference=None):
        if sample_id == self.bad_id:
            if self.mode == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            raise RuntimeError("faulty on purpose")
        return super().predict(image, canvas, sample_id=sample_id, reference=reference)


def _lines(path: Path) -> list[dict]:
    """The file's rows, line by line, without timings (the only field a pool may change)."""
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    for r in rows:
        r.pop("timings")
    return rows


def test_workers_2_equals_workers_1_under_m_and_s(demo_root, tmp_path):
    src = load_split("collected", demo_root)
    for proto, method, limit in ((ProtocolM(), "skeleton", 5), (ProtocolS(brush=TINY), "oracle", 3)):
        a, b = tmp_path / "w1" / "r.jsonl", tmp_path / "w2" / "r.jsonl"
        evaluate(get_method(method), src, proto, a, limit=limit, progress=False, workers=1)
        rows = evaluate(get_method(method), src, proto, b, limit=limit, progress=False, workers=2)
        la, lb = _lines(a), _lines(b)
        assert len(la) == limit and [r["sample_id"] for r in lb] == list(src.ids[:limit])  # the split's order
        assert la == lb
        assert [r["sample_id"] for r in rows] == list(src.ids[:limit])
        assert all(r["failure"] is None for r in rows)
        # the saved predictions are the same content
        assert [r["prediction_sha256"] for r in la] == [r["prediction_sha256"] for r in lb]
        for p in (a, b):
            p.unlink()


def test_pool_resumes_a_partial_run_and_repairs_its_cut_last_line(demo_root, tmp_path):
    src = load_split("collected", demo_root)
    full, part = tmp_path / "full" / "r.jsonl", tmp_path / "part" / "r.jsonl"
    evaluate(get_method("skeleton"), src, ProtocolM(), full, limit=5, progress=False, workers=1)
    lines = full.read_text().splitlines(keepends=True)
    part.parent.mkdir()
    part.write_text("".join(lines[:2]) + lines[2][:40])  # 2 rows and a write cut short
    with pytest.warns(UserWarning, match="truncated last line"):
        evaluate(get_method("skeleton"), src, ProtocolM(), part, limit=5, progress=False, workers=2)
    assert _lines(part) == _lines(full)
    assert part.read_text().splitlines()[:2] == [x.rstrip("\n") for x in lines[:2]]  # old rows untouched


@pytest.mark.parametrize("mode", ["kill", "raise"])
def test_a_worker_that_dies_or_raises_costs_that_sample_only(demo_root, tmp_path, mode):
    src = load_split("collected", demo_root)
    ids = list(src.ids[:5])
    bad = ids[2]
    out = tmp_path / "r.jsonl"
    rows = evaluate(FaultyOracle(bad, mode), src, ProtocolS(brush=TINY), out, limit=5, progress=False, workers=2)
    assert [r["sample_id"] for r in rows] == ids
    fails = {r["sample_id"]: r["failure"] for r in rows if r["failure"]}
    assert list(fails) == [bad]
    if mode == "kill":
        assert fails[bad]["stage"] == WORKER_STAGE and "died" in fails[bad]["error"]
    else:
        assert fails[bad] == {"stage": "predict", "error": "RuntimeError: faulty on purpose"}
    assert all(v is None for v in rows[2]["metrics"].values())
    # the others are the rows one process makes with a method that never fails
    good = evaluate(FaultyOracle(None), src, ProtocolS(brush=TINY), tmp_path / "good.jsonl", limit=5,
                    progress=False, workers=1)
    def strip(rs):
        return [{k: v for k, v in r.items() if k not in ("timings", "prediction")} for r in rs if r["sample_id"] != bad]

    assert strip(rows) == strip(good)
    # a rerun keeps the failure row (resume as one process: failed samples are rows, not gaps)
    again = evaluate(FaultyOracle(bad, mode), src, ProtocolS(brush=TINY), out, limit=5, progress=False, workers=2)
    assert len(again) == 5


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5"])
def test_bad_workers_is_one_line_exit_2(demo_root, tmp_path, capsys, value):
    with pytest.raises(ValueError, match="--workers must be a whole number >= 1"):
        check_workers(value)
    for argv in (["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m"],
                 ["replay", "--method", "oracle", "--split", "collected"]):
        capsys.readouterr()
        assert main(argv + ["--data", str(demo_root), "--out", str(tmp_path), f"--workers={value}"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--workers" in err and value in err
    assert not list(tmp_path.glob("*.jsonl"))


def test_bad_shard_is_one_line_exit_2(demo_root, tmp_path, capsys):
    for argv in (["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m"],
                 ["replay", "--method", "oracle", "--split", "collected"]):
        capsys.readouterr()
        assert main(argv + ["--data", str(demo_root), "--out", str(tmp_path), "--shard", "3/2"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--shard" in err and "3/2" in err


def _cli_evaluate(root: Path, out: Path, *extra: str) -> list[str]:
    return CLI + ["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m", "--data",
                  str(root), "--limit", "5", "--out", str(out), "--quiet", "--workers", "1", *extra]


def test_shards_as_separate_processes_merge_into_a_single_runs_file(demo_root, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    procs = [subprocess.Popen(_cli_evaluate(demo_root, tmp_path / "shards", "--shard", f"{i}/3"), env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for i in range(3)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()
    subprocess.run(_cli_evaluate(demo_root, tmp_path / "single"), env=env, check=True, capture_output=True)
    (single,) = sorted((tmp_path / "single").glob("*.jsonl"))
    shards = sorted((tmp_path / "shards").glob("*.jsonl"))
    assert len(shards) == 3 and all("shard-" in p.name for p in shards)
    merged = tmp_path / "merged" / single.name
    assert main(["merge-results", str(merged), *map(str, reversed(shards))]) == 0
    assert _lines(merged) == _lines(single)
    for r in read_rows(merged):  # the copied predictions are where the rows say
        assert (merged.parent / r["prediction"]).is_file()
    assert merged.with_suffix(".summary.json").is_file()
    assert main(["check-results", str(merged)]) == 0


def test_merge_refuses_duplicates_other_settings_and_gaps(demo_root, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    for i, seed in ((0, "0"), (1, "0"), (1, "1")):
        subprocess.run(_cli_evaluate(demo_root, tmp_path / f"s{seed}", "--shard", f"{i}/2", "--seed", seed),
                       env=env, check=True, capture_output=True)
    s0 = sorted((tmp_path / "s0").glob("*.jsonl"))
    (s1_seed1,) = sorted((tmp_path / "s1").glob("*.jsonl"))
    with pytest.raises(ValueError, match="is also in"):
        merge_result_files(tmp_path / "m1.jsonl", [s0[0], s0[0]])
    with pytest.raises(ValueError, match=r"other settings.*seed"):
        merge_result_files(tmp_path / "m2.jsonl", [s0[0], s1_seed1])
    with pytest.raises(ValueError, match=r"shard 1/2 is missing"):
        merge_result_files(tmp_path / "m3.jsonl", [s0[0]])
    lines = s0[1].read_text().splitlines(keepends=True)
    s0[1].write_text("".join(lines[:-1]))
    with pytest.raises(ValueError, match=r"has 1 of its 2 rows"):
        merge_result_files(tmp_path / "m4.jsonl", s0)
    assert not list(tmp_path.glob("m*.jsonl"))


def test_table1_script_refuses_a_bad_shard_in_one_line(capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("table1_script", Path(__file__).resolve().parents[1]
                                                  / "scripts" / "table1_forward_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--shard", "3/2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--shard" in err and "3/2" in err


def test_a_dead_workers_row_records_why_its_finish_hook_failed():
    # The parent writes a dead worker's row itself; the run's finish hook (the robot's fields) may
    # need state only the worker had. The row still counts and says why the fields are missing.
    from types import SimpleNamespace

    from callibench.eval.pool import _dead_worker_row

    def needs_scene(w, ctx):
        w.extra["robot"] = {"arm": ctx.state["scene"]}

    ctx = SimpleNamespace(timing_keys=("predict_s",), state={"finish": needs_scene}, base={"method": "m"})
    row = _dead_worker_row(ctx, "s1")
    assert row["failure"]["stage"] == WORKER_STAGE and "died" in row["failure"]["error"]
    assert row["failure"]["finish_error"] == "KeyError: 'scene'"
    assert "robot" not in row and row["sample_id"] == "s1" and row["timings"] == {"predict_s": None}
    # a hook that can run adds its fields and no finish_error
    ctx.state["scene"] = "panda"
    row = _dead_worker_row(ctx, "s2")
    assert row["robot"] == {"arm": "panda"} and "finish_error" not in row["failure"]


def test_table1_with_workers_writes_the_one_process_files(demo_root, tmp_path):
    import pickle

    from callibench.eval.table1 import make_models, run_table1

    ck = Path(__file__).resolve().parents[1] / "callibench" / "assets" / "surrogate" / "small"
    models = make_models(ck, names=["centerline", "surrogate", "particle"])
    # The models are closures; they pickle as their recipe and come back as the same model.
    for m in models:
        back = pickle.loads(pickle.dumps(m))
        assert (back.name, back.version, back.protocol.to_dict()) == (m.name, m.version, m.protocol.to_dict())
    models = models[:2]  # the particle model's default brush is too slow for a unit test
    one = run_table1(demo_root, models, tmp_path / "w1", limit=2, log=lambda s: None)
    two = run_table1(demo_root, models, tmp_path / "w2", limit=2, log=lambda s: None, workers=2)
    for m in models:
        fa, fb = Path(one["files"][m.name]), Path(two["files"][m.name])
        assert fa.name == fb.name
        la, lb = _lines(fa), _lines(fb)
        assert len(la) == 2 and all(r["failure"] is None for r in la)
        assert la == lb  # same rows, same order, except timings
    assert one["pairs"] == two["pairs"]
    # a rerun with workers finds every sample done
    again = run_table1(demo_root, models, tmp_path / "w2", limit=2, log=lambda s: None, workers=2)
    assert all(len(v) == 2 for v in again["rows"].values())


def test_table1_script_refuses_bad_workers_in_one_line(capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("table1_script", Path(__file__).resolve().parents[1]
                                                  / "scripts" / "table1_forward_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--workers" in err
