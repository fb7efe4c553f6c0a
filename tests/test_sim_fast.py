"""The fast particle loop against the reference loop that rendered the committed /s rows.

* ``air="full"``: the level-major loop does the reference's arithmetic per particle, so the
  outputs are bit-identical (ink, chi, contours, particles).
* ``air="cheap"``: frames with the relaxed tuft well above the paper run in closed form;
  the motion is the same up to float32 rounding and the 1e-3 mm relax tolerance, so particles
  agree to ~1e-3 mm and contact states and ink agree to float noise. Scenes: long air moves,
  fast lifts, and a brush still bent when it leaves the paper (it must relax physically,
  not be snapped to rest).
"""

from __future__ import annotations

import numpy as np
import pytest

from callibench import Trajectory
from callibench.canvas import Canvas
from callibench.sim import BrushParams, simulate, simulate_batch
from callibench.sim.air import AIR_MARGIN_MM, AIR_RELAX_TOL_MM
from callibench.sim.scenes import brush_quat, static_press, straight_stroke

SMALL = BrushParams(n_bristles=60, n_particles=20)
MEDIUM = BrushParams(n_bristles=150, n_particles=30)
CANVAS = Canvas(size_mm=120.0, px=384)


def _waypoints(points: list[tuple[float, float, float]], speeds: list[float], rate_hz: float = 240.0,
               tilt: float = 0.0, tilt_dir: float = 0.0) -> Trajectory:
    """Piecewise-linear tip path through ``points`` (mm), leg i at ``speeds[i]`` mm/s."""
    P = np.asarray(points, float)
    legs = np.linalg.norm(np.diff(P, axis=0), axis=-1)
    times = np.concatenate([[0.0], np.cumsum(legs / np.asarray(speeds, float))])
    t = np.arange(0.0, times[-1], 1.0 / rate_hz)
    pos = np.stack([np.interp(t, times, P[:, c]) for c in range(3)], axis=-1)
    return Trajectory(t, pos, np.tile(brush_quat(tilt, tilt_dir), (len(t), 1)))


def two_strokes_long_air(tilt: float = 0.3) -> Trajectory:
    """Press, stroke, lift, a long fast air move 10 mm up, descend, second stroke, lift."""
    return _waypoints(
        [(20, 30, 4), (22, 30, -2.5), (50, 30, -2.5), (52, 30, 10), (70, 80, 10), (72, 80, -1.5), (95, 75, -1.5), (97, 75, 6)],
        [40, 40, 200, 300, 40, 40, 200], tilt=tilt, tilt_dir=0.7,
    )


def bent_lift() -> Trajectory:
    """A deep tilted press dragged fast, then lifted within two frames (the tuft leaves the
    paper still folded), then held in the air."""
    return _waypoints([(30, 40, 3), (32, 40, -5), (60, 40, -5), (60.5, 40, 8), (61, 40, 8.0001), (90, 40, 9)],
                      [40, 120, 2000, 1, 60], tilt=0.45, tilt_dir=3.0)


SCENES = {
    "straight": lambda: straight_stroke(2.0, n_frames=200, tilt=0.3, tilt_dir=1.0),
    "deep_tilted": lambda: straight_stroke(5.0, n_frames=160, tilt=0.9, tilt_dir=2.0, roll=0.4),
    "nearly_parallel": lambda: straight_stroke(1.0, n_frames=120, tilt=np.radians(80.0)),
    "press": lambda: static_press(3.0, tilt=0.2),
    "long_air": two_strokes_long_air,
    "bent_lift": bent_lift,
}


