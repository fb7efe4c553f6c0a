"""Native CPU backend of the soft rasterizer: each footprint evaluated only on its own window.

:func:`render_windows` turns the polygons of all B x T frames into the (B, H, W) ink of eq. (5) in
three kernel calls (``raster_kernel.cpp``, compiled on first use by :mod:`callibench.forward.native`):

* layout: per frame, skipped (gate below ``gate_min`` or a non-finite vertex) or its window, the
  polygon's bounding box widened by the soft-edge margin and clamped to the canvas, the same
  windows as the torch renderer's;
* forward: for every window pixel of every kept frame, log(1 - g alpha(pi)) (times the frame's
  exposure), summed into each batch item's log-transmittance canvas in frame order and turned into
  ink = 1 - exp(total); with one thread or batch items enough for the threads, per batch item
  straight into its canvas, else per frame into one flat buffer (frame f's from ``off[f]``) summed
  afterwards (the same sums, the same bits);
* backward: from d loss / d ink to the polygons, gates and exposures, over those window pixels only.

:func:`image_loss_terms` computes the image loss of eq. (6) and its gradient in two passes per image
(per-image sums in double, then the per-pixel gradient from them).

The per-pixel work (nearest of the 128 segments, crossing parity, sigmoid, log) and its backward
(through the nearest segment only: the gradient of a minimum is the gradient of its minimiser, as
in :func:`callibench.forward.raster.polygon_sdf`) run in C. The forward pass keeps, per window
pixel, the nearest segment (signed by inside / outside), alpha and the distance, so the backward
pass recomputes no search and no transcendental function. The per-pixel passes run in parallel over
frames and the canvas sums over batch items (as many threads as ``torch.get_num_threads()``), with
the same bits for any thread count. Where no compiler is found, :func:`available` is False and the
renderer uses its torch implementation.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from . import native

__all__ = ["available", "unavailable_reason", "render_windows", "render_states_windows", "image_loss_terms", "library_path"]

_configured = False


def _get() -> ctypes.CDLL | None:
    global _configured
    lib = native.load("raster")
    if lib is not None and not _configured:
        p, i64, dbl, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_int
        for s in ("f32", "f64"):
            getattr(lib, f"cb_raster_layout_{s}").argtypes = [p, p, i64, i64, dbl, dbl, i32, i64, i64, p, p, p, p, i32]
            frame = [p, p, p, p, p, p, p, p, p, i64, i64, dbl, dbl, dbl, i64, i64, i64, i64]
            getattr(lib, f"cb_raster_forward_{s}").argtypes = frame + [p, p, p, p, p, p, i32]
            getattr(lib, f"cb_raster_backward_{s}").argtypes = frame + [p, p, p, p, p, p, p, p, p, i32, i32]
            getattr(lib, f"cb_raster_decode_layout_{s}").argtypes = [p, p, p, p, p, i64, i64, i64, dbl, dbl, dbl, dbl, i32,
                                                                     i64, i64, p, p, p, p, p, i32]
            getattr(lib, f"cb_raster_decode_backward_{s}").argtypes = [p, p, p, p, i64, i64, i64, dbl, p, p, p, p, i32]
            getattr(lib, f"cb_image_loss_sums_{s}").argtypes = [p, p, p, i64, i64, dbl, p, i32]
            getattr(lib, f"cb_image_loss_grad_{s}").argtypes = [p, p, p, i64, i64, dbl, dbl, p, p, p, dbl, p, i32]
        _configured = True
    return lib


def available() -> bool:
    """True when the kernel is compiled (or compiles now) and loads."""
    return _get() is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False (None when it is True)."""
    _get()
    return native.reason("raster")


def library_path() -> Path:
    """Where the compiled kernel is cached (see :mod:`callibench.forward.native`)."""
    return native.library_path("raster")


def _ptr(t: torch.Tensor) -> int:
    return t.data_ptr()


def _suffix(dt: torch.dtype) -> str:
    return "f32" if dt == torch.float32 else "f64"


def _compact(r0: torch.Tensor, c0: torch.Tensor, hh: torch.Tensor, ww: torch.Tensor) -> tuple:
    """The kept frames (non-empty windows) of a layout: (fid, r0, c0, hh, ww, off, S)."""
    sizes = hh * ww
    fid = torch.nonzero(sizes).flatten()
    r0, c0, hh, ww, sizes = r0[fid], c0[fid], hh[fid], ww[fid], sizes[fid]
    off = torch.zeros(len(fid), dtype=torch.int64)
    if len(fid) > 1:
        torch.cumsum(sizes[:-1], 0, out=off[1:])
    return fid, r0, c0, hh, ww, off, int(sizes.sum())


