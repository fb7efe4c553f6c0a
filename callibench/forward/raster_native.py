"""Native CPU backend of the soft rasterizer: each footprint evaluated only on its own window.

:func:`window_logs_total` computes, for every kept frame f, log(1 - g_f alpha_f(pi)) (times the
frame's exposure) on the pixels of f's own window only (its bounding box widened by the soft-edge
margin, clamped to the canvas) and scatters them into the (B, H, W) log-transmittance. The window
pixels of all frames live in one flat buffer (frame f's from ``off[f]``), so nothing is computed
outside a footprint's window and the backward pass touches exactly those pixels.

The per-pixel work (nearest of the 128 segments, crossing parity, sigmoid, log) and its backward
(through the nearest segment only: the gradient of a minimum is the gradient of its minimiser, as
in :func:`callibench.forward.raster.polygon_sdf`) run in ``raster_kernel.cpp``, compiled on first
use by :mod:`callibench.forward.native`. The forward pass keeps, per window pixel, the nearest
segment (signed by inside / outside), alpha and the distance, so the backward pass recomputes no
search and no transcendental function. Frames are independent, so both passes run in parallel over frames (as many
threads as ``torch.get_num_threads()``) and give the same bits for any thread count. Where no
compiler is found, :func:`available` is False and the renderer uses its torch implementation.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from . import native

__all__ = ["available", "unavailable_reason", "window_logs_total", "library_path"]

_configured = False


def _get() -> ctypes.CDLL | None:
    global _configured
    lib = native.load("raster")
    if lib is not None and not _configured:
        p, i64, dbl, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_int
        common = [p, p, p, p, p, p, p, p, i64, i64, dbl, dbl, dbl]
        for suffix in ("f32", "f64"):
            getattr(lib, f"cb_raster_forward_{suffix}").argtypes = common + [p, i64, i64, p, p, p, p, p, i32]
            getattr(lib, f"cb_raster_backward_{suffix}").argtypes = common + [p, p, p, p, p, p, p, i32, i32]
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


class _WindowLogs(torch.autograd.Function):
    """(poly, gate, ex) -> flat window logs L, with the window layout passed as constant tensors."""

    @staticmethod
    def forward(ctx, poly, gate, ex, r0, c0, hh, ww, off, b, H, W, flat, S, inv_eps, max_cover, cap):  # type: ignore[override]
        lib = _get()
        poly, gate, ex = poly.detach().contiguous(), gate.detach().contiguous(), ex.detach().contiguous()
        n, P = poly.shape[0], poly.shape[1]
        out = torch.empty(S, dtype=poly.dtype)
        nearest = torch.empty(S, dtype=torch.int32)
        alpha = torch.empty(S, dtype=poly.dtype)
        dist = torch.empty(S, dtype=poly.dtype)
        fn = lib.cb_raster_forward_f32 if poly.dtype == torch.float32 else lib.cb_raster_forward_f64
        fn(_ptr(poly), _ptr(gate), _ptr(ex), _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), _ptr(off), n, P, inv_eps,
           max_cover, cap, _ptr(b), H, W, _ptr(out), _ptr(nearest), _ptr(flat), _ptr(alpha), _ptr(dist),
           torch.get_num_threads())
        ctx.save_for_backward(poly, gate, ex, r0, c0, hh, ww, off, nearest, alpha, dist)
        ctx.consts = (inv_eps, max_cover, cap)
        return out

    @staticmethod
    def backward(ctx, grad_out):  # type: ignore[override]
        poly, gate, ex, r0, c0, hh, ww, off, nearest, alpha, dist = ctx.saved_tensors
        inv_eps, max_cover, cap = ctx.consts
        lib = _get()
        grad_out = grad_out.contiguous().to(poly.dtype)
        n, P = poly.shape[0], poly.shape[1]
        gp = torch.zeros_like(poly)
        gg = torch.empty_like(gate)
        ge = torch.empty_like(ex)
        fn = lib.cb_raster_backward_f32 if poly.dtype == torch.float32 else lib.cb_raster_backward_f64
        fn(_ptr(poly), _ptr(gate), _ptr(ex), _ptr(r0), _ptr(c0), _ptr(hh), _ptr(ww), _ptr(off), n, P, inv_eps,
           max_cover, cap, _ptr(nearest), _ptr(alpha), _ptr(dist), _ptr(grad_out), _ptr(gp), _ptr(gg), _ptr(ge),
           int(ctx.needs_input_grad[2]), torch.get_num_threads())
        return (gp, gg, ge if ctx.needs_input_grad[2] else None) + (None,) * 13


def window_logs_total(
    poly: torch.Tensor, gate: torch.Tensor, exposure: torch.Tensor | None, b: torch.Tensor, r0: torch.Tensor,
    c0: torch.Tensor, hh: torch.Tensor, ww: torch.Tensor, B: int, H: int, W: int, inv_eps: float, max_cover: float,
    cap: float = float("inf"),
) -> torch.Tensor:
    """Sum over frames of exposure x log(1 - min(g alpha, max_cover)) on each frame's window.

    Args:
        poly: (n, P, 2) polygons in continuous pixel coordinates (u, v) of the kept frames (CPU,
            float32 or float64, finite). gate: (n,) gates. exposure: (n,) >= 0 or None (= 1).
        b: (n,) batch item of each frame. r0, c0, hh, ww: (n,) int64 window origin (row, column)
            and size, inside the (H, W) canvas, each >= 1.
        inv_eps: 1 / eps in 1/px. max_cover: coverage clamp below 1. cap: the distance enters as
            min(d, cap) px (inf: unclamped); each tile of pixels searches only the segments that
            can be its pixels' nearest within it.

    Returns:
        (B, H, W) log-transmittance (<= 0), differentiable w.r.t. ``poly``, ``gate`` and ``exposure``.
    """
    dt = poly.dtype
    gate = gate.to(dt)  # one dtype for the kernel (e.g. float32 gates with float64 contours)
    ex = exposure if exposure is not None else torch.ones(len(poly), dtype=dt)
    with torch.no_grad():
        r0, c0, hh, ww, b = (x.to(torch.int64).contiguous() for x in (r0, c0, hh, ww, b))
        sizes = hh * ww
        off = torch.zeros(len(poly), dtype=torch.int64)
        if len(poly) > 1:
            off[1:] = torch.cumsum(sizes, 0)[:-1]
        S = int(sizes.sum()) if len(poly) else 0
        flat = torch.empty(S, dtype=torch.int64)  # canvas index of every window pixel, written by the kernel
    total = torch.zeros(B * H * W, dtype=dt)
    if S:
        logs = _WindowLogs.apply(poly, gate, ex.to(dt), r0, c0, hh, ww, off, b, int(H), int(W), flat, S,
                                 float(inv_eps), float(max_cover), float(cap))
        total = total.index_add(0, flat, logs)
    return total.reshape(B, H, W)
