"""CalliMaster's Stage V priors (priors.py) and L_real (real_loss.py): each prior against a
trajectory that violates it and one that does not; L_real's gradients and image term."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from callibench.baselines.callimaster import priors as Pr
from callibench.baselines.callimaster import real_loss as RL

T = 96


def _line(x0: float, x1: float, y: float, n: int = T) -> torch.Tensor:
    x = torch.linspace(x0, x1, n, dtype=torch.float64)
    return torch.stack([x, torch.full_like(x, y)], -1)[None]  # (1, n, 2)


def _grad(f, *xs):
    xs = [x.clone().requires_grad_(True) for x in xs]
    v = f(*xs)
    v.backward()
    return v.detach(), [x.grad for x in xs]


def test_omega_z_band_and_contact_consistency():
    lo, hi = Pr.Z_BAND_MM
    c = torch.tensor([[0.0, 0.0, 1.0, 1.0, 0.0]], dtype=torch.float64)
    ok = torch.tensor([[10.0, 2.0, -1.0, -3.0, 20.0]], dtype=torch.float64)
    v, (g, _) = _grad(Pr.omega_z, ok, c)
    assert v == 0.0 and torch.all(g == 0)
    # 4.5 mm above the band in the air, 2 mm above the paper in contact, 1 mm below the deepest press
    bad = torch.tensor([[hi + 4.5, 2.0, 2.0, lo - 1.0, -0.5]], dtype=torch.float64)
    v, (g, _) = _grad(Pr.omega_z, bad, c)
    assert float(v) == pytest.approx((4.5**2 + 0 + 2.0**2 + 1.0 + 0.25) / 5)
    assert torch.all(torch.isfinite(g)) and g[0, 0] > 0 and g[0, 3] < 0 and g[0, 2] > 0
    # the penalty also trains the contact probability: contact claimed while above the paper
    _, (_, gc) = _grad(Pr.omega_z, torch.tensor([[3.0]]), torch.tensor([[0.5]]))
    assert gc[0, 0] > 0
    with pytest.raises(ValueError, match="lo < 0 < hi"):
        Pr.omega_z(ok, c, (1.0, 5.0))


def test_contact_path_length_matches_numpy_and_omega_len():
    from callibench.trajectory import arc_length

    rng = np.random.default_rng(0)
    xy = torch.tensor(np.cumsum(rng.normal(size=(1, 50, 2)), axis=1))
    c = torch.ones(1, 50, dtype=torch.float64)
    assert float(Pr.contact_path_length(xy, c)[0]) == pytest.approx(arc_length(xy[0].numpy())[-1], rel=1e-9)
    line = _line(10.0, 70.0, 40.0)  # 60 mm, all in contact
    c = torch.ones(1, T, dtype=torch.float64)
    skel = torch.tensor([60.0 / 0.95], dtype=torch.float64)
    v, (g, _) = _grad(lambda a, b: Pr.omega_len(a, b, skel, ratio=0.95, tol=0.15), line, c)
    assert float(v) == pytest.approx(0.0, abs=1e-12) and torch.all(g.abs() < 1e-9)
    # only the first half touches the paper: L = 30 mm, |L / (0.95 S) - 1| = 0.5
    half = torch.zeros(1, T, dtype=torch.float64)
    half[0, : T // 2] = 1.0
    v, (g, gc) = _grad(lambda a, b: Pr.omega_len(a, b, skel, ratio=0.95, tol=0.15), line, half)
    step = 60.0 / (T - 1)
    L = step * (T // 2 - 1) + step * 0.5  # the half-weighted step at the switch
    assert float(v) == pytest.approx((abs(L / 60.0 - 1) - 0.15) ** 2, rel=1e-6)
    assert torch.all(torch.isfinite(g)) and torch.all(gc[0, T // 2 :] <= 0)  # more contact would lower it
    with pytest.raises(ValueError, match="skeleton_len_mm"):
        Pr.omega_len(line, c, torch.tensor([0.0]))


def test_omega_revisit_retrace_versus_two_separate_strokes():
    n = T // 2
    c = torch.ones(1, T, dtype=torch.float64)
    # two parallel strokes 10 mm apart (never within the radius of each other)
    sep = torch.cat([_line(10, 70, 30, n), _line(10, 70, 40, n)], 1)
    v, (g, _) = _grad(lambda a, b: Pr.omega_revisit(a, b, radius_mm=2.0, min_gap=16), sep, c)
    assert float(v) == 0.0 and torch.all(g == 0)
    # the same stroke written twice: each point of the second pass sits on one of the first
    re = torch.cat([_line(10, 70, 30, n), _line(10, 70, 30, n)], 1)
    v, (g, _) = _grad(lambda a, b: Pr.omega_revisit(a, b, radius_mm=2.0, min_gap=16), re, c)
    # k = 1 at the twin point, and (1 - d/r)^2 for the neighbours within 2 mm (step 60/47 mm)
    step = 60.0 / (n - 1)
    ks = 1 + 2 * sum((1 - j * step / 2.0) ** 2 for j in range(1, 4) if j * step < 2.0)
    assert float(v) == pytest.approx(n * ks / (T + 1), rel=0.05)
    assert float(v) > 0.5 and torch.all(torch.isfinite(g))
    # gap: the pass back over the stroke is far in time; lifting the second pass (c = 0) frees it
    c2 = c.clone()
    c2[0, n:] = 0.0
    assert float(Pr.omega_revisit(re, c2, radius_mm=2.0, min_gap=16)) == 0.0


def test_omega_break_flicker_versus_clean_strokes():
    clean = torch.zeros(1, T, dtype=torch.float64)
    clean[0, 10:40] = 1.0
    clean[0, 55:90] = 1.0
    v, (g,) = _grad(lambda c: Pr.omega_break(c, window=3), clean)
    assert float(v) == 0.0 and torch.all(torch.isfinite(g))
    flicker = torch.tensor([[float(i % 2) for i in range(T)]], dtype=torch.float64)
    v, (g,) = _grad(lambda c: Pr.omega_break(c, window=3), flicker)
    assert float(v) == pytest.approx(sum(T - 1 - k for k in (1, 2, 3)) / (T - 1))
    assert torch.all(torch.isfinite(g))
    half = torch.full((1, T), 0.5, dtype=torch.float64)
    assert float(Pr.omega_break(half, window=3)) == pytest.approx(0.25 * sum(T - 1 - k for k in (1, 2, 3)) / (T - 1))
    # a gap of 3 steps is within the window, one of 4 is not
    g3 = torch.ones(1, 20, dtype=torch.float64)
    g3[0, 8:11] = 0
    g4 = torch.ones(1, 20, dtype=torch.float64)
    g4[0, 8:12] = 0
    assert float(Pr.omega_break(g3, window=3)) > 0 and float(Pr.omega_break(g4, window=3)) == 0.0


def test_omega_vel_matches_rhythm_not_direction():
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    teacher = torch.stack([10 + 60 * t, 40 + 0 * t, -1 + 0 * t], -1)[None]
    # same speeds along another direction and place: no penalty
    turned = torch.stack([40 + 0 * t, 5 + 60 * t, -2 + 0 * t], -1)[None]
    v, (g, gt) = _grad(lambda a, b: Pr.omega_vel(a, b), turned, teacher)
    assert float(v) == pytest.approx(0.0, abs=1e-9) and torch.all(g.abs() < 1e-6)
    assert gt is None  # the teacher is frozen: no gradient reaches it
    # same path, another rhythm (slow start, fast end)
    warped = torch.stack([10 + 60 * t**2, 40 + 0 * t, -1 + 0 * t], -1)[None]
    v, (g, _) = _grad(lambda a, b: Pr.omega_vel(a, b), warped, teacher)
    assert float(v) > 0.05 and torch.all(torch.isfinite(g)) and float(g.abs().sum()) > 0


def test_matrix_to_quat_torch_matches_scipy_and_has_finite_gradients():
    from scipy.spatial.transform import Rotation

    from callibench.geometry import matrix_to_quat

    R = Rotation.random(200, random_state=1).as_matrix()
    # near-180-degree rotations about each axis, where w ~ 0
    R = np.concatenate([R, Rotation.from_rotvec(np.eye(3) * (math.pi - 1e-3)).as_matrix()])
    Rt = torch.tensor(R, requires_grad=True)
    q = RL.matrix_to_quat_torch(Rt)
    np.testing.assert_allclose(q.detach().numpy(), matrix_to_quat(R), atol=1e-9)
    q.sum().backward()
    assert torch.all(torch.isfinite(Rt.grad))


def test_frames_at_rate_reads_the_points_at_the_surrogate_rate():
    t = torch.linspace(0, 1, 11, dtype=torch.float64)
    xyz = torch.stack([t * 10, t * 0, -t], -1)[None].repeat(2, 1, 1)
    quat = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(2, 11, 4)
    pos, q, mask, pf = RL.frames_at_rate(xyz, quat, torch.tensor([0.5, 0.25]), 120.0)
    assert pos.shape == (2, 61, 3) and mask[0].sum() == 61 and mask[1].sum() == 31
    np.testing.assert_allclose(pos[0, :, 0].numpy(), np.linspace(0, 10, 61), atol=1e-9)  # linear in time
    np.testing.assert_allclose(pos[1, :31, 0].numpy(), np.linspace(0, 10, 31), atol=1e-9)
    assert torch.all(pos[1, 31:] == pos[1, 30])  # held past the end
    assert pf[0, -1] == 60 and pf[1, -1] == 30 and pf[0, 0] == 0
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0)


def _stroke(dx: float = 0.0, n: int = 24, dur: float = 0.6):
    """A short horizontal stroke: descend, write 20 mm at 2 mm depth, lift (T = n points)."""
    from callibench.trajectory import Trajectory

    u = np.linspace(0, 1, n)
    x = 30 + 20 * u + dx
    z = np.where(u < 0.15, 2 - 4 * u / 0.15, np.where(u > 0.85, -2 + 4 * (u - 0.85) / 0.15, -2.0))
    pos = np.stack([x, np.full(n, 40.0), z], 1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Trajectory(np.linspace(0, dur, n), pos, quat)


def test_real_loss_gradients_and_image_term_prefers_the_drawn_target(tiny_brush):
    from callibench.canvas import Canvas
    from callibench.forward.raster import downsample_coverage
    from callibench.sim import simulate_batch

    from callibench.baselines.callimaster.priors import skeleton_length_mm

    canvas = Canvas(80.0, 256)
    tr = _stroke()
    # the target: the bristle simulator's ink of the same stroke at 120 Hz (independent of the surrogate)
    ink = simulate_batch([tr.resample_time(rate_hz=120.0)], tiny_brush, canvas, 0)[0].ink
    target = downsample_coverage(torch.tensor(ink, dtype=torch.float32)[None], 128)
    skel = torch.tensor([skeleton_length_mm(ink)], dtype=torch.float64)
    dur = torch.tensor([tr.duration])

    def run(dx: float, grad: bool = False):
        s = _stroke(dx)
        xyz = torch.tensor(s.pos[None], requires_grad=grad)
        aa = torch.zeros(1, len(s), 3, dtype=torch.float64, requires_grad=grad)  # axis-angle about the vertical brush
        K = torch.zeros(1, len(s), 3, 3, dtype=torch.float64)
        K = K + torch.stack([torch.stack([0 * aa[..., 0], -aa[..., 2], aa[..., 1]], -1),
                             torch.stack([aa[..., 2], 0 * aa[..., 0], -aa[..., 0]], -1),
                             torch.stack([-aa[..., 1], aa[..., 0], 0 * aa[..., 0]], -1)], -2)
        R = torch.matrix_exp(K)
        logit = torch.where(xyz[..., 2] < 0, 30.0, -30.0).detach()  # a decided contact head
        loss, info = RL.real_loss(xyz, R, logit, dur, target, canvas, skel, xyz.detach(), RL.RealLossWeights(),
                                  render_px=128)
        if grad:
            loss.backward()
        return loss, info, xyz, aa

    loss, info, xyz, aa = run(0.0, grad=True)
    assert math.isfinite(info["loss"]) and info["contact"] > 0.2 and info["frames"] == pytest.approx(73)
    assert torch.all(torch.isfinite(xyz.grad)) and float(xyz.grad.abs().sum()) > 0
    assert torch.all(torch.isfinite(aa.grad)) and float(aa.grad.abs().sum()) > 0
    _, far, _, _ = run(12.0)
    assert info["img"] < far["img"] - 0.2, (info, far)
    assert info["vel"] == 0.0 and info["z"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="target_ink"):
        RL.real_loss(xyz.detach(), torch.eye(3).expand(1, 24, 3, 3).double(), torch.zeros(1, 24), dur,
                     target[0], canvas, skel, None)


def test_real_loss_weights_round_trip():
    w = RL.RealLossWeights(lambda_z=0.3)
    assert RL.RealLossWeights.from_dict(w.to_dict()) == w
    with pytest.raises(ValueError, match="unknown fields"):
        RL.RealLossWeights.from_dict({"lambda_q": 1.0})


def test_synth_trajectories_satisfy_the_height_band(demo_root):
    """The band's defaults come from CalliTraj-synth: the demo root's train logs (same generator) lie inside it."""
    from callibench.baselines.callimaster.data_checks import prior_stats

    st = prior_stats(demo_root)
    assert st["n_logs"] == 5
    lo, hi = Pr.Z_BAND_MM
    assert st["z_min_mm"][0] >= lo and st["z_max_mm"][-1] <= hi
    assert st["omega_z_default_band"][-1] == 0.0
    assert 0.3 < st["contact_len_over_skeleton_len"][3] < 3.0
