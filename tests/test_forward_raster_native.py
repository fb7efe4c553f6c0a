"""The native window kernel of the renderer (callibench.forward.raster_native) against the torch
renderer it replaces by default, the unwindowed full-canvas reference, finite differences, and the
training-resolution helpers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.canvas import DEFAULT_CANVAS, Canvas
from callibench.contact import F_DIM
from callibench.forward import raster_native
from callibench.forward.raster import (
    RasterSettings,
    boundary_weights,
    downsample_coverage,
    image_loss,
    render_contours,
    render_states,
    training_canvas,
)

pytestmark = pytest.mark.skipif(not raster_native.available(),
                                reason=f"native raster kernel unavailable: {raster_native.unavailable_reason()}")
torch.set_num_threads(1)
NATIVE, TORCH = RasterSettings(backend="native"), RasterSettings(backend="torch")


def _states(B=3, T=60, seed=0, dtype=torch.float32):
    """Surrogate-like contact states: a footprint of RMS radius 1-2.5 mm walking across the cell,
    smooth random shapes (decaying Fourier coefficients), gates from off to fully on."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    start = torch.rand(B, 1, 2, generator=g, dtype=torch.float64) * 40 + 20
    step = (torch.rand(B, 1, 2, generator=g, dtype=torch.float64) - 0.5) * 30
    mu = start + step * t[None, :, None]
    sigma = 1.0 + 1.5 * torch.rand(B, T, generator=g, dtype=torch.float64)
    F = torch.randn(B, T, F_DIM, generator=g, dtype=torch.float64)
    k = torch.cat([torch.arange(1, 17), torch.arange(1, 17)]).repeat(2).to(torch.float64)
    F = F * 0.08 / k**1.5
    F[..., 0] = 0.8  # Re c_+1: a unit-ish circle before the other harmonics
    c = torch.rand(B, T, generator=g, dtype=torch.float64)
    return [x.to(dtype) for x in (c, mu, sigma, F)]


def test_native_matches_the_torch_renderer_at_256px():
    st = _states(B=3, T=80)
    a = render_states(*st, DEFAULT_CANVAS, TORCH)
    b = render_states(*st, DEFAULT_CANVAS, NATIVE)
    assert float(a.max()) > 0.9  # real ink
    assert float((a - b).abs().max()) <= 1e-4


def test_native_matches_the_unwindowed_reference():
    cv = Canvas(80.0, 64)  # every frame on the whole canvas: the slow reference, on a small grid
    st = _states(B=2, T=40, seed=6)
    full = render_states(*st, cv, RasterSettings(backend="torch", full_canvas=True))
    assert float((full - render_states(*st, cv, NATIVE)).abs().max()) <= 1e-4


def test_native_gradients_equal_the_torch_renderer_in_float64():
    st = [x.requires_grad_() for x in _states(B=2, T=30, seed=1, dtype=torch.float64)]
    tgt = (render_states(*st, DEFAULT_CANVAS, TORCH).detach() > 0.5).double().roll(2, dims=-1)
    grads = {}
    # One frame per chunk: the torch renderer then evaluates each frame on exactly its own window, as
    # the kernel does (with larger chunks it also adds the chunk's padding pixels, below the margin bound).
    one_frame = RasterSettings(backend="torch", chunk_elems=1)
    # By default (no clamp) the kernel computes the torch renderer's function exactly (its per-pixel
    # segment pruning is exact); a clamp of the distance at 16 eps moves it by < sigmoid(-16).
    clamped = RasterSettings(backend="native", sdf_clamp=16.0)
    for name, s in (("torch", one_frame), ("native", NATIVE), ("clamped", clamped)):
        loss = image_loss(render_states(*st, DEFAULT_CANVAS, s), tgt)["loss"]
        grads[name] = torch.autograd.grad(loss, st)
    for ga, gb, gc in zip(grads["torch"], grads["native"], grads["clamped"]):
        scale = float(ga.abs().max())
        assert scale > 0
        assert float((ga - gb).abs().max()) <= 1e-10 * scale
        assert float((ga - gc).abs().max()) <= 1e-4 * scale


