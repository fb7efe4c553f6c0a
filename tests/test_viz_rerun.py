"""Rerun recordings: written without a viewer, non-empty, and verified by `rerun rrd verify`."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from callibench.trajectory import Trajectory  # noqa: E402
from callibench.viz.rerun_log import progress_colors, record_trajectory  # noqa: E402


def _rerun_cli() -> str | None:
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


def _verify(path: Path) -> None:
    cli = _rerun_cli()
    if cli is None:
        return
    r = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                       env={"RERUN_ANALYTICS": "0", "PATH": ""})
    assert r.returncode == 0, r.stdout + r.stderr


def traj(n: int = 40) -> Trajectory:
    t = np.linspace(0.0, 0.4, n)
    return Trajectory(t, np.stack([10 + 50 * t, 30 + 20 * t, -0.5 * t], -1), np.tile([0, 0, 0, 1.0], (n, 1)))


def test_progress_colors_run_blue_to_yellow():
    c = progress_colors(5)
    assert c.shape == (5, 3) and c.dtype == np.uint8
    assert c[0, 2] > c[0, 0] and c[-1, 0] > c[-1, 2]


def test_recording_written_and_verified(tmp_path):
    tr = traj()
    arm = np.random.default_rng(0).uniform(0, 100, (len(tr), 8, 3))
    out = record_trajectory(tmp_path / "rec.rrd", tr, executed=tr, image=np.zeros((32, 32), np.float32),
                            arm_t=tr.t, arm_points_mm=arm)
    assert out.stat().st_size > 1000
    _verify(out)


def test_arm_arrays_must_match(tmp_path):
    tr = traj()
    with pytest.raises(ValueError, match="arm_points_mm"):
        record_trajectory(tmp_path / "bad.rrd", tr, arm_t=tr.t[:3], arm_points_mm=np.zeros((len(tr), 8, 3)))


def test_view_cli_with_robot(tmp_path, capsys):
    pytest.importorskip("mujoco")
    pytest.importorskip("cvxpy")
    from callibench.cli import main
    from callibench.data.mcap_io import Sample, SampleMeta, write_sample

    log = write_sample(tmp_path / "s.mcap", Sample(traj(), SampleMeta(sample_id="v0", calligrapher="c", synthetic=True),
                                                  image=np.zeros((256, 256), np.float32)))  # the canvas size, as the reader requires
    out = tmp_path / "v.rrd"
    assert main(["view", str(log), "--out", str(out), "--robot", "builtin"]) == 0
    assert "executed, arm" in capsys.readouterr().out
    assert out.stat().st_size > 1000
    _verify(out)


def test_recording_with_prediction_and_footprints_verified(tmp_path):
    from callibench.trajectory import Centerline
    from callibench.viz.rerun_log import Footprints

    tr = traj()
    ring = np.stack([np.cos(np.linspace(0, 2 * np.pi, 16)), np.sin(np.linspace(0, 2 * np.pi, 16))], -1)
    contours = np.full((len(tr), 16, 2), np.nan)
    contours[5:30] = tr.pos[5:30, None, :2] + ring  # in contact on frames 5..29, then cleared
    cl = Centerline([np.array([[10.0, 30.0], [30.0, 40.0]])], [np.array([1.0, 2.0])])
    for pred in (cl, tr):
        out = record_trajectory(tmp_path / f"p_{type(pred).__name__}.rrd", tr, image=np.zeros((32, 32), np.float32),
                                prediction=pred, prediction_image=np.ones((32, 32), np.float32),
                                footprints=[Footprints("target", tr.t, contours)])
        assert out.stat().st_size > 1000
        _verify(out)
    with pytest.raises(ValueError, match="footprint"):
        record_trajectory(tmp_path / "bad.rrd", tr, footprints=[Footprints("target", tr.t[:3], contours)])


def test_view_cli_sample_of_a_split_with_saved_prediction(tmp_path, capsys):
    from callibench.cli import main
    from callibench.data.dataset import INDEX_NAME, SPLITS_NAME, build_index
    from callibench.data.mcap_io import Sample, SampleMeta, write_sample
    from callibench.eval.predictions import save_prediction

    root = tmp_path / "root"
    tr = traj()
    tr = Trajectory(tr.t, tr.pos - [0, 0, 1.0], tr.quat)  # below the paper: footprints on every frame
    write_sample(root / "logs" / "c" / "v0.mcap", Sample(tr, SampleMeta(sample_id="v0", calligrapher="c", synthetic=True),
                                                        image=np.zeros((256, 256), np.float32)))  # the canvas size, as the reader requires
    (root / INDEX_NAME).write_text(build_index(root).to_csv(index=False))
    (root / SPLITS_NAME).write_text('{"version": 1, "seed": 0, "splits": {"collected": ["v0"]}}')
    preds = tmp_path / "preds"
    preds.mkdir()
    save_prediction(preds / "v0.npz", tr, np.zeros((16, 16), np.float32))
    out = tmp_path / "s.rrd"
    assert main(["view", "v0", "--split", "collected", "--data", str(root), "--prediction", str(preds),
                 "--footprints", "--footprint-every", "4", "--out", str(out)]) == 0
    assert "prediction, footprints" in capsys.readouterr().out
    _verify(out)
    assert main(["view", "v9", "--split", "collected", "--data", str(root), "--out", str(out)]) == 2


def _entities(path: Path) -> dict[str, set[str]]:
    """Entity path -> archetype:component columns of an .rrd, from `rerun rrd print`."""
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("the rerun CLI (from rerun-sdk) is not installed")
    r = subprocess.run([cli, "rrd", "print", str(path)], capture_output=True, text=True, timeout=120,
                       env={"RERUN_ANALYTICS": "0", "PATH": ""})
    assert r.returncode == 0, r.stderr
    out: dict[str, set[str]] = {}
    for line in r.stdout.splitlines():
        if line.startswith("Chunk(") and " - /" in line and "data columns: [" in line:
            entity = line.split(" - /", 1)[1].split(" - ", 1)[0]
            cols = line.rsplit("data columns: [", 1)[1].rstrip("]").split()
            out.setdefault("/" + entity, set()).update(cols)
    return out


def test_evenly_spreads_over_candidates():
    from callibench.viz.rerun_log import evenly

    assert evenly(np.arange(10, 20), 3).tolist() == [10, 14, 19]  # linspace 0, 4.5, 9 rounds half to even
    assert evenly(np.array([2, 5]), 4).tolist() == [2, 5]
    assert evenly(np.arange(5), 0).tolist() == []


def test_particles_and_ink_steps_cut_from_a_simulation():
    """Particle frames are contact frames with contact particles at the paper; the last ink step
    is the simulator's own final ink, and ink only grows."""
    from callibench.canvas import Canvas
    from callibench.sim import BrushParams, simulate
    from callibench.viz.rerun_log import ink_steps, particle_frames

    prm = BrushParams(n_bristles=40, n_particles=10, n_kinematic=3)
    tr = traj()
    tr = Trajectory(tr.t, tr.pos - [0, 0, 1.0], tr.quat)  # pressing 1 mm: in contact
    canvas = Canvas(px=64)
    res = simulate(tr, prm, canvas, seed=0, record_particles=True)
    assert res.in_contact.sum() > 4
    pf = particle_frames("target", tr.t, res.particles, res.in_contact, 3, prm.contact_eps_mm)
    assert pf.points.shape == (3, 40 * 10, 3) and pf.contact.shape == (3, 400)
    assert np.all(res.in_contact[pf.frames]) and pf.contact.any(axis=1).all()
    assert np.all(pf.points[pf.contact][:, 2] <= prm.contact_eps_mm)
    ink = ink_steps("target", tr.t, res.contours, canvas, 4)
    assert ink.images.shape == (4, 64, 64) and ink.frames[-1] == np.flatnonzero(res.in_contact)[-1]
    assert np.allclose(ink.images[-1], res.ink, atol=1e-6)
    assert np.all(np.diff(ink.images.reshape(4, -1).sum(axis=1)) > 0)
    with pytest.raises(ValueError, match="particles"):
        particle_frames("target", tr.t[:3], res.particles, res.in_contact, 3, prm.contact_eps_mm)