def _ink_forward(poly, gate, ex, lay, dims, consts, keep):
    """The forward kernel: (ink, what its backward needs)."""
    fid, r0, c0, hh, ww, off, S = lay
    Tn, B, H, W = dims
    inv_eps, max_cover, cap = consts
    n, P = len(fid), poly.shape[1]
    nthreads = torch.get_num_threads()
    # With batch items enough to share among the threads, the kernel runs over batch items and adds each
    # frame's logs straight into its canvas (no (S,) logs buffer); else over frames into `logs`, summed
    # afterwards. The same sums in the same order, so the same bits either way.
    per_item = nthreads == 1 or B >= 4 * nthreads
    logs = None if per_item else torch.empty(S, dtype=poly.dtype)
    # What the backward pass needs, kept only where one can follow (else the kernel skips the stores;
    # per item, it sums into a scratch canvas instead of `total`).
    Sk = S if keep else 0
    nearest = torch.empty(Sk, dtype=torch.int32)
    alpha = torch.empty(Sk, dtype=poly.dtype)
    dist = torch.empty(Sk, dtype=poly.dtype)
    if per_item:  # (the kernel zeroes each item's canvas)
        total = torch.empty((B, H, W) if keep else (0,), dtype=poly.dtype)
    else:
        total = torch.zeros(B, H, W, dtype=poly.dtype)
    ink = torch.empty(B, H, W, dtype=poly.dtype)
    getattr(_get(), f"cb_raster_forward_{_suffix(poly.dtype)}")(
        _ptr(poly), _ptr(gate), _ptr(ex), _ptr(fid), _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), _ptr(off), n, P,
        inv_eps, max_cover, cap, Tn, B, H, W, None if logs is None else _ptr(logs), _ptr(nearest) if keep else None,
        _ptr(alpha) if keep else None, _ptr(dist) if keep else None, _ptr(total) if total.numel() else None,
        _ptr(ink), nthreads)
    return ink, (fid, r0, c0, hh, ww, off, nearest, alpha, dist, total)


def _ink_backward(poly, gate, ex, saved, dims, consts, grad_ink, need_ex, gp):
    """The backward kernel into ``gp`` (the kept frames' rows are overwritten): (gp, d gate, d ex)."""
    fid, r0, c0, hh, ww, off, nearest, alpha, dist, total = saved
    Tn, B, H, W = dims
    inv_eps, max_cover, cap = consts
    grad_ink = grad_ink.contiguous().to(poly.dtype)
    gtotal = torch.empty_like(total)
    gg = torch.zeros_like(gate)
    ge = torch.zeros_like(ex)
    getattr(_get(), f"cb_raster_backward_{_suffix(poly.dtype)}")(
        _ptr(poly), _ptr(gate), _ptr(ex), _ptr(fid), _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), _ptr(off), len(fid),
        poly.shape[1], inv_eps, max_cover, cap, Tn, B, H, W, _ptr(nearest), _ptr(alpha), _ptr(dist), _ptr(total),
        _ptr(grad_ink), _ptr(gtotal), _ptr(gp), _ptr(gg), _ptr(ge), int(need_ex), torch.get_num_threads())
    return gp, gg, ge


class _WindowInk(torch.autograd.Function):
    """(poly, gate, ex) -> (B, H, W) ink, with the window layout passed as constants."""

    @staticmethod
    def forward(ctx, poly, gate, ex, lay, dims, consts, keep):  # type: ignore[override]
        ink, saved = _ink_forward(poly, gate, ex, lay, dims, consts, keep)
        ctx.save_for_backward(poly, gate, ex, *saved)
        ctx.dims, ctx.consts = dims, consts
        return ink

    @staticmethod
    def backward(ctx, grad_ink):  # type: ignore[override]
        poly, gate, ex, *saved = ctx.saved_tensors
        need_ex = bool(ctx.needs_input_grad[2])
        gp, gg, ge = _ink_backward(poly, gate, ex, saved, ctx.dims, ctx.consts, grad_ink, need_ex,
                                   torch.zeros_like(poly))
        return gp, gg, ge if need_ex else None, None, None, None, None


