"""Trajectory, Centerline, resampling invariants and stroke segmentation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from callibench.trajectory import (
    Centerline, SegmentationParams, Trajectory, arc_length, resample_polyline, segment_strokes,
)


def _helix(n=200):
    t = np.linspace(0, 2, n)
    pos = np.column_stack([20 * np.cos(t), 20 * np.sin(t), 3 * t])
    quat = Rotation.from_euler("z", (t * 40)[:, None], degrees=True).as_quat()
    return Trajectory(t, pos, quat)


def test_validation_errors():
    t = np.arange(4.0)
    q = np.tile([0, 0, 0, 1.0], (4, 1))
    with pytest.raises(ValueError, match="pos must have shape"):
        Trajectory(t, np.zeros((4, 2)), q)
    with pytest.raises(ValueError, match="non-finite value at frame 2"):
        Trajectory(t, np.array([[0, 0, 0], [0, 0, 0], [np.nan, 0, 0], [0, 0, 0.0]]), q)
    with pytest.raises(ValueError, match="not strictly increasing at frame 2"):
        Trajectory(np.array([0, 1, 1, 2.0]), np.zeros((4, 3)), q)
    with pytest.raises(ValueError, match="not a unit quaternion at index 3"):
        Trajectory(t, np.zeros((4, 3)), np.vstack([q[:3], [0, 0, 0, 2.0]]))
    with pytest.raises(ValueError, match="zero quaternion"):
        Trajectory(t, np.zeros((4, 3)), np.vstack([q[:3], [0, 0, 0, 0.0]]))


def test_quaternion_signs_made_continuous_on_construction():
    tr = _helix()
    q = tr.quat.copy()
    q[::3] *= -1
    tr2 = Trajectory(tr.t, tr.pos, q)
    assert np.all(np.einsum("ij,ij->i", tr2.quat[1:], tr2.quat[:-1]) > 0)


def test_resample_time_matches_scipy_slerp_and_keeps_endpoints():
    tr = _helix()
    rs = tr.resample_time(n=57)
    assert len(rs) == 57 and rs.t[0] == tr.t[0] and rs.t[-1] == tr.t[-1]
    ref = Slerp(tr.t, Rotation.from_quat(tr.quat))(rs.t)
    ang = (Rotation.from_quat(rs.quat) * ref.inv()).magnitude()
    assert ang.max() < 1e-7
    np.testing.assert_allclose(rs.pos[:, 0], np.interp(rs.t, tr.t, tr.pos[:, 0]))
    r100 = tr.resample_time(rate_hz=100.0)
    np.testing.assert_allclose(np.diff(r100.t)[:-1], 0.01)
    assert r100.t[-1] == tr.t[-1]


def test_resample_arclength_preserves_length_and_spacing():
    tr = _helix(400)
    rs = tr.resample_arclength(150)
    L0 = arc_length(tr.pos)[-1]
    L1 = arc_length(rs.pos)[-1]
    assert abs(L1 - L0) / L0 < 1e-3  # chords of a finely sampled curve
    seg = np.linalg.norm(np.diff(rs.pos, axis=0), axis=1)
    assert seg.std() / seg.mean() < 1e-2
    np.testing.assert_array_equal(rs.pos[[0, -1]], tr.pos[[0, -1]])
    assert np.all(np.diff(rs.t) > 0)


def test_resample_polyline_on_polyline_is_exact():
    p = np.array([[0, 0], [10, 0], [10, 10.0]])
    (r,) = resample_polyline(p, 5)
    np.testing.assert_allclose(r, [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10]])
    r, w = resample_polyline(p, 3, np.array([1.0, 3.0, 5.0]))
    np.testing.assert_allclose(w, [1, 3, 5])


def test_centerline_validation_and_resampling():
    c = Centerline([np.array([[0, 0], [30, 0.0]])], [np.array([2.0, 4.0])])
    r = c.resample_arclength(1.0)
    assert len(r.strokes[0]) == 31 and np.isclose(r.total_length(), 30)
    np.testing.assert_allclose(r.widths[0][15], 3.0)
    with pytest.raises(ValueError, match="2 width arrays"):
        Centerline([np.zeros((2, 2))], [np.ones(2), np.ones(2)])
    with pytest.raises(ValueError, match="negative width"):
        Centerline([np.zeros((2, 2))], [np.array([1.0, -1.0])])


def _z_profile(z, rate=100.0):
    n = len(z)
    return Trajectory(np.arange(n) / rate, np.column_stack([np.zeros(n), np.zeros(n), z]), np.tile([0, 0, 0, 1.0], (n, 1)))


def test_segmentation_hysteresis_gap_and_min_duration():
    air, down = np.full(20, 5.0), np.full(30, -1.0)
    # Noise straddling 0 inside a stroke must not split it (hysteresis).
    noisy = np.array([-1.0, 0.1, -0.1, 0.15, -1.0] * 6)
    blip = np.full(3, -1.0)  # 20 ms touch: dropped by min_duration 0.05 s
    z = np.concatenate([air, down, air, noisy, air, blip, air])
    segs = segment_strokes(_z_profile(z))
    assert segs == [(20, 50), (70, 100)]
    # Without hysteresis the noisy stroke breaks apart.
    p = SegmentationParams(z_down_mm=0.0, z_up_mm=0.0, min_duration_s=0.0, min_gap_s=0.0)
    assert len(segment_strokes(_z_profile(z), p)) > 3
    # A short lift (10 ms < min_gap 20 ms) is bridged.
    z2 = np.concatenate([air, down, [5.0], down, air])
    assert segment_strokes(_z_profile(z2)) == [(20, 81)]


def test_segmentation_from_contact_flags():
    tr = _z_profile(np.zeros(40))
    tr.contact = np.r_[np.zeros(10, bool), np.ones(20, bool), np.zeros(10, bool)]
    assert segment_strokes(tr, use_contact=True) == [(10, 30)]
