"""Trajectory metrics against independent references and invariants."""

from __future__ import annotations

import sys
from functools import lru_cache

import numpy as np
import pytest
from scipy.spatial.distance import cosine as scipy_cosine_distance
from scipy.spatial.distance import directed_hausdorff
from scipy.spatial.transform import Rotation

from callibench.metrics import (
    METRICS,
    discrete_frechet,
    frechet,
    kabsch,
    metrics_of_kind,
    orientation_mae,
    prepare_paths,
    rmse,
    xyz_cosine,
)
from callibench.trajectory import Trajectory


def _walk(seed: int, n: int, dim: int = 3) -> np.ndarray:
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, dim)), axis=0)


def _helix(n: int, turns: float = 1.5, radius: float = 20.0, pitch: float = 4.0) -> np.ndarray:
    """Points with equal chord lengths, so arc-length resampling to n returns them."""
    s = np.linspace(0.0, 2 * np.pi * turns, n)
    return np.stack([radius * np.cos(s) + 40.0, radius * np.sin(s) + 40.0, pitch * s], axis=1)


def _quats(seed: int, n: int) -> np.ndarray:
    """Smoothly varying random unit quaternions (n, 4) xyzw."""
    rng = np.random.default_rng(seed)
    rv = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    return Rotation.from_rotvec(rv).as_quat()


def _traj(pos: np.ndarray, quat: np.ndarray) -> Trajectory:
    return Trajectory(np.linspace(0.0, 1.0, len(pos)), pos, quat)


def _rigid(seed: int) -> tuple[Rotation, np.ndarray]:
    rng = np.random.default_rng(seed)
    return Rotation.random(random_state=seed), rng.normal(scale=30.0, size=3)


# --- discrete Fréchet -------------------------------------------------------------------


def _frechet_brute(a: np.ndarray, b: np.ndarray) -> float:
    """The recursive definition of Eiter & Mannila, memoised."""

    @lru_cache(maxsize=None)
    def c(i: int, j: int) -> float:
        d = float(np.linalg.norm(a[i] - b[j]))
        if i == 0 and j == 0:
            return d
        if i == 0:
            return max(c(0, j - 1), d)
        if j == 0:
            return max(c(i - 1, 0), d)
        return max(min(c(i - 1, j), c(i - 1, j - 1), c(i, j - 1)), d)

    return c(len(a) - 1, len(b) - 1)


@pytest.mark.parametrize("seed", range(12))
def test_frechet_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n, m = (int(x) for x in rng.integers(1, 25, size=2))
    dim = int(rng.integers(1, 4))
    a, b = _walk(seed, n, dim), _walk(seed + 1000, m, dim)
    assert discrete_frechet(a, b) == pytest.approx(_frechet_brute(a, b), rel=1e-12, abs=1e-12)


def test_frechet_brute_force_longer_paths() -> None:
    a, b = _walk(1, 120), _walk(2, 90)
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 5000))
    try:
        expected = _frechet_brute(a, b)
    finally:
        sys.setrecursionlimit(old)
    assert discrete_frechet(a, b) == pytest.approx(expected, rel=1e-12)


def test_frechet_hand_cases() -> None:
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    # A parallel copy 1 mm above: every coupling pairs points 1 apart.
    assert discrete_frechet(line, line + [0.0, 1.0]) == pytest.approx(1.0)
    # The same points walked backwards: the ends must be paired, 0 with 2 -> 2,
    # although the point sets are equal (Hausdorff 0).
    assert discrete_frechet(line, line[::-1]) == pytest.approx(2.0)
    assert discrete_frechet(line, line) == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_frechet_symmetric_and_at_least_hausdorff(seed: int) -> None:
    a, b = _walk(seed, 60), _walk(seed + 50, 45)
    f = discrete_frechet(a, b)
    assert f == pytest.approx(discrete_frechet(b, a), rel=1e-12)
    h = max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0])
    assert f >= h - 1e-12
    # The metric (after resampling and alignment) is symmetric too, and >= Hausdorff of the aligned sets.
    assert frechet(a, b, n=64) == pytest.approx(frechet(b, a, n=64), rel=1e-9)
    pp = prepare_paths(a, b, n=64)
    pa = pp.pred_rigid
    h2 = max(directed_hausdorff(pa, pp.ref)[0], directed_hausdorff(pp.ref, pa)[0])
    assert frechet(a, b, n=64) >= h2 - 1e-12


