"""The evaluation harness: rows, oracle, resume after a crash, failures, shards, own images."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from callibench.canvas import Canvas
from callibench.data.demo import write_demo_root
from callibench.sim import SIM_VERSION
from callibench.eval.check import check_results
from callibench.eval.predictions import PredictionDirMethod, load_prediction, load_saved_prediction
from callibench.eval.results import read_rows, result_filename
from callibench.eval.runner import evaluate
from callibench.eval.splits import image_to_coverage, load_image_folder, load_split, synth_data_root
from callibench.methods import Method, get_method
from callibench.protocols import ProtocolM, ProtocolS
from callibench.sim import BrushParams
from callibench.trajectory import Centerline, Trajectory

REPO = Path(__file__).resolve().parents[1]
TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)


@pytest.fixture(scope="module")
def root(demo_root):
    return demo_root


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "timings"} for r in rows]


def test_oracle_trajectory_metrics_are_perfect_under_s(root, tmp_path):
    src = load_split("collected", root)
    assert src.synthetic and src.dataset == "callibench-demo" and len(src) == 5
    rows = evaluate(get_method("oracle"), src, ProtocolS(brush=TINY), tmp_path / "o.jsonl", limit=2, progress=False)
    assert len(rows) == 2
    for r in rows:
        assert r["failure"] is None and r["is_reference"] and r["protocol"] == "s" and r["protocol_version"] == "3"
        m = r["metrics"]
        assert m["rmse"] == pytest.approx(0.0, abs=1e-9) and m["orientation_mae"] == pytest.approx(0.0, abs=1e-6)
        assert m["frechet"] == pytest.approx(0.0, abs=1e-9) and m["xyz_cosine"] == pytest.approx(1.0)
        assert 0.0 < m["iou"] <= 1.0 and r["timings"]["render_s"] > 0
        assert set(r["metric_versions"]) >= {"iou", "cldice", "psnr", "rmse"}
        pred = load_prediction(tmp_path / r["prediction"])
        assert len(pred) > 100


def test_six_dof_under_m_is_refused(root, tmp_path):
    with pytest.raises(ValueError, match="/s only"):
        evaluate(get_method("oracle"), load_split("collected", root), ProtocolM(), tmp_path / "x.jsonl", progress=False)


def test_resume_after_a_truncated_last_line(root, tmp_path):
    src = load_split("collected", root)
    full = tmp_path / "full.jsonl"
    ref = evaluate(get_method("skeleton"), src, ProtocolM(), full, progress=False)
    assert all(r["metrics"]["rmse"] is None and r["metrics"]["iou"] > 0.5 for r in ref)  # /m: image metrics only
    part = tmp_path / "part.jsonl"
    evaluate(get_method("skeleton"), src, ProtocolM(), part, limit=3, progress=False)
    data = part.read_bytes()
    part.write_bytes(data[: len(data) - 40])  # a crash in the middle of writing row 3
    with pytest.warns(UserWarning, match="truncated last line"):
        rows = evaluate(get_method("skeleton"), src, ProtocolM(), part, progress=False)
    ids = [r["sample_id"] for r in rows]
    assert len(ids) == len(set(ids)) == 5
    strip = lambda rs: sorted(({k: v for k, v in r.items() if k not in ("timings", "prediction", "limit")} for r in rs), key=lambda r: r["sample_id"])
    assert strip(rows) == strip(ref)
    # A second rerun adds nothing.
    assert len(evaluate(get_method("skeleton"), src, ProtocolM(), part, progress=False)) == 5
    assert len(read_rows(part)) == 5


SLOW_METHOD = """
import os
import time
from callibench.baselines.skeleton.method import SkeletonMethod

class SlowSkeleton(SkeletonMethod):
    name = "slow-skeleton"

    def predict(self, image, canvas, *, sample_id):
        time.sleep(float(os.environ.get("SLOW_SKELETON_S", "0.3")))
        return super().predict(image, canvas, sample_id=sample_id)