def _run(tr: Trajectory, prm: BrushParams, **kw):
    return simulate(tr, prm, CANVAS, seed=2, record_particles=True, **kw)


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_fast_loop_without_cheap_air_matches_the_reference(scene: str) -> None:
    tr = SCENES[scene]()
    ref = _run(tr, SMALL, engine="reference")
    new = _run(tr, SMALL, air="full")
    assert ref.in_contact.any()
    assert not new.air.any()
    # Heights never depend on xy (integration is per coordinate, the fold and the paper set z
    # from the pose only), and the z arithmetic is the reference's: contact sets are identical.
    assert np.array_equal(new.particles[..., 2], ref.particles[..., 2])
    assert np.array_equal(new.chi, ref.chi) and np.array_equal(new.n_contact, ref.n_contact)
    # The fold's xy offsets are summed in another order (float32 rounding only).
    assert np.abs(new.particles - ref.particles).max() < 1e-4
    assert np.abs(new.final_particles - ref.final_particles).max() < 1e-4
    on = ref.in_contact
    assert np.array_equal(np.isnan(new.contours), np.isnan(ref.contours))
    assert np.abs(new.contours[on] - ref.contours[on]).max() < 0.05  # a grid cell at most, where a particle sits on a cell edge
    assert np.abs(new.ink - ref.ink).max() < 0.05 and np.abs(new.ink - ref.ink).mean() < 1e-4


@pytest.mark.parametrize("scene", ["long_air", "bent_lift", "straight"])
@pytest.mark.parametrize("prm", [SMALL, MEDIUM], ids=["small", "medium"])
def test_cheap_air_follows_the_same_motion(scene: str, prm: BrushParams) -> None:
    tr = SCENES[scene]()
    ref = _run(tr, prm, engine="reference")
    new = _run(tr, prm)
    assert new.air.sum() > 0.2 * len(tr) if scene != "straight" else new.air.any()
    # Same motion: particles to the relax tolerance plus float32 rounding of positions ~100 mm.
    assert np.abs(new.particles - ref.particles).max() < 2 * AIR_RELAX_TOL_MM
    assert np.array_equal(new.n_contact, ref.n_contact)
    assert np.allclose(new.chi, ref.chi, atol=0.0)
    on = ref.in_contact
    assert np.array_equal(new.in_contact, on)
    assert np.nanmax(np.abs(new.contours[on] - ref.contours[on])) < 0.05  # one 0.08 mm grid cell at most
    assert np.abs(new.ink - ref.ink).max() < 0.05 and np.abs(new.ink - ref.ink).mean() < 1e-4
    # Air frames are frames without contact, far above the paper.
    assert not new.in_contact[new.air].any()
    assert np.all(new.particles[new.air][..., 2] > prm.contact_eps_mm)


def test_a_brush_bent_when_it_leaves_the_paper_relaxes_before_cheap_air() -> None:
    tr = bent_lift()
    ref = _run(tr, MEDIUM, engine="reference")
    new = _run(tr, MEDIUM)
    last_contact = int(np.flatnonzero(ref.in_contact)[-1])
    rest = _rigid_rest(tr, MEDIUM)
    # The tuft is far above the margin right after the lift but still visibly bent ...
    bend = np.abs(ref.particles - rest).max(axis=(1, 2, 3))
    k = last_contact + 2
    assert ref.particles[k][..., 2].min() > AIR_MARGIN_MM
    assert bend[k] > 0.2
    # ... so it is integrated in full until its non-rigid part has decayed, and the air frames
    # that follow keep the reference's motion (no snap to the rest shape).
    first_air = int(np.flatnonzero(new.air & (np.arange(len(tr)) > last_contact))[0])
    assert first_air > k
    assert _affine_residual(ref.particles[first_air - 1], MEDIUM) < AIR_RELAX_TOL_MM
    assert np.abs(new.particles - ref.particles).max() < 2 * AIR_RELAX_TOL_MM


def test_fast_lift_and_drop_back_are_never_skipped() -> None:
    # Lift 3 mm and drop back within a few frames, twice: the short hops must be integrated.
    tr = _waypoints([(30, 40, 2), (31, 40, -2), (45, 40, -2), (45.2, 40, 3), (45.4, 40, -2), (60, 40, -2), (60.2, 40, 4)],
                    [40, 60, 300, 300, 60, 300])
    ref = _run(tr, SMALL, engine="reference")
    new = _run(tr, SMALL)
    assert np.array_equal(new.in_contact, ref.in_contact)
    assert np.array_equal(new.n_contact, ref.n_contact)
    assert np.abs(new.particles - ref.particles).max() < 2 * AIR_RELAX_TOL_MM