# --- Kabsch -----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_kabsch_matches_scipy_align_vectors(seed: int) -> None:
    rng = np.random.default_rng(seed)
    moving = rng.normal(scale=10.0, size=(40, 3))
    rot, t = _rigid(seed)
    fixed = rot.apply(moving) + t + rng.normal(scale=0.5, size=moving.shape)
    r, tt = kabsch(moving, fixed)
    mc, fc = moving - moving.mean(0), fixed - fixed.mean(0)
    expected, _ = Rotation.align_vectors(fc, mc)
    np.testing.assert_allclose(r, expected.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(tt, fixed.mean(0) - r @ moving.mean(0), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_kabsch_recovers_exact_motion_and_refuses_reflection() -> None:
    rng = np.random.default_rng(7)
    moving = rng.normal(size=(30, 3))
    rot, t = _rigid(7)
    r, tt = kabsch(moving, rot.apply(moving) + t)
    np.testing.assert_allclose(r, rot.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(tt, t, atol=1e-10)
    mirrored = moving * [1.0, 1.0, -1.0]
    r, _ = kabsch(moving, mirrored)
    expected, _ = Rotation.align_vectors(mirrored - mirrored.mean(0), moving - moving.mean(0))
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r, expected.as_matrix(), atol=1e-9)


# --- RMSE / Fréchet after alignment -----------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_rmse_and_frechet_unchanged_by_rigid_motion_of_prediction(seed: int) -> None:
    pred, ref = _walk(seed, 150), _walk(seed + 77, 200)
    rot, t = _rigid(seed)
    moved = rot.apply(pred) + t
    assert rmse(moved, ref) == pytest.approx(rmse(pred, ref), rel=1e-9)
    assert frechet(moved, ref) == pytest.approx(frechet(pred, ref), rel=1e-9)
    assert rmse(pred, ref) > 1.0  # the two walks really differ


def test_rmse_and_frechet_zero_for_rigid_copy_and_known_offset() -> None:
    ref = _helix(100)
    rot, t = _rigid(3)
    assert rmse(rot.apply(ref) + t, ref) == pytest.approx(0.0, abs=1e-9)
    assert frechet(rot.apply(ref) + t, ref) == pytest.approx(0.0, abs=1e-9)
    # A scaled copy is not rigidly equal: RMSE > 0 (no scale in the alignment).
    assert rmse(ref * 1.2, ref) > 1.0


def test_rmse_hand_case() -> None:
    # Two parallel segments along x: after Kabsch they coincide -> 0. A segment against
    # a V of the same endpoints is not rigidly equal.
    a = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    assert rmse(a, a + [0.0, 5.0, 3.0], n=11) == pytest.approx(0.0, abs=1e-12)
    # ref = (0,0,0) -> (5,5,0) -> (10,0,0); its two legs are equally long, so resampling
    # to n = 3 gives its vertices, and a gives (0,0,0), (5,0,0), (10,0,0).
    # Centred: a -> (-5,0,0), (0,0,0), (5,0,0); ref -> (-5,-5/3,0), (0,10/3,0), (5,-5/3,0).
    # Cross-covariance diag(50, 0, 0): any rotation about x is optimal and leaves the
    # collinear a in place, so the residuals are (0,-5/3,0), (0,10/3,0), (0,-5/3,0):
    # RMSE = sqrt((25/9 + 100/9 + 25/9) / 3) = sqrt(150/27) = 2.357 mm.
    ref = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 0.0], [10.0, 0.0, 0.0]])
    assert rmse(a, ref, n=3) == pytest.approx(np.sqrt(150 / 27))


def test_resampling_makes_metrics_independent_of_point_density() -> None:
    vertices = np.array([[0.0, 0.0, 5.0], [20.0, 0.0, 0.0], [20.0, 30.0, -1.0], [50.0, 40.0, 0.0]])
    # The same polyline with uneven extra points inserted on its segments.
    rng = np.random.default_rng(4)
    dense = [vertices[0]]
    for a, b in zip(vertices[:-1], vertices[1:]):
        for s in np.sort(rng.random(int(rng.integers(3, 40)))):
            dense.append(a + s * (b - a))
        dense.append(b)
    dense_arr = np.array(dense)
    assert rmse(dense_arr, vertices) == pytest.approx(0.0, abs=1e-9)
    assert frechet(dense_arr, vertices) == pytest.approx(0.0, abs=1e-9)
    assert xyz_cosine(dense_arr, vertices) == pytest.approx(1.0, abs=1e-12)


# --- XYZ cosine ------------------------------------------------------------------------


def test_xyz_cosine_matches_scipy_on_equally_spaced_paths() -> None:
    # Helices have equal chord lengths, so resampling to their own length is the identity
    # and the metric must equal the plain cosine of the xy-centred 3n-vectors.
    ref = _helix(64)
    pred = _helix(64, turns=1.2, radius=15.0, pitch=6.0) + [3.0, -2.0, 1.0]
    pc, rc = pred.copy(), ref.copy()
    pc[:, :2] -= pc[:, :2].mean(0)
    rc[:, :2] -= rc[:, :2].mean(0)
    expected = 1.0 - scipy_cosine_distance(pc.ravel(), rc.ravel())
    assert xyz_cosine(pred, ref, n=64) == pytest.approx(expected, rel=1e-9)