"""


def _slow_method_env(tmp_path):
    """A distribution on PYTHONPATH whose entry point registers ``slow-skeleton`` (0.3 s a sample)."""
    site = tmp_path / "site"
    (site / "slowmethod").mkdir(parents=True)
    (site / "slowmethod" / "__init__.py").write_text(SLOW_METHOD)
    info = site / "slowmethod-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: slowmethod\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[callibench.methods]\nslow-skeleton = slowmethod:SlowSkeleton\n")
    return dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def test_sigkill_halfway_then_rerun_gives_the_uninterrupted_rows(root, tmp_path):
    env = _slow_method_env(tmp_path)
    cmd = lambda out: [sys.executable, "-m", "callibench.cli", "evaluate", "--method", "slow-skeleton", "--split",
                       "collected", "--protocol", "m", "--data", str(root), "--out", str(out), "--quiet"]
    killed = tmp_path / "killed"
    f = killed / "slow-skeleton__callibench-demo__collected__m.jsonl"
    proc = subprocess.Popen(cmd(killed), cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if f.exists() and f.read_bytes().count(b"\n") >= 1:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    n_before = len(read_rows(f))
    assert 1 <= n_before < 5  # killed halfway
    subprocess.run(cmd(killed), cwd=REPO, env=env, check=True, capture_output=True)
    subprocess.run(cmd(tmp_path / "whole"), cwd=REPO, env=env, check=True, capture_output=True)
    strip = lambda rs: sorted(({k: v for k, v in r.items() if k != "timings"} for r in rs), key=lambda r: r["sample_id"])
    rows, ref = read_rows(f), read_rows(tmp_path / "whole" / f.name)
    assert len(rows) == 5 and strip(rows) == strip(ref)
    assert check_results([f])[0] == []


class _Bad(Method):
    """Fails in a different way on each sample of the demo's collected split (5 samples)."""

    name, version, output = "bad", "1", "centerline"

    def __init__(self):
        self.k = -1

    def predict(self, image, canvas, *, sample_id):
        self.k += 1
        line = np.array([[10.0, 40.0], [70.0, 40.0]])
        if self.k == 0:
            raise RuntimeError("boom")
        if self.k == 1:
            return Centerline([], [])
        if self.k == 2:
            return "not a prediction"
        if self.k == 3:
            return Centerline([line], [np.array([2.0, np.nan])])
        return Trajectory([0.0, 1.0], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))  # wrong kind


class _Bad6(Method):
    name, version, output = "bad6", "1", "6dof"

    def __init__(self):
        self.k = -1

    def predict(self, image, canvas, *, sample_id):
        self.k += 1
        q = np.tile([0, 0, 0, 1.0], (3, 1))
        if self.k == 0:
            return Trajectory([0.0], np.zeros((1, 3)), q[:1])  # empty: one frame
        if self.k == 1:
            return Trajectory([0.0, 1.0, 2.0], np.array([[0, 0, 0], [np.nan, 0, 0], [1, 0, 0.0]]), q)
        raise ValueError("model weights missing")


def test_failures_are_recorded_the_run_goes_on_and_the_leaderboard_counts_them(root, tmp_path):
    from callibench.leaderboard import render_tables, summarize

    rows = evaluate(_Bad(), load_split("collected", root), ProtocolM(), tmp_path / "b.jsonl", progress=False)
    # A method that raises fails at "predict" (a NaN width already fails in Centerline()); a prediction
    # it returns but check_prediction rejects, at "check".
    assert [r["failure"]["stage"] for r in rows] == ["predict", "check", "check", "predict", "check"]
    reasons = [r["failure"]["error"] for r in rows]
    for want, got in zip(["boom", "empty centerline", "returned str", "non-finite", "returned Trajectory"], reasons):
        assert want in got, (want, got)
    assert all(all(v is None for v in r["metrics"].values()) and r["prediction"] is None for r in rows)
    rows6 = evaluate(_Bad6(), load_split("collected", root), ProtocolS(brush=TINY), tmp_path / "b6.jsonl",
                     limit=3, progress=False)
    for want, r in zip(["empty trajectory", "non-finite", "model weights missing"], rows6):
        assert r["failure"] and want in r["failure"]["error"], r["failure"]
    summ = {g.method: g for g in summarize(rows + rows6, n_boot=100)}
    assert (summ["bad"].n, summ["bad"].n_failed, summ["bad6"].n, summ["bad6"].n_expected) == (5, 5, 3, 5)
    md = render_tables(list(summ.values()), "md")
    assert "| bad/m | 5 (5) |" in md and "| bad6/s | 3 of 5 (3) |" in md  # counted, never dropped
    assert check_results([tmp_path / "b.jsonl"], check_names=False)[0] == []  # failures are valid rows