class _StatesInk(torch.autograd.Function):
    """(mu, sigma, F, gate, ex) -> (B, H, W) ink: the contours decoded in the kernel (no polygon tensor in
    the graph), then as :class:`_WindowInk`."""

    @staticmethod
    def forward(ctx, mu, sigma, F, gate, ex, M, geo, dims, consts, keep):  # type: ignore[override]
        s, size, margin, gate_min, full = geo
        Tn, B, H, W = dims
        n, K, P = F.shape[0], F.shape[1], M.shape[1] // 2
        poly = torch.empty(n, P, 2, dtype=F.dtype)
        r0, c0, hh, ww = (torch.empty(n, dtype=torch.int64) for _ in range(4))
        getattr(_get(), f"cb_raster_decode_layout_{_suffix(F.dtype)}")(
            _ptr(mu), _ptr(sigma), _ptr(F), _ptr(M), _ptr(gate), n, P, K, s, size, margin, gate_min, int(full), H, W,
            _ptr(poly), _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), torch.get_num_threads())
        lay = _compact(r0, c0, hh, ww)
        ink, saved = _ink_forward(poly, gate, ex, lay, dims, consts, keep)
        ctx.save_for_backward(sigma, F, M, poly, gate, ex, *saved)
        ctx.s, ctx.dims, ctx.consts = s, dims, consts
        return ink

    @staticmethod
    def backward(ctx, grad_ink):  # type: ignore[override]
        sigma, F, M, poly, gate, ex, *saved = ctx.saved_tensors
        need_ex = bool(ctx.needs_input_grad[4])
        # Rows of frames that were not kept stay unwritten: decode_backward reads the kept ones only.
        gp, gg, ge = _ink_backward(poly, gate, ex, saved, ctx.dims, ctx.consts, grad_ink, need_ex,
                                   torch.empty_like(poly))
        fid = saved[0]
        n, K, P = F.shape[0], F.shape[1], M.shape[1] // 2
        gmu = torch.zeros(n, 2, dtype=F.dtype)
        gsigma = torch.zeros(n, dtype=F.dtype)
        gF = torch.zeros(n, K, dtype=F.dtype)
        Mt = M.t().contiguous()
        getattr(_get(), f"cb_raster_decode_backward_{_suffix(F.dtype)}")(
            _ptr(sigma), _ptr(F), _ptr(Mt), _ptr(fid), len(fid), P, K, float(ctx.s), _ptr(gp), _ptr(gmu),
            _ptr(gsigma), _ptr(gF), torch.get_num_threads())
        return gmu, gsigma, gF, gg, ge if need_ex else None, None, None, None, None, None


def render_states_windows(
    mu: torch.Tensor, sigma: torch.Tensor, F: torch.Tensor, gate: torch.Tensor, exposure: torch.Tensor | None,
    M: torch.Tensor, B: int, T: int, H: int, W: int, *, px_per_mm: float, size_mm: float, margin_px: float,
    gate_min: float, full_canvas: bool, inv_eps: float, max_cover: float, cap: float = float("inf"),
) -> torch.Tensor:
    """:func:`render_windows` of the contours of contact states, decoded in the kernel.

    Args:
        mu: (B T, 2) centroids, mm. sigma: (B T,) RMS radii, mm. F: (B T, K) shape coefficients.
        gate, exposure, B, T, H, W: as :func:`render_windows`.
        M: (K, 2 P) the contour basis in pixel orientation (``raster._decode_px_matrix``): the polygon of
            frame f is (mu_x s, (size - mu_y) s) + sigma s (F[f] @ M) viewed as (P, 2), s = ``px_per_mm``.
        size_mm: the cell's side, mm. Other keywords: as :func:`render_windows`.

    Returns:
        (B, H, W) ink, differentiable w.r.t. ``mu``, ``sigma``, ``F``, ``gate`` and ``exposure``.
    """
    dt = F.dtype
    mu, sigma, F = (x.to(dt).contiguous() for x in (mu, sigma, F))
    M = M.to(dt).contiguous()
    gate = gate.to(dt).contiguous()
    ex = exposure.to(dt).contiguous() if exposure is not None else torch.ones(len(F), dtype=dt)
    keep = torch.is_grad_enabled() and any(x.requires_grad for x in (mu, sigma, F, gate, ex))
    geo = (float(px_per_mm), float(size_mm), float(margin_px), float(gate_min), bool(full_canvas))
    return _StatesInk.apply(mu, sigma, F, gate, ex, M, geo, (int(T), int(B), int(H), int(W)),
                            (float(inv_eps), float(max_cover), float(cap)), keep)