def test_native_gradcheck_with_exposure():
    cv = Canvas(8.0, 16)
    ang = torch.linspace(0, 2 * np.pi, 25, dtype=torch.float64)[:-1]
    r = 1.5 + 0.3 * torch.sin(3 * ang)
    base = torch.stack([r * torch.cos(ang), r * torch.sin(ang)], -1)
    shift = torch.tensor([[4.0, 4.0], [4.6, 3.9], [3.5, 4.4]], dtype=torch.float64)
    poly = (base[None, None] + shift[None, :, None, :]).requires_grad_()
    gate = torch.tensor([[0.9, 0.7, 0.5]], dtype=torch.float64, requires_grad=True)
    ex = torch.tensor([[1.0, 0.5, 1.5]], dtype=torch.float64, requires_grad=True)
    st = RasterSettings(eps_mm=0.4, backend="native")
    assert torch.autograd.gradcheck(lambda p, g, e: render_contours(p, g, cv, st, exposure=e), (poly, gate, ex), atol=1e-6)


def test_backward_touches_only_the_footprint_window():
    cv = Canvas(40.0, 128)
    c, mu, sigma, F = _states(B=1, T=1, seed=2, dtype=torch.float64)
    c[:] = 1.0
    mu[:] = torch.tensor([10.0, 30.0], dtype=torch.float64)
    mu.requires_grad_()
    ink = render_states(c, mu, sigma, F, cv, NATIVE)
    # A loss on pixels far from the footprint (the right half of the cell) has no gradient to it.
    far = ink[..., 64:].sum()
    assert float(ink.detach()[..., 64:].max()) == 0.0
    (g,) = torch.autograd.grad(far, mu, allow_unused=True)
    assert g is None or float(g.abs().max()) == 0.0


def test_thread_count_does_not_change_the_bits():
    st = _states(B=2, T=40, seed=3)
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        a = render_states(*st, DEFAULT_CANVAS, NATIVE)
        torch.set_num_threads(2)
        b = render_states(*st, DEFAULT_CANVAS, NATIVE)
    finally:
        torch.set_num_threads(old)
    assert torch.equal(a, b)


def test_per_item_and_per_frame_kernel_paths_give_the_same_bits():
    # The forward kernel runs over batch items (logs straight into each canvas) with 1 thread or
    # B >= 4 threads, else over frames (a logs buffer summed afterwards): B = 8 takes the first path
    # with 1 and 2 threads and the second with 3. Ink and gradients (the backward reads `total`) agree.
    st = _states(B=8, T=30, seed=5)
    old = torch.get_num_threads()
    outs = []
    try:
        for nt in (1, 2, 3):
            torch.set_num_threads(nt)
            with torch.no_grad():
                plain = render_states(*st, DEFAULT_CANVAS, NATIVE)
            mu = st[1].clone().requires_grad_()
            ink = render_states(st[0], mu, st[2], st[3], DEFAULT_CANVAS, NATIVE)
            (g,) = torch.autograd.grad((ink * ink).sum(), mu)
            outs.append((plain, ink.detach(), g))
    finally:
        torch.set_num_threads(old)
    assert float(outs[0][0].max()) > 0.5  # some ink
    for plain, ink, g in outs:
        assert torch.equal(plain, outs[0][0]) and torch.equal(ink, outs[0][0]) and torch.equal(g, outs[0][2])