def test_batch_with_cheap_air_matches_single_runs() -> None:
    a, b = two_strokes_long_air(), straight_stroke(1.5, n_frames=90, tilt=0.2)
    batch = simulate_batch([a, b], SMALL, CANVAS, seed=4, record_particles=True)
    assert batch[0].air.any()  # a runs in closed form while b, shorter, holds its last pose in the air
    for tr, rb in zip((a, b), batch):
        rs = simulate(tr, SMALL, CANVAS, seed=4, engine="reference", record_particles=True)
        assert np.array_equal(rb.n_contact, rs.n_contact)
        assert np.abs(rb.ink - rs.ink).max() < 0.05
        assert np.abs(rb.final_particles - rs.final_particles).max() < 2 * AIR_RELAX_TOL_MM
        assert rb.particles.shape == rs.particles.shape
        assert np.abs(rb.particles - rs.particles).max() < 2 * AIR_RELAX_TOL_MM


def test_brush_too_small_for_affine_fit_runs_in_full() -> None:
    prm = BrushParams(n_bristles=2, n_particles=10)
    tr = two_strokes_long_air()
    new, ref = _run(tr, prm), _run(tr, prm, engine="reference")
    assert not new.air.any()
    assert np.abs(new.particles - ref.particles).max() < 1e-4


def test_unknown_engine_or_air_mode_is_refused() -> None:
    tr = straight_stroke(1.0, n_frames=20)
    with pytest.raises(ValueError, match="engine must be one of"):
        simulate(tr, SMALL, engine="numba")
    with pytest.raises(ValueError, match="air must be one of"):
        simulate(tr, SMALL, air="skip")


# ---------------------------------------------------------------------------- helpers


def _rigid_rest(tr: Trajectory, prm: BrushParams) -> np.ndarray:
    """(T, N_h, N_p, 3) rest shape carried rigidly by each pose (seed 2, as in _run)."""
    from callibench.geometry import quat_to_matrix
    from callibench.sim import make_brush, prepare_poses

    geo = make_brush(prm, 2)
    pos, R, _, _ = prepare_poses(tr, prm)
    rest = geo.rest.reshape(3, prm.n_bristles, prm.n_particles)
    return np.einsum("tij,jnk->tnki", R, rest) + pos[:, None, None, :]


def _affine_residual(x: np.ndarray, prm: BrushParams) -> float:
    """Largest deviation of (N_h, N_p, 3) particles from a per-level affine function of the
    root offset (lstsq, independent of the simulator's own fit)."""
    from callibench.sim import make_brush

    roots = make_brush(prm, 2).root_offset
    D = np.c_[np.ones(len(roots)), roots[:, :2]]
    worst = 0.0
    for k in range(prm.n_particles):
        Y = x[:, k, :].astype(np.float64)
        coef, *_ = np.linalg.lstsq(D, Y, rcond=None)
        worst = max(worst, float(np.abs(Y - D @ coef).max()))
    return worst


def test_batched_ink_is_bit_identical_to_frame_by_frame_deposits() -> None:
    from callibench.sim import InkAccumulator

    rng = np.random.default_rng(5)
    for canvas in (Canvas(), Canvas(size_mm=30.0, px=100)):
        polys = []
        for _ in range(120):
            a = np.sort(rng.uniform(0.0, 2 * np.pi, 128))
            r = rng.uniform(0.02, 9.0) * (1 + 0.3 * rng.standard_normal(128))  # some self-intersect
            c = rng.uniform(-8.0, canvas.size_mm + 8.0, 2)  # some off the canvas
            polys.append(np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)], axis=-1))
        polys = np.array(polys)
        e = rng.choice([1.0, 0.5, 0.37, 0.0, 2.0], len(polys))
        one = InkAccumulator(canvas)
        for p, x in zip(polys, e):
            one.add(p, exposure=float(x))
        many = InkAccumulator(canvas)
        many.add_many(polys, e, max_cells=4000)  # many chunks
        assert one.image().tobytes() == many.image().tobytes()
    with pytest.raises(ValueError, match="exposures"):
        InkAccumulator(Canvas()).add_many(polys[:2], np.array([1.0, -1.0]))


