"""Table IV rows: `replay --method oracle` on a tiny split (2 short samples, small brush):
robot fields, executed ink scored, resume, settings that must not mix, the CLI forms."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("cvxpy")

from callibench.canvas import Canvas  # noqa: E402
from callibench.data.dataset import INDEX_NAME, SPLITS_NAME, build_index  # noqa: E402
from callibench.data.mcap_io import Sample, SampleMeta, write_sample  # noqa: E402
from callibench.eval.predictions import load_prediction  # noqa: E402
from callibench.eval.results import read_rows  # noqa: E402
from callibench.eval.splits import load_split  # noqa: E402
from callibench.methods import get_method  # noqa: E402
from callibench.protocols import ProtocolS, render  # noqa: E402
from callibench.robot.ik import IKParams  # noqa: E402
from callibench.robot.replay_eval import ROBOT_FIELDS, RobotProtocol, replay_evaluate, subset_info  # noqa: E402
from callibench.sim import BrushParams  # noqa: E402
from callibench.trajectory import Trajectory  # noqa: E402

TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)
CANVAS = Canvas(size_mm=80.0, px=256)


def _stroke(y: float, n: int = 31) -> Trajectory:
    """0.3 s: press 2 mm into the paper along a 24 mm horizontal stroke at height y (mm), smoothstep timing."""
    t = np.linspace(0.0, 0.3, n)
    u = t / t[-1]
    s = u * u * (3 - 2 * u)
    z = 1.0 - 3.0 * np.sin(np.pi * s)
    return Trajectory(t, np.stack([28 + 24 * s, np.full(n, y), z], -1), np.tile([0, 0, 0, 1.0], (n, 1)), z < 0)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A CalliTraj root whose `collected` split holds two short synthetic logs with their (sim) ink."""
    root = tmp_path_factory.mktemp("tiny")
    ids = []
    for k, y in enumerate((30.0, 50.0)):
        tr = _stroke(y)
        ink = render(tr, ProtocolS(brush=TINY), CANVAS)
        meta = SampleMeta(sample_id=f"tiny-{k}", character="一", script="regular", calligrapher=f"w{k}",
                          synthetic=True, canvas=CANVAS, n_segments=1, generator="test")
        write_sample(root / "logs" / f"w{k}" / f"tiny-{k}.mcap", Sample(tr, meta, image=ink))
        ids.append(meta.sample_id)
    (root / INDEX_NAME).write_text(build_index(root).to_csv(index=False))
    (root / SPLITS_NAME).write_text(json.dumps({"version": 1, "seed": 0, "splits": {"collected": ids}}))
    return root


def proto(**kw) -> RobotProtocol:
    return RobotProtocol(render=ProtocolS(brush=TINY), **kw)


def test_oracle_rows_with_robot_fields_and_scored_ink(root, tmp_path):
    src = load_split("collected", root)
    out = tmp_path / "r.jsonl"
    rows = replay_evaluate(get_method("oracle"), src, out, proto(), progress=False)
    assert [r["sample_id"] for r in rows] == ["tiny-0", "tiny-1"]
    for r in rows:
        assert r["failure"] is None and r["protocol"] == "robot" and r["is_reference"]
        rb = r["robot"]
        assert set(rb) == set(ROBOT_FIELDS)
        assert rb["pos_err_max_mm"] < 1.0 and rb["ori_err_max_deg"] < 2.0
        assert 0.0 <= rb["pos_err_mean_mm"] <= rb["pos_err_max_mm"]
        assert rb["reachability"] == 1.0 and rb["unreachable_steps"] == 0 and rb["limit_violations"] == 0
        assert isinstance(rb["limit_violations"], int) and isinstance(rb["unreachable_steps"], int)
        assert rb["exec_time_s"] == pytest.approx(0.3) and rb["wall_time_s"] > 0
        assert rb["arm"] == "builtin:ur5e-dh" and rb["placement"] == [0.38, -0.04, 0.0]
        assert rb["control_rate_hz"] == 100.0 and rb["physics_rate_hz"] == 1000.0
        assert rb["subset"] == {"name": "default", "rule": "first 20 samples of the split (sorted sample ids)",
                                "size": 2, "split_size": 2}
        m = r["metrics"]
        # The executed ink is scored against the reference ink; the executed trajectory
        # (within 1 mm of the recorded one) against the recorded trajectory, orientation too.
        assert m["iou"] is not None and m["iou"] > 0.3
        assert m["rmse"] is not None and m["rmse"] < 1.0
        assert m["orientation_mae"] is not None and m["orientation_mae"] < 2.0
        assert r["timings"]["replay_s"] > 0 and r["timings"]["render_s"] > 0
        executed = load_prediction(tmp_path / r["prediction"])
        assert isinstance(executed, Trajectory) and len(executed) == 31
        report = json.loads((tmp_path / r["prediction"]).with_suffix(".report.json").read_text())
        assert report["sample_id"] == r["sample_id"] and report["ik"]["n_steps"] == 31
        assert r["protocol_settings"]["robot"] == "builtin" and r["protocol_settings"]["render"]["name"] == "s"
        json.dumps(r, allow_nan=False)

    # Resume: a rerun skips both samples (no new lines), and a partial file is completed.
    n_lines = len(out.read_text().splitlines())
    again = replay_evaluate(get_method("oracle"), src, out, proto(), progress=False)
    assert len(out.read_text().splitlines()) == n_lines and again == rows
    part = tmp_path / "part.jsonl"
    part.write_text(out.read_text().splitlines()[0] + "\n")
    done = replay_evaluate(get_method("oracle"), src, part, proto(), progress=False)
    assert [r["sample_id"] for r in done] == ["tiny-0", "tiny-1"] and done[0] == rows[0]

    # Rows of other robot settings never join this file.
    with pytest.raises(ValueError, match="other robot settings"):
        replay_evaluate(get_method("oracle"), src, out, proto(ik=IKParams(control_rate_hz=50.0)), progress=False)