def test_xyz_cosine_invariances() -> None:
    ref = _walk(5, 80)
    assert xyz_cosine(ref, ref) == pytest.approx(1.0)
    # xy translation is removed by the centring; z translation is not (z = 0 is the paper).
    assert xyz_cosine(ref + [12.0, -7.0, 0.0], ref) == pytest.approx(1.0)
    assert xyz_cosine(ref + [0.0, 0.0, 10.0], ref) < 0.999
    # Global scale about the xy centre does not change a cosine.
    c = ref.copy()
    c[:, :2] -= c[:, :2].mean(0)
    assert xyz_cosine(2.5 * c, ref) == pytest.approx(1.0)
    # Opposite paths: P = -R after centring (z = 0 so the flip is exact) -> -1.
    flat = c * [1.0, 1.0, 0.0]
    assert xyz_cosine(-flat, flat) == pytest.approx(-1.0)


def test_xyz_cosine_degenerate_paths() -> None:
    point = np.array([[10.0, 10.0, 0.0], [10.0, 10.0, 0.0]])
    assert xyz_cosine(point, point) == 1.0
    assert xyz_cosine(point, _walk(1, 10)) == 0.0
    assert xyz_cosine(_walk(1, 10), point) == 0.0


# --- orientation MAE -------------------------------------------------------------------


def test_orientation_mae_matches_scipy_magnitude() -> None:
    pos = _helix(50)
    qr, qp = _quats(1, 50), _quats(2, 50)
    got = orientation_mae(_traj(pos, qp), _traj(pos, qr), n=50)
    expected = np.degrees(np.mean((Rotation.from_quat(qp).inv() * Rotation.from_quat(qr)).magnitude()))
    assert got == pytest.approx(expected, rel=1e-7)


def test_orientation_mae_identical_zero_and_half_turn_180() -> None:
    pos, q = _helix(40), _quats(3, 40)
    ref = _traj(pos, q)
    assert orientation_mae(ref, ref) == pytest.approx(0.0, abs=1e-5)
    for axis in ("z", "x"):
        half = (Rotation.from_quat(q) * Rotation.from_euler(axis, np.pi)).as_quat()
        assert orientation_mae(_traj(pos, half), ref) == pytest.approx(180.0, abs=1e-5)


def test_orientation_mae_moves_with_the_rigid_alignment() -> None:
    # Moving the whole predicted motion rigidly (positions and brush frames) changes nothing.
    pos, qr, qp = _helix(60), _quats(4, 60), _quats(5, 60)
    rot, t = _rigid(9)
    moved = _traj(rot.apply(pos) + t, (rot * Rotation.from_quat(qp)).as_quat())
    base = orientation_mae(_traj(pos, qp), _traj(pos, qr))
    assert base > 1.0
    assert orientation_mae(moved, _traj(pos, qr)) == pytest.approx(base, rel=1e-6)


def test_orientation_mae_none_without_orientation_and_arrays_equal_trajectories() -> None:
    pos, qr, qp = _helix(30), _quats(6, 30), _quats(7, 30)
    assert orientation_mae(pos, _traj(pos, qr)) is None
    assert orientation_mae(_traj(pos, qp), pos) is None
    as_arrays = orientation_mae(np.hstack([pos, qp]), np.hstack([pos, qr]), n=40)
    assert as_arrays == pytest.approx(orientation_mae(_traj(pos, qp), _traj(pos, qr), n=40), rel=1e-9)


# --- registry, ranges, bad input -------------------------------------------------------


@pytest.mark.parametrize("spec", metrics_of_kind("trajectory"), ids=lambda s: s.name)
def test_trajectory_metrics_best_on_identical_and_in_range(spec) -> None:
    t = _traj(_helix(70), _quats(8, 70))
    assert spec(t, t) == pytest.approx(spec.best, abs=1e-5)
    other = _traj(_walk(8, 90) + 40.0, _quats(9, 90))
    v = spec(other, t)
    assert spec.range[0] <= v <= spec.range[1]


def test_registry_has_trajectory_metrics() -> None:
    assert [s.name for s in metrics_of_kind("trajectory")] == ["xyz_cosine", "rmse", "frechet", "orientation_mae"]
    assert METRICS["frechet"].unit == "mm" and not METRICS["frechet"].higher_is_better
    assert METRICS["orientation_mae"].unit == "deg"


GOOD = _helix(10)