def test_training_resolution_helpers():
    cv = training_canvas(DEFAULT_CANVAS, 128)
    assert cv.px == 128 and cv.size_mm == DEFAULT_CANVAS.size_mm
    with pytest.raises(ValueError, match="must divide"):
        training_canvas(DEFAULT_CANVAS, 100)
    img = torch.rand(2, 256, 256)
    ref = img.numpy().reshape(2, 128, 2, 128, 2).mean(axis=(2, 4))
    np.testing.assert_allclose(downsample_coverage(img, 128).numpy(), ref, atol=1e-6)
    assert downsample_coverage(img, 256) is img
    # Rendering at 128 px is close to the 256 px ink block-averaged (same mm geometry, coarser pixels).
    st = _states(B=2, T=60, seed=4)
    hi = downsample_coverage(render_states(*st, DEFAULT_CANVAS, NATIVE), 128)
    lo = render_states(*st, cv, NATIVE)
    assert float((hi - lo).abs().mean()) < 0.01


def test_backend_errors_are_named():
    st = _states(B=1, T=5, seed=5)
    with pytest.raises(ValueError, match="backend"):
        render_states(*st, DEFAULT_CANVAS, RasterSettings(backend="cuda-please"))
    with pytest.raises(RuntimeError, match="float32/float64"):
        render_states(*[x.to(torch.bfloat16) for x in st], DEFAULT_CANVAS, NATIVE)


def test_mixed_dtypes_are_promoted_as_the_torch_renderer_does():
    c, mu, sigma, F = _states(B=1, T=20, seed=7)
    a = render_states(c, mu.double(), sigma, F.double(), DEFAULT_CANVAS, TORCH)
    b = render_states(c, mu.double(), sigma, F.double(), DEFAULT_CANVAS, NATIVE)
    # (the torch renderer adds its chunk padding pixels, below the margin bound: hence 1e-4, not rounding)
    assert b.dtype == torch.float64 and float(b.max()) > 0.5 and float((a - b).abs().max()) <= 1e-4


def test_pruned_search_finds_the_nearest_segment_of_every_pixel():
    # Shapes where the previous pixel's nearest segment is a poor guess (spikes, a thin concave
    # comb, duplicate and zero-length segments): unclamped, the kernel equals the torch renderer to
    # rounding on every pixel, so no pixel's minimiser was pruned away.
    cv = Canvas(20.0, 96)
    ang = torch.linspace(0, 2 * np.pi, 129, dtype=torch.float64)[:-1]
    r = 3.0 + 2.5 * torch.sin(9 * ang).clamp(min=0) ** 8  # spikes
    star = torch.stack([r * torch.cos(ang), r * torch.sin(ang)], -1) + 10.0
    comb = star.clone()
    comb[::4] = comb[::4] * 0.2 + 8.0  # teeth pulled in: a concave comb
    flat = star.clone()
    flat[40:60] = flat[40:41]  # zero-length segments
    poly = torch.stack([star, comb, flat])[None]
    gate = torch.tensor([[1.0, 0.8, 0.6]], dtype=torch.float64)
    unclamped = RasterSettings(backend="native", sdf_clamp=None, eps_mm=0.1)
    one_frame = RasterSettings(backend="torch", chunk_elems=1, eps_mm=0.1)
    a = render_contours(poly, gate, cv, one_frame)
    b = render_contours(poly, gate, cv, unclamped)
    assert float(a.max()) > 0.9
    assert float((a - b).abs().max()) <= 1e-12


def test_clamped_distance_gradcheck():
    # The clamp min(d, cap) is part of the function: its gradient (zero beyond the cap) checks out.
    cv = Canvas(8.0, 16)
    ang = torch.linspace(0, 2 * np.pi, 25, dtype=torch.float64)[:-1]
    base = torch.stack([2.0 * torch.cos(ang), 1.2 * torch.sin(ang)], -1) + 4.0
    poly = base[None, None].clone().requires_grad_()
    gate = torch.tensor([[0.9]], dtype=torch.float64, requires_grad=True)
    st = RasterSettings(eps_mm=0.4, backend="native", sdf_clamp=2.0)  # cap 0.8 mm: many pixels clamped
    assert torch.autograd.gradcheck(lambda p, g: render_contours(p, g, cv, st), (poly, gate), atol=1e-6)
    with pytest.raises(ValueError, match="sdf_clamp"):
        render_contours(poly, gate, cv, RasterSettings(backend="native", sdf_clamp=0.0))