# ---------------------------------------------------------------------------- upper levels in closed form


def test_upper_levels_run_in_closed_form_while_the_tip_works_and_match_the_reference() -> None:
    # A long, deep-enough stroke on the medium brush: the levels far above the contact are
    # filtered in closed form (UpperLevels), only the lower ones are integrated.
    prm = MEDIUM
    tr = straight_stroke(2.0, n_frames=260, tilt=0.25, tilt_dir=0.5)
    ref = _run(tr, prm, engine="reference")
    new = _run(tr, prm)
    assert new.timings["upper_frames"] > 0.5 * len(tr)
    assert prm.n_kinematic + 4 <= new.timings["upper_levels_mean"] < prm.n_particles
    # Exact up to rounding (no relax tolerance): the same contact sets, particles to float32
    # noise (the closed form runs in float64, the loop in float32).
    assert np.array_equal(new.n_contact, ref.n_contact)
    assert np.array_equal(new.chi, ref.chi)
    assert np.abs(new.particles - ref.particles).max() < 1e-3
    assert np.abs(new.final_particles - ref.final_particles).max() < 1e-3
    on = ref.in_contact
    assert np.nanmax(np.abs(new.contours[on] - ref.contours[on])) < 0.05
    assert np.abs(new.ink - ref.ink).max() < 0.05 and np.abs(new.ink - ref.ink).mean() < 1e-4


def test_upper_levels_state_is_the_recursion_run_frame_by_frame() -> None:
    # Independent of the simulator loop: a non-affine start state (random bend) advanced with
    # the per-particle recursion x' = (1 - s)(1 + d) x - (1 - s) d x_prev + s tgt in float64
    # equals UpperLevels.state at every frame of its window (the 0.2 mm bend is not snapped away).
    from callibench.sim import make_brush, prepare_poses
    from callibench.sim.air import AirModel, UpperLevels

    prm = MEDIUM
    tr = straight_stroke(2.0, n_frames=80, tilt=0.3, tilt_dir=1.0)
    geo = make_brush(prm, 3)
    pos, R, _, _ = prepare_poses(tr, prm)
    pos, R = pos[None].copy(), R[None]
    pos[..., 2] += 30.0  # the stroke 30 mm up: every level stays safely above the paper
    P, Nh = prm.n_particles, prm.n_bristles
    air = AirModel(geo, pos, R, np.zeros((1, len(tr)), bool))
    rest = geo.rest.reshape(3, Nh, P).transpose(0, 2, 1).astype(np.float64)  # (3, P, Nh)
    tgt = lambda t: (R[0, t] @ rest.reshape(3, -1) + pos[0, t][:, None]).reshape(3, P, Nh)  # noqa: E731
    rng = np.random.default_rng(0)
    t0 = 30
    x2 = (tgt(t0 - 2) + rng.normal(0, 0.2, (3, P, Nh)))[None].astype(np.float32)
    x1 = (tgt(t0 - 1) + rng.normal(0, 0.2, (3, P, Nh)))[None].astype(np.float32)
    pen = np.zeros((1, len(tr), P), bool)
    up = UpperLevels(air, t0, x1, x2, 40, pen)
    assert up.ok and up.K == P and up.n == 40
    s = geo.gain.astype(np.float64)[:, None]  # (P, 1)
    d = prm.damping
    a, b = x1[0].astype(np.float64), x2[0].astype(np.float64)
    for i in range(40):
        nxt = (1 - s) * (1 + d) * a - (1 - s) * d * b + s * tgt(t0 + i)
        b, a = a, nxt
        assert np.abs(up.state(i)[0] - a).max() < 1e-5  # float32 rest offsets vs float64 taper: 1e-6 mm