@pytest.mark.parametrize("fn", [xyz_cosine, rmse, frechet, orientation_mae])
@pytest.mark.parametrize(
    "pred, ref, match",
    [
        (GOOD[:1], GOOD, "pred must have at least 2 points"),
        (GOOD, GOOD[:, :2], r"ref must have shape \(N, 3\)"),
        (GOOD.astype(bool), GOOD, "pred must be a real numeric array"),
        (np.where(np.arange(10)[:, None] == 3, np.nan, GOOD), GOOD, "pred has a non-finite value at point 3"),
        (GOOD, GOOD.tolist(), "ref must be a Trajectory or a numpy array"),
        (np.hstack([GOOD, np.full((10, 4), 0.9)]), GOOD, "pred quaternion columns is not a unit quaternion"),
        (GOOD, _traj(GOOD[:1], _quats(0, 1)), "ref must have at least 2 points"),
    ],
)
def test_bad_paths_raise_naming_the_argument(fn, pred, ref, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fn(pred, ref)


@pytest.mark.parametrize("n", [1, 0, 2.5, True])
def test_bad_n_raises(n) -> None:
    with pytest.raises(ValueError, match="n must be an integer >= 2"):
        rmse(GOOD, GOOD, n=n)


def test_integer_positions_are_accepted() -> None:
    ints = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0]], dtype=np.int64)
    assert rmse(ints, ints.astype(float)) == pytest.approx(0.0, abs=1e-12)


def test_position_only_preparation_matches_full_preparation() -> None:
    # The position metrics skip the orientation slerp; their points and alignment must be
    # those the orientation metric uses.
    rng = np.random.default_rng(11)
    pos = np.cumsum(rng.random((200, 3)), axis=0)
    pos[50] = pos[49]  # a repeated point
    t = _traj(pos, _quats(11, 200))
    ref = _walk(12, 150)
    full, quick = prepare_paths(t, ref, n=97), prepare_paths(t, ref, n=97, orientation=False)
    assert quick.pred_quat is None and full.pred_quat is not None
    np.testing.assert_allclose(quick.pred, full.pred, atol=1e-9)
    np.testing.assert_allclose(quick.rotation, full.rotation, atol=1e-9)


# --- rotation="z": alignment about the paper normal only ----------------------------------


def test_kabsch_about_z_recovers_a_z_rotation_and_matches_align_vectors_in_plane() -> None:
    rng = np.random.default_rng(21)
    moving = rng.normal(scale=10.0, size=(40, 3))
    rz = Rotation.from_euler("z", 1.1)
    t = np.array([3.0, -4.0, 2.0])
    r, tt = kabsch(moving, rz.apply(moving) + t, rotation="z")
    np.testing.assert_allclose(r, rz.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(tt, t, atol=1e-10)
    # With noise: the z-only rotation is the 3-D optimum for the xy-projected points.
    fixed = rz.apply(moving) + t + rng.normal(scale=1.0, size=moving.shape)
    r, _ = kabsch(moving, fixed, rotation="z")
    flat = np.array([1.0, 1.0, 0.0])
    expected, _ = Rotation.align_vectors((fixed - fixed.mean(0)) * flat, (moving - moving.mean(0)) * flat)
    np.testing.assert_allclose(r, expected.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(r[2], [0.0, 0.0, 1.0], atol=1e-15)


def test_mirrored_planar_path_three_d_alignment_flips_the_page_z_alignment_does_not() -> None:
    # The caveat in docs/metrics.md: on the paper plane, a y-mirrored character is a
    # 180-degree turn about x away from the original, so 3-D Kabsch matches it exactly.
    ref = _walk(30, 120) * [1.0, 1.0, 0.0]
    mirrored = ref * [1.0, -1.0, 1.0]
    assert rmse(mirrored, ref) == pytest.approx(0.0, abs=1e-9)
    assert rmse(mirrored, ref, rotation="z") > 1.0
    assert frechet(mirrored, ref, rotation="z") > 1.0


def test_z_alignment_invariant_to_z_rotation_and_translation_of_prediction() -> None:
    pred, ref = _walk(31, 90), _walk(32, 110)
    rz = Rotation.from_euler("z", -2.3)
    moved = rz.apply(pred) + [10.0, 20.0, 3.0]
    for fn in (rmse, frechet):
        assert fn(moved, ref, rotation="z") == pytest.approx(fn(pred, ref, rotation="z"), rel=1e-9)
    # Fewer rotations to choose from: the least-squares fit cannot improve. (Not so for
    # Fréchet, which the alignment does not minimise.)
    assert rmse(pred, ref, rotation="z") >= rmse(pred, ref) - 1e-9


def test_bad_rotation_kind_raises() -> None:
    with pytest.raises(ValueError, match="rotation must be 'xyz'"):
        rmse(GOOD, GOOD, rotation="yaw")  # type: ignore[arg-type]
