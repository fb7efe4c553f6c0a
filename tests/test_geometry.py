"""Geometry against scipy's Rotation and closed forms."""

import numpy as np
import pytest
import scipy.fft
from scipy.spatial.transform import Rotation, Slerp

from callibench import geometry as g


def test_quat_matrix_round_trip_matches_scipy():
    r = Rotation.random(50, random_state=0)
    m = g.quat_to_matrix(r.as_quat())
    np.testing.assert_allclose(m, r.as_matrix(), atol=1e-12)
    q = g.matrix_to_quat(m)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(g.quat_angle_between(q, r.as_quat()), 0.0, atol=1e-7)


def test_slerp_matches_scipy_slerp():
    r = Rotation.random(2, random_state=1)
    s = np.linspace(0, 1, 11)
    ref = Slerp([0.0, 1.0], r)(s).as_quat()
    ours = g.quat_slerp(np.repeat(r.as_quat()[:1], 11, 0), np.repeat(r.as_quat()[1:], 11, 0), s)
    np.testing.assert_allclose(g.quat_angle_between(ours, ref), 0.0, atol=1e-7)


def test_slerp_takes_short_arc_and_handles_identical():
    q = Rotation.from_euler("z", 30, degrees=True).as_quat()
    mid = g.quat_slerp(q, -q, 0.5)  # -q is the same rotation: no motion
    assert g.quat_angle_between(mid, q) < 1e-7
    q0 = np.array([0, 0, 0, 1.0])
    q1 = Rotation.from_euler("x", 90, degrees=True).as_quat()
    half = g.quat_slerp(q0, q1, 0.5)
    assert np.isclose(np.degrees(g.quat_angle_between(half, q0)), 45.0)


def test_quat_continuity_removes_sign_flips_only():
    r = Rotation.from_euler("z", np.linspace(0, 300, 40)[:, None], degrees=True)
    q = r.as_quat()
    flipped = q * np.where(np.random.default_rng(0).random(40) < 0.5, -1, 1)[:, None]
    c = g.quat_continuity(flipped)
    assert np.all(np.einsum("ij,ij->i", c[1:], c[:-1]) >= 0)
    np.testing.assert_allclose(Rotation.from_quat(c).as_matrix(), r.as_matrix(), atol=1e-12)


def test_rot6d_round_trip_and_gram_schmidt():
    m = Rotation.random(30, random_state=2).as_matrix()
    r6 = g.matrix_to_rot6d(m)
    np.testing.assert_allclose(g.rot6d_to_matrix(r6), m, atol=1e-12)
    # Any non-degenerate 6-vector maps to a proper rotation.
    noisy = g.rot6d_to_matrix(r6 * 3.0 + np.random.default_rng(3).normal(scale=0.2, size=r6.shape))
    np.testing.assert_allclose(noisy @ np.swapaxes(noisy, -1, -2), np.broadcast_to(np.eye(3), noisy.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(noisy), 1.0, atol=1e-12)


def test_dct2_basis_matches_scipy_and_is_orthonormal():
    x = np.random.default_rng(4).normal(size=48)
    phi = g.dct2_basis(48)
    np.testing.assert_allclose(phi.T @ x, scipy.fft.dct(x, norm="ortho"), atol=1e-12)
    np.testing.assert_allclose(phi.T @ phi, np.eye(48), atol=1e-12)
    np.testing.assert_allclose(g.dct2_basis(48, 32), phi[:, :32])


@pytest.mark.parametrize("bad, msg", [(np.zeros(4), "zero"), (np.array([np.nan, 0, 0, 1]), "non-finite"), (np.ones(3), "length 4")])
def test_normalize_quat_errors(bad, msg):
    with pytest.raises(ValueError, match=msg):
        g.normalize_quat(bad[None] if bad.ndim == 1 else bad)


def test_normalize_quat_tolerance():
    with pytest.raises(ValueError, match="not a unit quaternion at index 1"):
        g.normalize_quat(np.array([[0, 0, 0, 1.0], [0, 0, 0, 1.2]]), tol=1e-3)