def test_view_cli_particles_and_ink_steps_verified(tmp_path, capsys):
    """`callibench view LOG --particle-frames 2 --ink-steps 3 --robot builtin`: the recording passes
    `rerun rrd verify` and holds the path, brush transforms, particles, accumulating ink and arm."""
    pytest.importorskip("mujoco")
    pytest.importorskip("cvxpy")
    from callibench.cli import main
    from callibench.data.mcap_io import Sample, SampleMeta, write_sample

    tr = traj(30)
    tr = Trajectory(tr.t, tr.pos - [0, 0, 1.0], tr.quat)
    log = write_sample(tmp_path / "s.mcap", Sample(tr, SampleMeta(sample_id="v0", calligrapher="c", synthetic=True),
                                                  image=np.zeros((256, 256), np.float32)))  # the canvas size, as the reader requires
    out = tmp_path / "pi.rrd"
    assert main(["view", str(log), "--out", str(out), "--particle-frames", "2", "--ink-steps", "3",
                 "--robot", "builtin"]) == 0
    assert "particles, ink steps" in capsys.readouterr().out
    _verify(out)
    ent = _entities(out)
    assert "Points3D:positions" in ent["/world/particles/target"] and "Points3D:colors" in ent["/world/particles/target"]
    assert "Image:buffer" in ent["/ink/accumulated/target"] and "/ink/accumulated/executed" in ent
    assert "LineStrips3D:strips" in ent["/world/target/path"] and "LineStrips3D:colors" in ent["/world/target/path"]
    assert any(c.startswith("Transform3D:") for c in ent["/world/target/brush"])
    assert "/world/arm" in ent
    assert main(["view", str(log), "--out", str(out), "--particle-frames", "-1"]) == 2