def test_a_font_split_of_a_tiny_script_set_evaluates_and_checks(make_script_set, tmp_path):
    data = make_script_set("regular", n=3)
    src = load_split("regular", data)
    assert len(src) == 3 and src.dataset == "fonts" and src.synthetic  # simulated scans (test_font_scans.py)
    out = tmp_path / result_filename("skeleton", src.dataset, src.split, ProtocolM(), None)
    rows = evaluate(get_method("skeleton"), src, ProtocolM(), out, progress=False)
    assert len(rows) == 3 and all(r["failure"] is None and r["metrics"]["cldice"] > 0.5 for r in rows)
    assert check_results([out])[0] == []


def test_rows_carry_versions_hashes_and_coverage(root, tmp_path):
    src = load_split("collected", root)
    (r,) = evaluate(get_method("skeleton"), src, ProtocolS(), tmp_path / "v.jsonl", limit=1, seed=3,
                    progress=False)
    assert r["seed"] == 3 and r["failure"] is None and r["calibration"] == "sim" and len(r["calibration_hash"]) == 16
    assert r["split_n"] == 5 and r["limit"] == 1 and r["shard"] == [0, 1] and r["protocol_settings"]["version"] == "3" and r["protocol_settings"]["simulator_version"] == SIM_VERSION
    for k in ("callibench_version", "method_version", "protocol_hash", "metric_suite_hash", "brush_hash", "dataset_hash"):
        assert isinstance(r[k], str) and r[k], k
    from callibench.metrics import METRICS

    enc = METRICS.get("enc")  # the row records the Enc encoder's version exactly when Enc is registered
    assert (r["encoder_version"] is None) == (enc is None)
    assert r["metrics"]["rmse"] is not None and r["metrics"]["orientation_mae"] is None
    _, rend, inp = load_saved_prediction(tmp_path / r["prediction"])
    assert rend.shape == inp.shape == (256, 256) and np.abs(inp - src.load(r["sample_id"]).image).max() <= 0.5 / 255 + 1e-6
    proto = ProtocolS(calibration="callirewrite")
    assert result_filename("skeleton", "d", "collected", proto, "callirewrite", (1, 4)) == \
        "skeleton__d__collected__s__callirewrite__shard-1-of-4.jsonl"


def test_default_data_root_builds_the_small_synth_configuration_once(tmp_path, monkeypatch):
    monkeypatch.setenv("CALLIBENCH_DATA", str(tmp_path / "data"))
    calls = []

    def fake_build(root, n, seed):  # stands in for CalliTraj-synth's build_dataset (minutes)
        calls.append((n, seed))
        write_demo_root(root)

    a = synth_data_root(24, 0, builder=fake_build)
    b = synth_data_root(24, 0, builder=fake_build)
    assert a == b and calls == [(24, 0)] and a.parent == tmp_path / "data" and a.name.startswith("callitraj-synth-n24-seed0")
    assert (a / "splits.json").exists() and not list(a.parent.glob("*.partial"))
    assert load_split("collected", a).synthetic


