"""The evaluation harness: rows, oracle, resume after a crash, failures, shards, own images."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from callibench.canvas import Canvas
from callibench.data.demo import write_demo_root
from callibench.evaluate import (
    PredictionDirMethod,
    evaluate,
    image_to_coverage,
    load_image_folder,
    load_prediction,
    load_split,
    read_rows,
)
from callibench.methods import Method, get_method
from callibench.protocols import ProtocolM, ProtocolS
from callibench.sim import BrushParams
from callibench.trajectory import Centerline

REPO = Path(__file__).resolve().parents[1]
TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_demo_root(tmp_path_factory.mktemp("demo"))


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "timings"} for r in rows]


def test_oracle_trajectory_metrics_are_perfect_under_s(root, tmp_path):
    src = load_split("collected", root)
    assert src.synthetic and src.dataset == "callibench-demo" and len(src) == 5
    rows = evaluate(get_method("oracle"), src, ProtocolS(brush=TINY), tmp_path / "o.jsonl", limit=2, progress=False)
    assert len(rows) == 2
    for r in rows:
        assert r["failure"] is None and r["is_reference"] and r["protocol"] == "s" and r["protocol_version"] == "1"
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
    strip = lambda rs: sorted(({k: v for k, v in r.items() if k not in ("timings", "prediction")} for r in rs), key=lambda r: r["sample_id"])
    assert strip(rows) == strip(ref)
    # A second rerun adds nothing.
    assert len(evaluate(get_method("skeleton"), src, ProtocolM(), part, progress=False)) == 5
    assert len(read_rows(part)) == 5


def test_sigkill_halfway_then_rerun_gives_the_uninterrupted_rows(root, tmp_path):
    out = tmp_path / "k.jsonl"
    code = textwrap.dedent(f'''
        import os, signal
        from callibench.evaluate import evaluate, load_split
        from callibench.methods import get_method
        from callibench.protocols import ProtocolM
        m = get_method("skeleton")
        inner, n = m.predict, [0]
        def predict(image, canvas, *, sample_id):
            n[0] += 1
            if n[0] == 3:
                os.kill(os.getpid(), signal.SIGKILL)
            return inner(image, canvas, sample_id=sample_id)
        m.predict = predict
        evaluate(m, load_split("collected", {str(root)!r}), ProtocolM(), {str(out)!r}, progress=False)
    ''')
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True)
    assert r.returncode == -signal.SIGKILL
    assert len(read_rows(out)) == 2
    rows = evaluate(get_method("skeleton"), load_split("collected", root), ProtocolM(), out, progress=False)
    ref = evaluate(get_method("skeleton"), load_split("collected", root), ProtocolM(), tmp_path / "ref.jsonl", progress=False)
    key = lambda rs: sorted(({k: v for k, v in r.items() if k not in ("timings", "prediction")} for r in rs), key=lambda r: r["sample_id"])
    assert key(rows) == key(ref)


class _Bad(Method):
    name, version, output = "bad", "1", "centerline"

    def predict(self, image, canvas, *, sample_id):
        k = int(sample_id[-1], 16) % 3
        if k == 0:
            raise RuntimeError("boom")
        if k == 1:
            return Centerline([], [])
        return "not a prediction"


def test_failures_are_recorded_and_the_run_goes_on(root, tmp_path):
    rows = evaluate(_Bad(), load_split("collected", root), ProtocolM(), tmp_path / "b.jsonl", progress=False)
    assert len(rows) == 5 and all(r["failure"]["stage"] == "predict" for r in rows)
    reasons = " ".join(r["failure"]["error"] for r in rows)
    assert "boom" in reasons or "empty centerline" in reasons
    assert all(all(v is None for v in r["metrics"].values()) for r in rows)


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