def render_windows(
    poly: torch.Tensor, gate: torch.Tensor, exposure: torch.Tensor | None, B: int, T: int, H: int, W: int, *,
    margin_px: float, gate_min: float, full_canvas: bool, inv_eps: float, max_cover: float,
    cap: float = float("inf"),
) -> torch.Tensor:
    """Ink of eq. (5) from the polygons of B x T frames, each evaluated on its own window.

    Args:
        poly: (B T, P, 2) polygons in continuous pixel coordinates (u, v), frame b T + t of batch
            item b (CPU, float32 or float64). gate: (B T,) gates. exposure: (B T,) >= 0 or None (= 1).
        B, T, H, W: batch, frames per item, canvas rows and columns.
        margin_px: window half-margin around each polygon's bounding box, px. gate_min: frames with
            a lower gate (or a non-finite vertex) are skipped. full_canvas: every kept frame on the
            whole canvas instead.
        inv_eps: 1 / eps in 1/px. max_cover: coverage clamp below 1. cap: the distance enters as
            min(d, cap) px (inf: unclamped).

    Returns:
        (B, H, W) coverage 1 - prod_t (1 - g alpha)^ex, differentiable w.r.t. ``poly``, ``gate``
        and ``exposure``.
    """
    dt = poly.dtype
    poly = poly.contiguous()
    gate = gate.to(dt).contiguous()  # one dtype for the kernel (e.g. float32 gates with float64 contours)
    ex = exposure.to(dt).contiguous() if exposure is not None else torch.ones(len(poly), dtype=dt)
    with torch.no_grad():
        n_all, P = poly.shape[0], poly.shape[1]
        r0, c0, hh, ww = (torch.empty(n_all, dtype=torch.int64) for _ in range(4))
        getattr(_get(), f"cb_raster_layout_{_suffix(dt)}")(
            _ptr(poly), _ptr(gate), n_all, P, float(margin_px), float(gate_min), int(full_canvas), int(H), int(W),
            _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), torch.get_num_threads())
        lay = _compact(r0, c0, hh, ww)
    keep = torch.is_grad_enabled() and (poly.requires_grad or gate.requires_grad or ex.requires_grad)
    return _WindowInk.apply(poly, gate, ex, lay, (int(T), int(B), int(H), int(W)),
                            (float(inv_eps), float(max_cover), float(cap)), keep)


class _ImageLoss(torch.autograd.Function):
    """(pred, target, weights) -> (loss, bce, dice, l1, bd) of eq. (6), in two kernel passes per image;
    differentiable w.r.t. ``pred`` only (all five outputs)."""

    @staticmethod
    def forward(ctx, pred, target, weights, lambda_bd, eps):  # type: ignore[override]
        lib = _get()
        B, N = pred.shape[0], pred[0].numel()
        sums = torch.empty(B, 7, dtype=torch.float64)
        getattr(lib, f"cb_image_loss_sums_{_suffix(pred.dtype)}")(
            _ptr(pred), _ptr(target), _ptr(weights), B, N, float(eps), _ptr(sums), torch.get_num_threads())
        s_bce, s_pt, s_p, s_t, s_abs, s_wbce, s_w = sums.unbind(1)
        n_tot = B * N
        S1 = s_p + s_t + 1.0
        has = s_w > 0
        n_has = int(has.sum())
        bce = s_bce.sum() / n_tot
        dice = (1.0 - (2.0 * s_pt + 1.0) / S1).mean()
        l1 = s_abs.sum() / n_tot
        bd = (s_wbce / s_w.clamp_min(1e-12))[has].mean() if n_has else s_bce.new_zeros(())
        loss = bce + dice + 0.25 * l1 + lambda_bd * bd
        ctx.save_for_backward(pred, target, weights)
        ctx.stats = (s_pt, S1, s_w, has, n_has, n_tot, float(lambda_bd), float(eps))
        return tuple(x.to(pred.dtype) for x in (loss, bce, dice, l1, bd))

    @staticmethod
    def backward(ctx, g_loss, g_bce, g_dice, g_l1, g_bd):  # type: ignore[override]
        pred, target, weights = ctx.saved_tensors
        s_pt, S1, s_w, has, n_has, n_tot, lam, eps = ctx.stats
        gl, gb, gd, g1, gw = (float(g) for g in (g_loss, g_bce, g_dice, g_l1, g_bd))
        B = pred.shape[0]
        cd = gl + gd
        k1 = (-2.0 * cd / (B * S1)).contiguous()
        k0 = (cd * (2.0 * s_pt + 1.0) / (B * S1 * S1)).contiguous()
        bw = ((lam * gl + gw) * has.double() / (s_w.clamp_min(1e-12) * max(n_has, 1))).contiguous()
        grad = torch.empty_like(pred)
        getattr(_get(), f"cb_image_loss_grad_{_suffix(pred.dtype)}")(
            _ptr(pred), _ptr(target), _ptr(weights), B, pred[0].numel(), eps, (gl + gb) / n_tot, _ptr(bw), _ptr(k1),
            _ptr(k0), (0.25 * gl + g1) / n_tot, _ptr(grad), torch.get_num_threads())
        return grad, None, None, None, None


def image_loss_terms(
    pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, lambda_bd: float, eps: float,
) -> tuple[torch.Tensor, ...]:
    """(loss, bce, dice, l1, bd) of :func:`callibench.forward.raster.image_loss` for (B, H, W) CPU
    float32/float64 ``pred`` (differentiable) and constant ``target`` and ``weights`` of its dtype."""
    pred = pred.contiguous()
    target = target.to(pred.dtype).contiguous()
    weights = weights.to(pred.dtype).contiguous()
    return _ImageLoss.apply(pred, target, weights, float(lambda_bd), float(eps))