def test_shards_partition_the_split_and_predictions_rescore(root, tmp_path):
    src = load_split("collected", root)
    a = evaluate(get_method("skeleton"), src, ProtocolM(), tmp_path / "s0.jsonl", shard=(0, 2), progress=False)
    b = evaluate(get_method("skeleton"), src, ProtocolM(), tmp_path / "s1.jsonl", shard=(1, 2), progress=False)
    ids = sorted(r["sample_id"] for r in a + b)
    assert ids == sorted(src.ids)
    m = PredictionDirMethod(tmp_path / "s0.predictions")
    c = evaluate(m, src, ProtocolM(), tmp_path / "p.jsonl", shard=(0, 2), progress=False)
    assert [r["metrics"] for r in c] == [r["metrics"] for r in a]
    (tmp_path / "s0.predictions" / f"{a[0]['sample_id']}.npz").write_bytes(b"garbage")
    d = evaluate(m, src, ProtocolM(), tmp_path / "q.jsonl", shard=(0, 2), progress=False)
    assert d[0]["failure"]["stage"] == "predict" and "prediction" in d[0]["failure"]["error"]
    e = evaluate(m, src, ProtocolM(), tmp_path / "r.jsonl", shard=(1, 2), progress=False)
    assert all(r["failure"] and "no prediction" in r["failure"]["error"] for r in e)


