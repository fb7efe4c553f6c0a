"""Offscreen pictures of the arm writing (MuJoCo through EGL or OSMesa on the CPU).

Rendering tests skip only when no offscreen GL backend works; the skip reason names the
packages to install. The replay is a 0.3 s, 31-step stroke (the replay CLI test's log)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("cvxpy")

from PIL import Image  # noqa: E402

from callibench.robot.render import NO_GL_MESSAGE, gl_backend, path_segments, tip_path_world  # noqa: E402


def _need_gl() -> str:
    b = gl_backend()
    if b is None:
        pytest.skip(NO_GL_MESSAGE)
    return b


def test_no_gl_message_names_the_packages():
    for pkg in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6"):
        assert pkg in NO_GL_MESSAGE


def test_without_gl_a_clear_error_naming_the_packages(monkeypatch, tmp_path, capsys):
    import callibench.robot.render as render
    from callibench.cli import main

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(render, "_probe", lambda backend, timeout_s=60.0: False)
    monkeypatch.setattr(render, "_backend_cache", {})
    assert render.gl_backend() is None
    with pytest.raises(RuntimeError, match="libegl-mesa0"):
        render.require_gl_backend()
    # The CLI refuses before replaying: exit 2 with the packages in the message.
    assert main(["replay", str(tmp_path / "any.mcap"), "--frames", str(tmp_path / "f")]) == 2
    assert "libosmesa6" in capsys.readouterr().err
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert render.gl_backend() == "osmesa"  # an explicit choice is taken as given


def test_path_segments_thin_and_flag_contact():
    p = np.column_stack([np.arange(11.0), np.zeros(11), np.zeros(11)])
    c = np.array([0, 0, 1, 1, 1, 1, 1, 0, 0, 0, 0], bool)
    segs, on = path_segments(p, c, 100)
    assert segs.shape == (10, 2, 3) and on.tolist() == [False, False, True, True, True, True, False, False, False, False]
    segs, on = path_segments(p, c, 4)
    assert len(segs) <= 5 and np.allclose(segs[0, 0], p[0]) and np.allclose(segs[-1, 1], p[-1])
    assert path_segments(p[:1], c[:1], 10)[0].shape == (0, 2, 3)


def stroke():
    """A 30 mm stroke in 0.3 s (31 control steps), from 1 mm above the paper to 1 mm into it."""
    from callibench.trajectory import Trajectory

    n = 31
    t = np.linspace(0.0, 0.3, n)
    u = t / t[-1]
    s = u * u * (3 - 2 * u)
    pos = np.stack([20 + 30 * s, 40 + 0 * s, 1.0 - 2.0 * s], axis=-1)
    return Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (n, 1)), pos[:, 2] <= 0.0)


@pytest.fixture(scope="module")
def replayed():
    from callibench.robot.execute import replay
    from callibench.robot.scene import build_scene

    scene = build_scene("builtin")
    return scene, replay(stroke(), scene)


def test_two_frames_rendered_to_png(tmp_path, replayed):
    from callibench.robot.render import render_replay_frames

    backend = _need_gl()
    scene, res = replayed
    K = len(res.executed)
    out = render_replay_frames(scene, res.q_exec, res.executed, tmp_path / "frames", steps=[0, K - 1],
                               width=160, height=120, gif=True)
    assert out.backend == backend and out.steps.tolist() == [0, K - 1]
    assert [p.name for p in out.frames] == ["frame_00000.png", f"frame_{K - 1:05d}.png"]
    imgs = []
    for p in out.frames:
        im = Image.open(p)
        assert im.format == "PNG" and im.size == (160, 120) and im.mode == "RGB"
        a = np.asarray(im).astype(np.float32)
        assert a.std() > 10.0 and len(np.unique(a.reshape(-1, 3), axis=0)) > 50  # not blank
        imgs.append(a)
    assert np.abs(imgs[0] - imgs[1]).mean() > 0.2  # the arm moved and the path grew
    gif = Image.open(out.gif)
    assert gif.format == "GIF" and gif.n_frames == 2 and gif.size == (160, 120)


def test_paper_view_draws_the_executed_path(replayed):
    """The close-up of the last step with the executed path drawn differs from the same view
    without it only by darker pixels (ink-coloured capsules on the light paper)."""
    import mujoco

    from callibench.robot.render import VIEWS, OffscreenRenderer

    _need_gl()
    scene, res = replayed
    d = mujoco.MjData(scene.model)
    scene.set_q(res.q_exec[-1], d)
    p_w, contact = tip_path_world(scene, res.executed)
    assert np.allclose(p_w[contact, 2], 0.3e-3)  # pressing points drawn on the paper, not under it
    segs, on = path_segments(p_w, contact, 100)
    assert on.any() and not on.all()
    centre, _ = scene.paper_to_world(np.array([40.0, 40.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    with OffscreenRenderer(scene.model, 200, 150) as r:
        r.aim(centre + np.asarray(VIEWS["paper"].lookat_offset_m), VIEWS["paper"])
        bare = r.render(d).astype(np.float32)
        drawn = r.render(d, segs, on).astype(np.float32)
    changed = np.abs(drawn - bare).max(axis=-1) > 30
    assert 5 < changed.sum() < 0.05 * changed.size
    assert drawn[changed].mean() < bare[changed].mean() - 30


def test_replay_cli_frames(tmp_path, capsys):
    import json

    from callibench.cli import main
    from callibench.data.mcap_io import Sample, SampleMeta, write_sample

    _need_gl()
    log = write_sample(tmp_path / "in.mcap", Sample(stroke(), SampleMeta(sample_id="r0", calligrapher="c", synthetic=True)))
    frames = tmp_path / "frames"
    report_path = tmp_path / "report.json"
    assert main(["replay", str(log), "--frames", str(frames), "--every", "30", "--size", "96x64", "--view", "both",
                 "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["frames"]["steps"] == [0, 30] and report["frames"]["size_px"] == [96, 64]
    assert sorted(p.name for p in frames.iterdir()) == ["frame_00000.png", "frame_00030.png"]
    assert Image.open(frames / "frame_00030.png").size == (96, 64)
    assert main(["replay", str(log), "--frames", str(frames), "--size", "big"]) == 2