def _loss_case(dtype):
    """Predictions with clamped pixels (0 and 1), pixels equal to the target, and an image whose
    target has no boundary (all paper: its boundary term is left out of the mean)."""
    g = torch.Generator().manual_seed(8)
    pred = torch.rand(3, 24, 20, generator=g, dtype=torch.float64)
    tgt = (torch.rand(3, 24, 20, generator=g, dtype=torch.float64) > 0.6).double()
    tgt[2] = 0.0
    pred[0, :3] = 0.0
    pred[1, :2] = 1.0
    pred[0, 5, :4] = tgt[0, 5, :4]
    w = torch.from_numpy(boundary_weights(tgt.numpy())).double()
    return pred.to(dtype), tgt.to(dtype), w.to(dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_native_image_loss_equals_the_torch_expression(dtype):
    pred, tgt, w = _loss_case(dtype)
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    out = {}
    for backend in ("auto", "torch"):
        p = pred.clone().requires_grad_()
        terms = image_loss(p, tgt, w, lambda_bd=0.7, backend=backend)
        # A weighted sum of every term, so that each one's gradient is checked.
        (terms["loss"] + 0.3 * terms["bce"] - 0.2 * terms["dice"] + 0.5 * terms["l1"] + 1.5 * terms["bd"]).backward()
        out[backend] = ({k: float(v.detach()) for k, v in terms.items()}, p.grad)
    (va, ga), (vt, gt) = out["auto"], out["torch"]
    for k in vt:
        assert va[k] == pytest.approx(vt[k], rel=tol, abs=tol), k
    assert float((ga - gt).abs().max()) <= tol * float(gt.abs().max())


def test_native_image_loss_gradcheck():
    pred, tgt, w = _loss_case(torch.float64)
    pred = pred[:, :6, :5].clamp(0.05, 0.95).clone().requires_grad_()  # off the clamp's kinks
    tgt, w = tgt[:, :6, :5], w[:, :6, :5]
    assert torch.autograd.gradcheck(lambda p: torch.stack(list(image_loss(p, tgt, w).values())), (pred,))


def test_states_path_gradcheck_with_exposure_and_stride():
    # render_states on the native path decodes the contours in the kernel: its gradient to (c, mu, sigma,
    # F, exposure) checks out against finite differences, with a contour stride and a non-finite frame.
    cv = Canvas(12.0, 20)
    c, mu, sigma, F = _states(B=1, T=4, seed=9, dtype=torch.float64)
    mu = (mu - mu.mean(dim=1, keepdim=True)) * 0.1 + 6.0  # inside the small cell
    c = torch.tensor([[0.9, 0.7, 0.6, 0.8]], dtype=torch.float64)
    F = F.clone()
    F[0, 3, 5] = float("nan")  # this frame is skipped
    ex = torch.tensor([[1.0, 0.5, 1.5, 1.0]], dtype=torch.float64)
    for stride in (1, 2):
        st = RasterSettings(eps_mm=0.5, backend="native", contour_stride=stride)
        ref = render_states(c, mu, sigma, F, cv, RasterSettings(eps_mm=0.5, backend="torch", chunk_elems=1,
                                                                contour_stride=stride), exposure=ex)
        got = render_states(c, mu, sigma, F, cv, st, exposure=ex)
        assert float(ref.max()) > 0.5 and float((ref - got).abs().max()) <= 1e-12
        args = [x.clone().requires_grad_() for x in (c, mu, sigma, F[..., :3], ex)]
        rest = F[..., 3:]

        def fn(c_, mu_, s_, f3, e_):
            return render_states(c_, mu_, s_, torch.cat([f3, rest], -1), cv, st, exposure=e_)

        assert torch.autograd.gradcheck(fn, args, atol=1e-6)