def test_own_images_polarity_detected_and_fitted(tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    dark = np.full((120, 200), 230, np.uint8)  # grey paper, dark ink
    dark[50:60, 20:180] = 20
    Image.fromarray(dark).save(folder / "dark.jpg", quality=95)
    light = np.full((300, 90), 10, np.uint8)  # chalk on a blackboard: light ink
    light[40:260, 40:50] = 250
    Image.fromarray(light).save(folder / "inverted.png")
    src = load_image_folder(folder, Canvas(80.0, 256))
    assert src.ids == ["dark.jpg", "inverted.png"] and not src.synthetic
    s_dark, s_inv = src.load("dark.jpg"), src.load("inverted.png")
    assert s_dark.meta["polarity"] == "dark-on-light" and s_inv.meta["polarity"] == "light-on-dark"
    assert s_inv.meta["source_size"] == [300, 90]
    for s, axis in ((s_dark, 0), (s_inv, 1)):
        ink = s.image >= 0.5
        extent = ink.any(axis=axis).sum()  # the longer side of the ink box
        assert abs(extent - 0.85 * 256) <= 2
        assert s.image[0].max() == 0.0  # the paper reads as blank
    cov, info = image_to_coverage(np.where(np.arange(100)[None, :] < 50, 0.0, 1.0).repeat(10, 0))
    assert info["polarity_rule"] == "majority"
    rows = evaluate(get_method("skeleton"), src, ProtocolM(), tmp_path / "own.jsonl", progress=False)
    assert [r["sample_meta"]["polarity"] for r in rows] == ["dark-on-light", "light-on-dark"]
    assert all(r["metrics"]["iou"] > 0.7 and r["metrics"]["rmse"] is None for r in rows)


def test_unknown_split_and_cli(root, tmp_path, capsys):
    from callibench.cli import main

    with pytest.raises(ValueError, match="did you mean 'collected'"):
        load_split("colected", root)
    out = tmp_path / "cli"
    assert main(["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "m", "--data", str(root),
                 "--out", str(out), "--limit", "2", "--quiet"]) == 0
    (f,) = out.glob("*.jsonl")
    assert f.name == "skeleton__callibench-demo__collected__m.jsonl" and len(read_rows(f)) == 2
    assert "iou" in capsys.readouterr().out
    assert main(["evaluate", "--method", "oracle", "--split", "collected", "--protocol", "m", "--data", str(root)]) == 2
    assert "protocol s only" in capsys.readouterr().err
    assert main(["evaluate", "--method", "skeletn", "--split", "collected", "--data", str(root)]) == 2
    assert "did you mean 'skeleton'" in capsys.readouterr().err
    assert main(["evaluate", "--method", "skeleton", "--split", "collected", "--protocol", "x", "--data", str(root)]) == 2
    assert "unknown protocol 'x'" in capsys.readouterr().err
    assert main(["evaluate", "--method", "skeleton", "--split", "collected", "--calibration", "callirewrit",
                 "--data", str(root)]) == 2
    assert "did you mean 'callirewrite'" in capsys.readouterr().err
    assert main(["evaluate", "--method", "skeleton", "--split", "colected", "--data", str(root)]) == 2
    assert "unknown split 'colected'" in capsys.readouterr().err


def test_a_second_run_on_the_same_results_file_is_refused_while_the_first_writes(root, tmp_path):
    # Two processes appending to one JSONL would duplicate rows; the second is refused with
    # a message naming the file and the parallel alternative, and the first finishes intact.
    # 3 s a sample: the second process must reach the lock while the first still writes, on a busy machine.
    env = dict(_slow_method_env(tmp_path), SLOW_SKELETON_S="3")
    cmd = [sys.executable, "-m", "callibench.cli", "evaluate", "--method", "slow-skeleton", "--split", "collected",
           "--protocol", "m", "--data", str(root), "--out", str(tmp_path / "r"), "--quiet"]
    f = tmp_path / "r" / "slow-skeleton__callibench-demo__collected__m.jsonl"
    first = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (f.exists() and f.read_bytes().count(b"\n") >= 1):
        time.sleep(0.05)
    second = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    assert first.wait(timeout=120) == 0
    assert second.returncode == 2, second.stderr
    assert f.name in second.stderr and "--shard" in second.stderr and "Traceback" not in second.stderr
    rows = read_rows(f)
    assert len(rows) == 5 and len({r["sample_id"] for r in rows}) == 5 and check_results([f])[0] == []


def test_run_lock_is_exclusive_and_released(tmp_path):
    from callibench.atomic import run_lock
    from callibench.errors import ResultsBusyError

    res = tmp_path / "x.jsonl"
    with run_lock(res):
        with pytest.raises(ResultsBusyError, match="x.jsonl is being written"):
            with run_lock(res):
                pass
    with run_lock(res):  # released on exit
        pass
    assert (tmp_path / "x.jsonl.lock").exists() and not (tmp_path / "x.predictions").exists()


def test_resuming_into_rows_of_other_settings_is_refused(root, tmp_path):
    # Rows made under another protocol version (e.g. an older simulator) must not count as
    # done: the rerun is refused with the differing field, and the file is left as it was.
    src = load_split("collected", root)
    out = tmp_path / "sk.jsonl"
    evaluate(get_method("skeleton"), src, ProtocolM(), out, limit=2, progress=False)
    rows = read_rows(out)
    rows[0]["protocol_version"] = "0"
    out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    before = out.read_bytes()
    with pytest.raises(ValueError, match=r"protocol_version '0' -> '1'.*another --out"):
        evaluate(get_method("skeleton"), src, ProtocolM(), out, limit=3, progress=False)
    assert out.read_bytes() == before


def test_the_run_lock_survives_a_deleted_predictions_folder(root, tmp_path):
    # The refusal message of a stale file suggests removing the .predictions folder; a lock held on
    # that folder was lost when it was deleted mid-run, and a second process then appended duplicates.
    # The lock is on <results>.lock beside the results file, so deleting the folder changes nothing.
    import shutil

    env = dict(_slow_method_env(tmp_path), SLOW_SKELETON_S="3")
    cmd = [sys.executable, "-m", "callibench.cli", "evaluate", "--method", "slow-skeleton", "--split", "collected",
           "--protocol", "m", "--data", str(root), "--out", str(tmp_path / "r"), "--quiet"]
    f = tmp_path / "r" / "slow-skeleton__callibench-demo__collected__m.jsonl"
    first = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (f.exists() and f.read_bytes().count(b"\n") >= 1):
        time.sleep(0.05)
    pred_dir = f.with_suffix(".predictions")
    assert pred_dir.is_dir()
    shutil.rmtree(pred_dir)  # deleted while the first run writes
    second = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    assert first.wait(timeout=120) == 0
    assert second.returncode == 2 and "being written by another run" in second.stderr, second.stderr
    rows = read_rows(f)
    assert len(rows) == 5 and len({r["sample_id"] for r in rows}) == 5
    assert (tmp_path / "r" / (f.name + ".lock")).exists()
