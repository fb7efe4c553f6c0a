"""`callibench replay LOG.mcap` on a small log written with write_sample."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("cvxpy")

from callibench.cli import main  # noqa: E402
from callibench.data.mcap_io import Sample, SampleMeta, read_sample, write_sample  # noqa: E402
from callibench.trajectory import Trajectory  # noqa: E402


def small_log(path, x_mm: float = 20.0, jump_mm: float = 0.0):
    """A 0.3 s, 30 mm smooth stroke from x_mm; ``jump_mm`` adds a step in x at frame 15 (one 10 ms frame)."""
    n = 31
    t = np.linspace(0.0, 0.3, n)
    u = t / t[-1]
    s = u * u * (3 - 2 * u)
    pos = np.stack([x_mm + 30 * s, 40 + 0 * s, 1.0 - 2.0 * s], axis=-1)
    pos[15:, 0] += jump_mm
    meta = SampleMeta(sample_id="robot-cli-0", character="一", script="regular", calligrapher="synth-0",
                      synthetic=True, generator="test")
    # The reader refuses a scan whose size disagrees with the canvas metadata: store one of the canvas's size.
    px = meta.canvas.px
    return write_sample(path, Sample(Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (n, 1))), meta,
                                     image=np.zeros((px, px), np.float32)))


def test_replay_cli_writes_log_and_report(tmp_path, capsys):
    log = small_log(tmp_path / "in.mcap")
    out, rep = tmp_path / "executed.mcap", tmp_path / "report.json"
    assert main(["replay", str(log), "--out", str(out), "--report", str(rep)]) == 0
    cap = capsys.readouterr()
    report = json.loads(rep.read_text())
    # stdout: a few summary lines naming the report, not the report itself; stages on stderr
    assert len(cap.out.splitlines()) <= 6 and f"wrote {rep}" in cap.out
    assert f"reachability {report['reachability']:.4f}" in cap.out
    assert f"{report['tracking']['position_mm']['max']:.3f} mm max" in cap.out
    assert "IK at 100 Hz" in cap.err and "done in" in cap.err
    assert report["reachability"] == 1.0 and report["tracking"]["position_mm"]["max"] < 1.0
    ex = read_sample(out)
    assert ex.meta.generator == "callibench.robot replay"
    assert ex.meta.synthetic is True and ex.meta.sample_id == "robot-cli-0"
    assert ex.meta.extra["robot_replay"]["arm"] == "builtin:ur5e-dh"
    assert ex.image is None
    assert len(ex.trajectory) == 31
    assert np.abs(ex.trajectory.pos - read_sample(log).trajectory.pos).max() < 1.0


def test_replay_cli_untracked_steps_exit_1(tmp_path, capsys):
    # A log 3 m away is now refused by the reader (poses must lie near the cell), so the
    # untracked steps come from a 60 mm jump in one frame (6 m/s): too fast for the arm.
    log = small_log(tmp_path / "jump.mcap", x_mm=10.0, jump_mm=60.0)
    assert main(["replay", str(log), "--report", "-"]) == 1  # '-': the full report on stdout
    report = json.loads(capsys.readouterr().out)
    assert report["reachability"] < 1.0 and report["ik"]["too_fast"]["count"] >= 1
    assert report["ik"]["too_fast"]["step_ranges"][0][0] == 15


def test_replay_cli_report_defaults_beside_out(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    log = small_log(tmp_path / "in.mcap")
    assert main(["replay", str(log), "--out", str(tmp_path / "exec" / "executed.mcap")]) == 0
    beside = tmp_path / "exec" / "executed.report.json"
    assert json.loads(beside.read_text())["sample_id"] == "robot-cli-0"
    assert f"wrote {beside}" in capsys.readouterr().out
    assert main(["replay", str(log)]) == 0  # no --out: runs/<log name>.replay.json under the working folder
    assert json.loads((tmp_path / "runs" / "in.replay.json").read_text())["reachability"] == 1.0


def test_replay_cli_missing_file_is_a_usage_error(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope.mcap")]) == 2
    assert "no such log file" in capsys.readouterr().err