def test_subset_default_is_the_first_20(root):
    src = load_split("collected", root)
    ids, info = subset_info("all", src)
    assert ids == src.ids and info["name"] == "all"
    with pytest.raises(ValueError, match="unknown subset"):
        subset_info("first", src)


def test_replay_cli_method_form_and_usage_errors(root, tmp_path, capsys):
    from callibench.cli import main

    out = tmp_path / "cli"
    assert main(["replay", "--method", "oracle", "--split", "collected", "--data", str(root), "--limit", "1",
                 "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "oracle /robot" in printed and "pos_err_max_mm" in printed
    files = sorted(out.glob("*.jsonl"))
    assert len(files) == 1 and files[0].name.startswith("oracle__") and files[0].name.endswith("__collected__robot.jsonl")
    rows = read_rows(files[0])
    assert len(rows) == 1 and rows[0]["robot"]["subset"]["size"] == 2 and rows[0]["limit"] == 1
    assert main(["replay"]) == 2
    assert main(["replay", "--method", "oracle"]) == 2
    assert main(["replay", str(tmp_path / "x.mcap"), "--method", "oracle", "--split", "collected"]) == 2


def test_robot_v2_inks_the_executed_path_in_the_world_not_with_s(root, tmp_path):
    """The saved render is world_ink of the saved executed path (recomputed here through the world's
    public API) with the fixed world calligrapher (this root is not CalliTraj-synth v2), not its /s ink."""
    from callibench.data.synth import world_ink
    from callibench.eval.predictions import load_saved_prediction
    from callibench.robot.world_ink import SCRIPT_SET_CALLIGRAPHER, sheet_seed

    src = load_split("collected", root)
    rows = replay_evaluate(get_method("oracle"), src, tmp_path / "w.jsonl", proto(), seed=5, progress=False)
    for r in rows:
        ps = r["protocol_settings"]
        assert r["protocol_version"] == ps["version"] == "2" and "footprint brush" in ps["ink"]["model"]
        rb = r["robot"]
        assert (rb["world_calligrapher"], rb["world_seed"]) == (SCRIPT_SET_CALLIGRAPHER, 0)
        assert rb["sheet_seed"] == sheet_seed(5, r["sample_id"]) != sheet_seed(6, r["sample_id"])
        executed, rend, _ = load_saved_prediction(tmp_path / r["prediction"])
        want = world_ink(executed, SCRIPT_SET_CALLIGRAPHER, CANVAS, rb["sheet_seed"], dataset_seed=0)
        assert np.abs(rend - want).max() <= 0.5 / 255 + 1e-6  # the saved render is 8-bit
        s_ink = render(executed, ProtocolS(brush=TINY), CANVAS)
        assert np.abs(want - s_ink).mean() > 0.005  # another brush than the /s simulator's
        assert r["metrics"]["iou"] is not None and r["metrics"]["iou"] > 0.2


def test_a_callitraj_synth_v2_root_gives_each_sample_its_own_world_writer(root, tmp_path):
    import shutil

    from callibench.robot.world_ink import root_world_seed, world_writer

    v2 = tmp_path / "v2root"
    shutil.copytree(root, v2)
    assert root_world_seed(v2) is None
    (v2 / "synth.json").write_text(json.dumps({"generator": "callibench.synth 2.0", "seed": 3}))
    assert root_world_seed(v2) == 3
    assert world_writer({"calligrapher": "w1"}, None) == ("world-script-sets", 0)
    src = load_split("collected", v2)
    assert src.root == v2
    rows = replay_evaluate(get_method("oracle"), src, tmp_path / "v2.jsonl", proto(), limit=1, progress=False)
    assert [(r["robot"]["world_calligrapher"], r["robot"]["world_seed"]) for r in rows] == [("w0", 3)]
    (v2 / "synth.json").write_text(json.dumps({"generator": "callibench.synth 1.0", "seed": 3}))
    assert root_world_seed(v2) is None  # v1 roots have no world writers: the fixed one writes


def test_robot_rows_of_protocol_version_1_never_join_a_version_2_file(root, tmp_path):
    src = load_split("collected", root)
    out = tmp_path / "mix.jsonl"
    (row,) = replay_evaluate(get_method("oracle"), src, tmp_path / "one.jsonl", proto(), limit=1, progress=False)
    old = dict(row, protocol_version="1", protocol_hash="0" * 16,
               protocol_settings={**row["protocol_settings"], "version": "1"})  # a v1 row of the same line
    out.write_text(json.dumps(old) + "\n")
    with pytest.raises(ValueError, match="other robot settings"):
        replay_evaluate(get_method("oracle"), src, out, proto(), progress=False)
