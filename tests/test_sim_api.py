"""Simulator API: parameters, determinism, batching, contact states, ink, bad input, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from callibench import Trajectory
from callibench.canvas import Canvas
from callibench.contact import N_POINTS, decode_contour
from callibench.sim import BrushParams, InkAccumulator, make_brush, polygon_coverage, simulate, simulate_batch
from callibench.sim.scenes import brush_quat, static_press, straight_stroke

SMALL = BrushParams(n_bristles=60, n_particles=20)


def test_params_roundtrip_and_validation() -> None:
    p = BrushParams(n_bristles=123, spreading=2.5)
    d = p.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert BrushParams.from_dict(d) == p
    assert BrushParams().n_total == 25_000
    with pytest.raises(ValueError, match="unknown keys"):
        BrushParams.from_dict({"bristles": 3})
    with pytest.raises(ValueError, match="n_kinematic"):
        BrushParams(n_particles=5, n_kinematic=5)
    with pytest.raises(ValueError, match="compliance"):
        BrushParams(compliance_tip=0.0)
    with pytest.raises(ValueError, match="finite"):
        BrushParams(length_mm=float("nan"))


def test_root_sampling_is_seeded_and_inside_the_ferrule() -> None:
    a, b, c = make_brush(SMALL, 1), make_brush(SMALL, 1), make_brush(SMALL, 2)
    assert np.array_equal(a.root_offset, b.root_offset)
    assert not np.array_equal(a.root_offset, c.root_offset)
    r = np.linalg.norm(a.root_offset[:, :2], axis=-1)
    assert r.max() <= SMALL.root_radius_mm
    assert a.rest.shape == (3, SMALL.n_total)


def test_same_trajectory_and_seed_give_the_same_ink_bytes() -> None:
    tr = straight_stroke(2.0, n_frames=120, tilt=0.3, tilt_dir=1.0)
    r1, r2 = simulate(tr, SMALL, seed=7), simulate(tr, SMALL, seed=7)
    assert r1.ink.dtype == np.float32 and r1.ink.shape == (256, 256)
    assert r1.ink.tobytes() == r2.ink.tobytes()
    assert r1.contact.to_array().tobytes() == r2.contact.to_array().tobytes()
    r3 = simulate(tr, SMALL, seed=8)
    assert r3.ink.tobytes() != r1.ink.tobytes()


def test_batch_matches_single_runs() -> None:
    a = straight_stroke(2.0, n_frames=100)
    b = straight_stroke(1.0, n_frames=70, start_mm=(30.0, 20.0), end_mm=(30.0, 60.0), tilt=0.4)
    batch = simulate_batch([a, b], SMALL, seed=3)
    for tr, rb in zip((a, b), batch):
        rs = simulate(tr, SMALL, seed=3)
        assert len(rb.chi) == len(tr)
        assert np.allclose(rb.ink, rs.ink, atol=1e-5)
        assert np.allclose(rb.chi, rs.chi)
        assert np.allclose(rb.final_particles, rs.final_particles, atol=1e-4)


def test_contact_states_describe_the_footprints() -> None:
    res = simulate(straight_stroke(3.0, n_frames=120), SMALL, record_particles=True)
    on = res.in_contact
    assert on.any() and not on.all()
    assert res.particles is not None and res.particles.shape == (120, 60, 20, 3)
    cs = res.contact
    assert np.all(cs.c[on] == 1.0) and np.all(cs.c[~on] == 0.0)
    assert np.all(np.isnan(res.contours[~on])) and np.all(np.isfinite(res.contours[on]))
    dec = decode_contour(cs.mu[on], cs.sigma[on], cs.F[on])
    assert dec.shape == (on.sum(), N_POINTS, 2)
    # The 32-harmonic code reproduces the footprint to a few percent of its size.
    err = np.linalg.norm(dec - res.contours[on], axis=-1).mean(axis=-1) / cs.sigma[on]
    assert np.median(err) < 0.05
    assert np.allclose(cs.mu[on], res.contours[on].mean(axis=1))
    # chi is the fraction of particles on the paper, consistent with the recorded particles.
    z = res.particles[..., 2].reshape(120, -1)
    assert np.allclose(res.chi, (z <= SMALL.contact_eps_mm).mean(axis=1))
    # Ink lies where the footprints were.
    assert res.ink.max() > 0.99 and res.ink.min() == 0.0


def test_polygon_coverage_and_saturating_accumulation() -> None:
    cv = Canvas(size_mm=80.0, px=256)
    sq = np.array([[10.0, 10.0], [20.0, 10.0], [20.0, 17.0], [10.0, 17.0]])
    r0, c0, al = polygon_coverage(sq, cv)
    assert al.sum() * cv.mm_per_px**2 == pytest.approx(70.0, rel=0.01)
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    disc = np.stack([40 + 2.3 * np.cos(th), 40 + 2.3 * np.sin(th)], -1)
    r0, c0, al = polygon_coverage(disc, cv)
    assert al.sum() * cv.mm_per_px**2 == pytest.approx(np.pi * 2.3**2, rel=0.02)
    assert 0 < al[al > 0].min() < 0.5  # anti-aliased edge
    acc = InkAccumulator(cv)
    acc.add(sq, gate=0.5)
    acc.add(sq, gate=0.5)
    im = acc.image()
    # 1 - (1 - 0.5)^2 inside the square (eq. 5)
    j, i = cv.mm_to_px(np.array([15.0, 13.0])).astype(int)[::-1]
    assert im[j, i] == pytest.approx(0.75)
    assert polygon_coverage(sq + 500.0, cv) is None


def _traj(pos: np.ndarray, quat: np.ndarray) -> Trajectory:
    return Trajectory(np.arange(len(pos)) * 0.01, pos, quat)


def test_bad_input_gives_clear_errors() -> None:
    good = straight_stroke(1.0, n_frames=10)
    with pytest.raises(ValueError, match="at least 2 frames"):
        simulate(good.slice(0, 1), SMALL)
    nan = straight_stroke(1.0, n_frames=10)
    nan.pos[4, 2] = np.nan  # edited after construction
    with pytest.raises(ValueError, match="non-finite pose at frame 4"):
        simulate(nan, SMALL)
    q = straight_stroke(1.0, n_frames=10)
    q.quat[3] *= 1.3
    with pytest.raises(ValueError, match="non-unit quaternion at frame 3"):
        simulate(q, SMALL)
    with pytest.raises(ValueError, match="Trajectory"):
        simulate("not a trajectory", SMALL)  # type: ignore[arg-type]
    # The Trajectory constructor itself rejects both as well.
    with pytest.raises(ValueError):
        _traj(np.array([[0, 0, 1.0], [0, 0, np.nan]]), np.tile([0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(ValueError):
        _traj(np.zeros((2, 3)), np.tile([0, 0, 0, 2.0], (2, 1)))


@pytest.mark.parametrize("tilt_deg", [0.0, 50.0, 89.0, 135.0])
def test_brush_pushed_through_the_paper_is_clamped_and_counted(tilt_deg: float) -> None:
    T = 40
    z = np.linspace(2.0, -60.0, T)
    pos = np.stack([np.full(T, 40.0), np.linspace(30, 50, T), z], -1)
    tr = _traj(pos, np.tile(brush_quat(np.radians(tilt_deg), 0.5), (T, 1)))
    res = simulate(tr, SMALL)
    assert res.n_clamped > 0 and res.clamped[-1]
    X = res.final_particles
    assert np.all(np.isfinite(X))
    assert X[..., 2].min() >= 0.0
    # Nothing explodes: every particle stays within a brush length or so of the (clamped) tip.
    assert np.linalg.norm(X - res.pos[-1], axis=-1).max() < 2.5 * SMALL.length_mm
    assert res.pos[:, 2].min() >= -SMALL.max_press_mm - 1e-9
    assert np.all(np.isfinite(res.ink)) and res.ink.max() <= 1.0


def test_cli_simulate_writes_png(tmp_path) -> None:
    mcap_io = pytest.importorskip("callibench.data.mcap_io")
    from PIL import Image

    from callibench.cli import main

    tr = straight_stroke(2.0, n_frames=80)
    log = tmp_path / "s.mcap"
    mcap_io.write_sample(log, mcap_io.Sample(tr, mcap_io.SampleMeta(sample_id="s", calligrapher="test", synthetic=True, brush=SMALL.to_dict())))
    out = tmp_path / "ink.png"
    states = tmp_path / "states.npz"
    assert main(["simulate", str(log), "--out", str(out), "--states", str(states)]) == 0
    im = np.asarray(Image.open(out))
    assert im.shape == (256, 256) and im.dtype == np.uint8 and im.min() < 50 and im.max() == 255
    direct = simulate(tr, SMALL).ink
    assert np.array_equal(im, np.round((1 - direct) * 255).astype(np.uint8))
    assert np.load(states)["states"].shape == (80, 68)
    assert main(["simulate", str(tmp_path / "missing.mcap"), "--out", str(out)]) == 2


def test_sim_never_imports_forward_data_or_evaluation() -> None:
    import subprocess
    import sys

    # Every module of the package, the reference loop and cheap air included; the `simulate`
    # command (which reads logs through callibench.data) lives in callibench.sim_commands.
    code = (
        "import sys, pkgutil, importlib, callibench.sim, callibench.contact\n"
        "for m in pkgutil.iter_modules(callibench.sim.__path__): importlib.import_module('callibench.sim.' + m.name)\n"
        "bad = ('callibench.forward', 'callibench.data', 'callibench.eval', 'callibench.evaluate', 'callibench.protocols')\n"
        "print(sorted(m for m in sys.modules if m.startswith(bad)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_random_poses_never_crash_or_explode() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    for k in range(8):
        T = 40
        pos = np.cumsum(rng.normal(0, 2.0, (T, 3)), 0) + [40, 40, 0]
        pos[:, 2] = rng.uniform(-20, 5, T) if k % 2 else pos[:, 2] - pos[:, 2].mean()
        q = Rotation.random(T, random_state=k).as_quat() if k % 3 == 0 else np.tile(Rotation.from_rotvec(rng.normal(0, 0.8, 3)).as_quat(), (T, 1))
        r = simulate(_traj(pos, q), SMALL, seed=k)
        X = r.final_particles
        assert np.all(np.isfinite(X)) and X[..., 2].min() >= 0.0
        assert np.abs(X - r.pos[-1]).max() < 2 * SMALL.length_mm
        assert np.all(np.isfinite(r.contours[r.in_contact])) and np.all(np.isfinite(r.ink))
