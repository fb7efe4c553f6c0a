"""Soft rasterizer and image loss (callibench.forward.raster)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.canvas import Canvas
from callibench.contact import decode_contour, encode_contour
from callibench.forward.raster import (
    RasterSettings,
    boundary_weights,
    decode_contour_torch,
    image_loss,
    polygon_sdf,
    render_contours,
    render_states,
)

torch.set_num_threads(1)


def _star(cx: float, cy: float, r: float, n: int = 128, k: int = 5, amp: float = 0.3, phase: float = 0.0) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = r * (1 + amp * np.cos(k * a + phase))
    return np.stack([cx + rr * np.cos(a), cy + rr * np.sin(a)], axis=-1)


def test_torch_decode_matches_numpy_decode():
    rng = np.random.default_rng(0)
    mu, sigma, F = rng.normal(size=(3, 2)) * 5, rng.uniform(0.5, 2, 3), rng.normal(size=(3, 64)) * 0.2
    ref = decode_contour(mu, sigma, F)
    got = decode_contour_torch(torch.tensor(mu), torch.tensor(sigma), torch.tensor(F)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-10)
    # And a round trip through the numpy encoder.
    star = _star(10, 20, 3)
    m, s, f = encode_contour(star)
    back = decode_contour_torch(torch.tensor(m), torch.tensor(s), torch.tensor(f)).numpy()
    np.testing.assert_allclose(back, decode_contour(m, s, f), atol=1e-10)


def test_polygon_sdf_square():
    sq = torch.tensor([[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]], dtype=torch.float64)
    qx = torch.tensor([[1.0, 1.5, 3.0, -1.0, 3.0]], dtype=torch.float64)
    qy = torch.tensor([[1.0, 1.0, 1.0, 1.0, 3.0]], dtype=torch.float64)
    d = polygon_sdf(sq, qx, qy)[0].numpy()
    np.testing.assert_allclose(d, [1.0, 0.5, -1.0, -1.0, -np.sqrt(2.0)], atol=1e-9)
    # Orientation does not matter (even-odd sign, unsigned distance).
    d2 = polygon_sdf(sq.flip(1), qx, qy)[0].numpy()
    np.testing.assert_allclose(d2, d, atol=1e-9)


def _sdf_full_min(poly: torch.Tensor, qx: torch.Tensor, qy: torch.Tensor) -> torch.Tensor:
    """Unsigned distance differentiated through the min over all segments (the reference)."""
    ax, ay = poly[..., 0][:, None, :], poly[..., 1][:, None, :]
    bx, by = torch.roll(ax, -1, dims=-1), torch.roll(ay, -1, dims=-1)
    ex, ey = bx - ax, by - ay
    wx, wy = qx[..., None] - ax, qy[..., None] - ay
    t = ((wx * ex + wy * ey) / (ex * ex + ey * ey)).clamp(0.0, 1.0)
    return torch.sqrt(((wx - t * ex) ** 2 + (wy - t * ey) ** 2).amin(dim=-1))


def test_polygon_sdf_nearest_segment_gradient_equals_full_min():
    rng = np.random.default_rng(7)
    poly = torch.tensor(_star(5.0, 5.0, 2.0, n=24, amp=0.3)[None], requires_grad=True)
    q = torch.tensor(rng.uniform(1.0, 9.0, (2, 1, 50)), requires_grad=True)
    ours = polygon_sdf(poly, q[0], q[1])
    ref = _sdf_full_min(poly, q[0], q[1])
    np.testing.assert_allclose(ours.abs().detach().numpy(), ref.detach().numpy(), atol=1e-12)
    w = torch.tensor(rng.normal(size=(1, 50)))
    g_ours = torch.autograd.grad((ours.abs() * w).sum(), (poly, q))
    g_ref = torch.autograd.grad((ref * w).sum(), (poly, q))
    for a, b in zip(g_ours, g_ref):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-10)


def test_contour_stride_uses_every_kth_point():
    cv = Canvas(20.0, 32)
    poly = torch.tensor(_star(10.0, 10.0, 4.0, n=128, amp=0.0))[None, None]
    gate = torch.ones(1, 1, dtype=torch.float64)
    full = render_contours(poly, gate, cv)
    half = render_contours(poly, gate, cv, RasterSettings(contour_stride=2))
    assert float((full - half).abs().max()) < 0.05  # a circle: 64 chords are within 0.005 r of it
    with pytest.raises(ValueError, match="contour_stride"):
        render_contours(poly, gate, cv, RasterSettings(contour_stride=3))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_opencv_rasterisation(seed):
    from callibench.sim import polygon_coverage

    cv = Canvas(20.0, 64)
    rng = np.random.default_rng(seed)
    poly = _star(rng.uniform(6, 14), rng.uniform(6, 14), rng.uniform(2, 4), amp=0.35, phase=rng.uniform(0, 6))
    ours = render_contours(torch.tensor(poly)[None, None], torch.ones(1, 1, dtype=torch.float64), cv,
                           RasterSettings(eps_mm=0.01)).numpy()[0]
    r0, c0, al = polygon_coverage(poly, cv, supersample=8)
    ref = np.zeros(cv.shape)
    ref[r0 : r0 + al.shape[0], c0 : c0 + al.shape[1]] = al
    a, b = ours >= 0.5, ref >= 0.5
    assert (a & b).sum() / (a | b).sum() > 0.97


def test_chunked_equals_unchunked():
    cv = Canvas(16.0, 32)
    rng = np.random.default_rng(3)
    polys = np.stack([[_star(rng.uniform(4, 12), rng.uniform(4, 12), rng.uniform(0.8, 2.5), n=32, phase=rng.uniform(0, 6))
                       for _ in range(6)] for _ in range(2)])
    gate = torch.tensor(rng.uniform(0.2, 1.0, (2, 6)))
    con = torch.tensor(polys)
    # The torch backend's chunking (the native backend has no chunks; it is compared in test_forward_raster_native).
    full = render_contours(con, gate, cv, RasterSettings(full_canvas=True, backend="torch"))
    chunked = render_contours(con, gate, cv, RasterSettings(chunk_elems=3000, backend="torch"))
    np.testing.assert_allclose(chunked.numpy(), full.numpy(), atol=2e-5)
    # NaN contours (off-contact frames) are skipped.
    con2 = con.clone()
    con2[0, 2] = float("nan")
    g2 = gate.clone()
    g2[0, 2] = 0.0
    np.testing.assert_allclose(render_contours(con2, gate, cv).numpy(), render_contours(con, g2, cv).numpy(), atol=1e-6)


def test_gradcheck_rasterizer_and_loss():
    cv = Canvas(6.0, 10)
    poly = torch.tensor(np.stack([_star(3.0, 3.1, 1.3, n=7, amp=0.2), _star(2.6, 3.4, 1.0, n=7, amp=0.1, phase=1.0)])[None],
                        dtype=torch.float64, requires_grad=True)
    gate = torch.tensor([[0.7, 0.9]], dtype=torch.float64, requires_grad=True)
    for backend in ("torch", "auto"):
        st = RasterSettings(eps_mm=0.4, checkpoint=False, backend=backend)
        assert torch.autograd.gradcheck(lambda p, g: render_contours(p, g, cv, st), (poly, gate), atol=1e-6)
    st_ck = RasterSettings(eps_mm=0.4, checkpoint=True, chunk_elems=200, backend="torch")
    assert torch.autograd.gradcheck(lambda p, g: render_contours(p, g, cv, st_ck), (poly, gate), atol=1e-6)
    target = torch.zeros(1, 10, 10, dtype=torch.float64)
    target[0, 3:7, 2:8] = 1.0
    w = torch.from_numpy(boundary_weights(target.numpy())).double()
    pred = torch.rand(1, 10, 10, dtype=torch.float64).mul(0.8).add(0.1).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: image_loss(p, target, w)["loss"], (pred,))


def test_render_states_gradients_reach_states():
    cv = Canvas(20.0, 32)
    mu, sigma, F = encode_contour(_star(10, 10, 3))
    c = torch.tensor([[0.9]], requires_grad=True)
    m = torch.tensor(mu[None, None], requires_grad=True)
    s = torch.tensor([[float(sigma)]], requires_grad=True)
    f = torch.tensor(F[None, None], requires_grad=True)
    ink = render_states(c, m, s, f, cv)
    target = torch.zeros_like(ink)
    target[:, 10:20, 10:20] = 1
    image_loss(ink, target)["loss"].backward()
    for t in (c, m, s, f):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_boundary_weights_and_loss_values():
    t = np.zeros((8, 8), np.float32)
    t[2:6, 2:6] = 1
    w = boundary_weights(t, d0_px=3.0)
    assert w[2, 2] == pytest.approx(np.exp(-0.5 / 3.0))
    assert w[1, 3] == pytest.approx(np.exp(-0.5 / 3.0))
    assert w[4, 4] < w[3, 3] or w[4, 4] == pytest.approx(w[3, 3])
    assert not boundary_weights(np.zeros((4, 4))).any()
    tt = torch.from_numpy(t)[None]
    perfect = image_loss(tt.clone(), tt)
    assert float(perfect["dice"]) == pytest.approx(0.0, abs=1e-6)
    assert float(perfect["l1"]) == 0.0
    worse = image_loss(1 - tt, tt)
    assert float(worse["loss"]) > float(perfect["loss"])


def test_boundary_weights_equal_scipys_exact_distance_transform():
    # The weights use OpenCV's exact EDT; scipy's is the independent reference (same distances).
    from scipy import ndimage

    rng = np.random.default_rng(3)
    imgs = ndimage.gaussian_filter(rng.random((3, 96, 80)), (0, 5, 5))
    imgs = (imgs > np.median(imgs)).astype(np.float32)
    imgs[2] = 0
    imgs[2, 40:43, 7:60] = 1  # a thin bar
    got = boundary_weights(imgs, d0_px=3.0)
    for t, w in zip(imgs, got):
        ink = t >= 0.5
        d = np.where(ink, ndimage.distance_transform_edt(ink), ndimage.distance_transform_edt(~ink)) - 0.5
        np.testing.assert_allclose(w, np.exp(-d / 3.0), rtol=0, atol=1e-6)


def test_matches_simulator_ink():
    from callibench.sim import BrushParams, frame_exposure, simulate
    from callibench.data.demo import demo_sample

    cv = Canvas(80.0, 256)
    prm = BrushParams()
    traj = demo_sample("一", "demo-a", cv).trajectory
    res = simulate(traj, prm, cv, 0)
    st = res.contact
    assert st.c.sum() > 10
    # The simulator's own footprint polygons through the soft rasterizer ...
    ex = torch.tensor(frame_exposure(traj.t))[None]  # the simulator weights its ink by exposure too
    raw = render_contours(torch.tensor(res.contours)[None], torch.tensor(st.c)[None], cv, exposure=ex).numpy()[0]
    # ... and its contact states (32-frequency Fourier contours) through the torch decode.
    dec = render_states(torch.tensor(st.c)[None], torch.tensor(st.mu)[None], torch.tensor(st.sigma)[None],
                        torch.tensor(st.F)[None], cv, exposure=ex).numpy()[0]
    b = res.ink >= 0.5
    # Measured 0.99 for both on demo characters; the floor leaves room for simulator changes.
    for ink, floor in ((raw, 0.97), (dec, 0.97)):
        a = ink >= 0.5
        assert (a & b).sum() / (a | b).sum() > floor
