"""The cumulative cubic SE(3) B-spline against closed forms, scipy's Rotation and its smoothness.

A uniform cubic B-spline approximates its control points, it does not interpolate them: at knot i
the position is (P_{i-1} + 4 P_i + P_{i+1}) / 6 and the orientation R_{i-1} Exp(5/6 d_i) Exp(1/6 d_{i+1})
(d_i = Log(R_{i-1}^-1 R_i)); with the default end padding it passes exactly through the first and
last control pose.
"""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from callibench import geometry as g


def _controls(n=9, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 3.0, (n, 3)), axis=0)
    rv = np.cumsum(rng.normal(0, 0.4, (n, 3)), axis=0)
    quat = g.quat_continuity(Rotation.from_rotvec(rv).as_quat())
    return pos, quat


def _scipy_reference(pos, quat, s):
    """The same definition written with scipy Rotation objects, unpadded, one query at a time."""
    R = Rotation.from_quat(quat)
    out_p, out_q = [], []
    for si in s:
        i = min(int(np.floor(si)), len(pos) - 3)
        u = si - i
        B = np.array([(1 - u) ** 3, 4 - 6 * u**2 + 3 * u**3, 1 + 3 * u + 3 * u**2 - 3 * u**3, u**3]) / 6
        Bc = np.array([5 + 3 * u - 3 * u**2 + u**3, 1 + 3 * u + 3 * u**2 - 2 * u**3, u**3]) / 6
        out_p.append(B @ pos[i - 1 : i + 3])
        r = R[i - 1]
        for j in range(1, 4):
            d = (R[i + j - 2].inv() * R[i + j - 1]).as_rotvec()
            r = r * Rotation.from_rotvec(Bc[j - 1] * d)
        out_q.append(r.as_quat())
    return np.array(out_p), np.array(out_q)


def test_matches_scipy_rotation_reference():
    pos, quat = _controls()
    s = np.linspace(1.0, len(pos) - 2.0, 57)
    p, q = g.se3_bspline(pos, quat, s, pad=False)
    rp, rq = _scipy_reference(pos, quat, s)
    np.testing.assert_allclose(p, rp, atol=1e-12)
    np.testing.assert_allclose(g.quat_angle_between(q, rq), 0.0, atol=1e-7)


def test_knots_are_the_b_spline_averages_not_the_controls():
    pos, quat = _controls()
    n = len(pos)
    p, q = g.se3_bspline(pos, quat, np.arange(1, n - 1), pad=False)
    np.testing.assert_allclose(p, (pos[:-2] + 4 * pos[1:-1] + pos[2:]) / 6, atol=1e-12)
    R = Rotation.from_quat(quat)
    for k, i in enumerate(range(1, n - 1)):
        d1 = (R[i - 1].inv() * R[i]).as_rotvec()
        d2 = (R[i].inv() * R[i + 1]).as_rotvec()
        ref = R[i - 1] * Rotation.from_rotvec(5 / 6 * d1) * Rotation.from_rotvec(d2 / 6)
        assert g.quat_angle_between(q[k], ref.as_quat()) < 1e-7
    # Near, not through, the interior controls: within the second difference / 6.
    err = np.linalg.norm(p - pos[1:-1], axis=1)
    bound = np.linalg.norm(pos[:-2] - 2 * pos[1:-1] + pos[2:], axis=1) / 6
    np.testing.assert_allclose(err, bound, rtol=1e-9)
    assert err.max() > 0.1  # the test data really are off the curve