def test_no_upper_window_over_penetrating_levels() -> None:
    # A level whose axial reference penetrates is folded by the contact step: it is never in
    # the closed-form part, whatever its particles' heights.
    from callibench.sim import make_brush, prepare_poses
    from callibench.sim.air import AirModel, UpperLevels

    prm = MEDIUM
    tr = straight_stroke(2.0, n_frames=60, tilt=0.0)
    geo = make_brush(prm, 3)
    pos, R, _, _ = prepare_poses(tr, prm)
    pos, R = pos[None], R[None]
    P, Nh = prm.n_particles, prm.n_bristles
    air = AirModel(geo, pos, R, np.zeros((1, len(tr)), bool))
    rest = geo.rest.reshape(3, Nh, P).transpose(0, 2, 1)
    x = (R[0, 20] @ rest.reshape(3, -1) + pos[0, 20][:, None]).reshape(1, 3, P, Nh).astype(np.float32)
    x[:, 2] += 50.0
    pen = np.zeros((1, len(tr), P), bool)
    pen[0, 30, 12] = True
    up = UpperLevels(air, 21, x, x, 60, pen)
    assert up.K <= 12 or up.t_end <= 30


def test_footprints_of_many_frames_equal_frame_by_frame() -> None:
    from callibench.sim.section import footprint_contour, footprint_contours

    prm = BrushParams()
    rng = np.random.default_rng(1)
    xys = []
    for i in range(60):
        n = int(rng.integers(1, 400))
        if i % 3 == 0:
            xy = rng.normal(0, 1.5, (n, 2)) + rng.uniform(-50, 50, 2)
        elif i % 3 == 1:  # two pieces: the hull or the larger piece
            xy = np.concatenate([rng.normal(0, 0.5, (n, 2)), rng.normal(3, 0.5, (n, 2))])
        else:  # one or two grid cells: the splat disc
            xy = rng.uniform(0, 0.05, (n, 2))
        xys.append(xy.astype(np.float32))
    one = np.stack([footprint_contour(x, prm) for x in xys])
    assert np.abs(footprint_contours(xys, prm) - one).max() < 1e-9


def test_batched_ink_handles_vertices_on_sample_rows_and_columns() -> None:
    # Axis-aligned boxes and diamonds whose vertices and edges fall exactly on fine sample rows
    # and columns (ties in the crossings' sort), touching and crossing the canvas edges: the
    # batched counts give the same image as frame-by-frame deposits, and a box covering whole
    # pixels inks exactly them.
    from callibench.sim import InkAccumulator

    canvas = Canvas(size_mm=20.0, px=80)  # 0.25 mm per pixel, 1/16 mm per sample row at S = 4
    polys = []
    for x0, y0, s in [(2.0, 3.0, 1.0), (0.0, 0.0, 2.5), (18.5, 18.5, 3.0), (5.125, 7.0625, 0.5), (-1.0, 10.0, 1.5)]:
        polys.append(np.array([[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]]))
        c = np.array([x0 + s / 2, y0 + s / 2])
        polys.append(c + np.array([[s / 2, 0.0], [0.0, s / 2], [-s / 2, 0.0], [0.0, -s / 2]]))
    polys = np.array(polys)
    e = np.array([1.0, 0.5] * 5)
    one = InkAccumulator(canvas)
    for p, x in zip(polys, e):
        one.add(p, exposure=float(x))
    many = InkAccumulator(canvas)
    many.add_many(polys, e, max_cells=50)
    assert one.image().tobytes() == many.image().tobytes()
    box = InkAccumulator(canvas)
    box.add_many(polys[:1])  # x 2..3 mm, y 3..4 mm: columns 8..11, rows 64..67 (v down)
    img = box.image()
    assert img.sum() == 16.0 and np.all(img[64:68, 8:12] == 1.0)