def test_padded_spline_starts_and_ends_at_the_controls():
    pos, quat = _controls(n=5, seed=3)
    p, q = g.se3_bspline(pos, quat, np.array([0.0, 4.0]), t0=0.0, dt=1.0)
    np.testing.assert_allclose(p, pos[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(g.quat_angle_between(q, quat[[0, -1]]), 0.0, atol=1e-7)
    # Time axis: control i at t0 + i dt.
    p2, _ = g.se3_bspline(pos, quat, np.array([0.5, 0.5 + 4 * 0.02]), t0=0.5, dt=0.02)
    np.testing.assert_allclose(p2, pos[[0, -1]], atol=1e-12)


def test_line_and_constant_rotation_closed_form():
    # Positions evenly on a line and a constant angular step about one axis: the spline is the
    # linear function of time exactly (B-splines reproduce linear functions; the cumulative
    # basis sums to 1 + u, so the angle is phi (i + u)).
    n, phi = 7, 0.35
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    i = np.arange(n)
    pos = np.array([4.0, -1.0, 0.5]) + np.outer(i, [1.5, 0.25, -2.0])
    quat = Rotation.from_rotvec(np.outer(i * phi, axis)).as_quat()
    t = np.linspace(0, (n - 1) * 0.1, 101)
    p, q = g.se3_bspline(pos, quat, t, dt=0.1)
    s = t / 0.1
    np.testing.assert_allclose(p, np.array([4.0, -1.0, 0.5]) + np.outer(s, [1.5, 0.25, -2.0]), atol=1e-12)
    ref = Rotation.from_rotvec(np.outer(s * phi, axis)).as_quat()
    np.testing.assert_allclose(g.quat_angle_between(q, ref), 0.0, atol=1e-7)


def test_unit_quaternions_and_sign_continuity_everywhere():
    pos, quat = _controls(n=12, seed=5)
    flipped = quat * np.where(np.arange(12) % 3 == 1, -1.0, 1.0)[:, None]  # q and -q: same rotations
    s = np.linspace(0, 11, 1001)
    _, q = g.se3_bspline(pos, quat, s)
    _, qf = g.se3_bspline(pos, flipped, s)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(g.quat_angle_between(q, qf), 0.0, atol=1e-7)
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0)


def _one_sided(f, s, h):
    """Left and right first, second and third derivative estimates at s (backward / forward differences)."""
    lf = [f(s - k * h) for k in range(4)]
    rf = [f(s + k * h) for k in range(4)]
    d1 = ((lf[0] - lf[1]) / h, (rf[1] - rf[0]) / h)
    d2 = ((lf[0] - 2 * lf[1] + lf[2]) / h**2, (rf[2] - 2 * rf[1] + rf[0]) / h**2)
    d3 = ((lf[0] - 3 * lf[1] + 3 * lf[2] - lf[3]) / h**3, (rf[3] - 3 * rf[2] + 3 * rf[1] - rf[0]) / h**3)
    return d1, d2, d3


def test_c2_in_position_and_angular_velocity_across_knots():
    pos, quat = _controls(n=8, seed=7)
    h = 1e-4

    def P(s):
        return g.se3_bspline(pos, quat, np.array([s]))[0][0]

    def Q(s):
        return Rotation.from_quat(g.se3_bspline(pos, quat, np.array([s]))[1][0])

    def omega(s):  # body angular velocity over [s, s + h], rad per knot spacing
        return (Q(s).inv() * Q(s + h)).as_rotvec() / h

    jumps3 = []
    for knot in (2.0, 3.0, 4.0, 5.0):
        (v_l, v_r), (a_l, a_r), (j_l, j_r) = _one_sided(P, knot, h)
        np.testing.assert_allclose(v_l, v_r, atol=1e-3)
        np.testing.assert_allclose(a_l, a_r, atol=5e-3 * max(1.0, np.abs(a_l).max()))
        jumps3.append(np.abs(j_l - j_r).max())
        # Angular velocity and angular acceleration, left (ending at the knot) and right.
        w_l, w_r = omega(knot - h), omega(knot)
        np.testing.assert_allclose(w_l, w_r, atol=1e-3)
        al_l = (omega(knot - h) - omega(knot - 2 * h)) / h
        al_r = (omega(knot + h) - omega(knot)) / h
        np.testing.assert_allclose(al_l, al_r, atol=5e-3 * max(1.0, np.abs(al_l).max()))
    # The stencils see a jump where there is one: a cubic B-spline's third derivative jumps at knots.
    assert max(jumps3) > 0.5


def test_torch_gradients_flow_to_the_controls():
    pos, quat = _controls(n=6, seed=9)
    p = torch.tensor(pos, requires_grad=True)
    q = torch.tensor(quat, requires_grad=True)
    s = torch.linspace(0, 5, 23, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b: g.se3_bspline_torch(a, b, s), (p, q))
    # Batched controls and an identity (zero relative rotation) segment stay finite.
    qb = torch.tensor(np.stack([quat, np.tile([0, 0, 0, 1.0], (6, 1))]), requires_grad=True)
    pb = torch.tensor(np.stack([pos, pos]))
    _, out = g.se3_bspline_torch(pb, qb, s)
    out.sum().backward()
    assert torch.isfinite(qb.grad).all()


def test_bad_input_is_named():
    pos, quat = _controls(n=3)
    with pytest.raises(ValueError, match="at least 4"):
        g.se3_bspline(pos, quat, np.array([1.0]), pad=False)
    with pytest.raises(ValueError, match="non-finite"):
        g.se3_bspline(pos, np.full((3, 4), np.nan), np.array([1.0]))
    with pytest.raises(ValueError, match="dt"):
        g.se3_bspline(pos, quat, np.array([1.0]), dt=0.0)
