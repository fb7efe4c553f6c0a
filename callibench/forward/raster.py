"""Differentiable soft rasterizer of contact footprints and the image loss (paper Sec. III-D.3).

Each frame's footprint contour (128 points in mm, :mod:`callibench.contact` layout) is turned
into a soft coverage by its exact signed distance field,

    alpha_t(pi) = sigmoid(SDF_t(pi) / eps),        SDF > 0 inside the polygon,

gated by the contact probability, g_t = sigmoid((c_t - 0.5) / tau_c), and accumulated by
saturating coverage, eq. (5):

    I(pi) = 1 - prod_t (1 - g_t alpha_t(pi)) = 1 - exp(sum_t log(1 - g_t alpha_t(pi))).

The SDF is the minimum distance from the pixel centre to the polygon's 128 segments, signed
by the crossing number (even-odd rule); it is differentiable with respect to the points
(the sign is piecewise constant). The search for the nearest segment runs without autograd
and only the nearest segment's distance is differentiated (:func:`polygon_sdf`), which is
the same gradient at a fraction of the backward cost. Pixel centres follow :class:`callibench.canvas.Canvas`
((u + 0.5, v + 0.5), v running down). Distances are computed in pixels and ``eps`` is
converted from mm, so alpha is the same function of the mm geometry.

Memory and cost. Each frame is evaluated only on a window of pixels around its bounding box,
widened by ``margin`` x eps on each side: outside it alpha <= sigmoid(-margin) (6e-6 for the
default margin 12), which is dropped. Frames are sorted by window size and processed in
chunks of at most ``chunk_elems`` (pixel, segment) pairs; a chunk keeps about 8 float
tensors of that many elements alive, so the peak working memory of the segment search is
about 32 bytes x ``chunk_elems`` (64 MiB for the default 2**21) plus the (B, H, W) canvas,
for any number of frames. With gradients, backward keeps per chunk only (n, h, w)-sized
tensors of the nearest segment (about 15 floats per window pixel: for 384 frames of
30 x 30 px windows about 20 MB per trajectory); ``checkpoint=True`` recomputes them
instead, keeping only the chunk's inputs and output window (1.4 MB per trajectory).
Frames whose gate is below ``gate_min`` (default 1e-4) are skipped: their contribution to
the log-transmittance is at most -log(1 - gate_min) ~ 1e-4 per pixel.

Backends. On CPU the default (``RasterSettings.backend="auto"``) is the native window kernel
(:mod:`callibench.forward.raster_native`): the windows, each frame on exactly its own window (no
chunk padding), the segment search (vectorised, exactly pruned), sigmoid and log fused per pixel in
C, the canvas sums and 1 - exp in C, the backward through the nearest segment only and over those
window pixels only; :func:`render_states` on that path decodes (mu, sigma, F) straight to pixel
coordinates inside the kernel, and its backward maps the polygons' gradient back to them there
(``benchmarks/forward.py`` times the step; ``docs/forward.md``, Speed, has the measured ratios).
The chunked torch implementation below is ``backend="torch"`` (any device, and the reference the
kernel is tested against: same function up to the chunk padding pixels, which carry less than
sigmoid(-margin); the same gradient in float64). :func:`image_loss` likewise has a native
default and its autograd expression (``backend="torch"``).
Training resolution: render on :func:`training_canvas` (128 or 256 px of the same cell) and
compare with the target reduced by :func:`downsample_coverage`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from ..canvas import Canvas
from ..contact import F_DIM, N_FREQ, N_POINTS

__all__ = [
    "RasterSettings",
    "decode_contour_torch",
    "polygon_sdf",
    "contact_gate",
    "render_contours",
    "render_states",
    "boundary_weights",
    "image_loss",
    "TRAIN_RESOLUTIONS",
    "training_canvas",
    "downsample_coverage",
]

# Resolutions the renderer is trained at: 256 (the canvas) and 128 (4x fewer pixels per footprint).
TRAIN_RESOLUTIONS = (128, 256)

# Coverage is clamped below 1 before the log so that one saturated frame does not give
# log(0) = -inf; 1 - 1e-6 leaves I within 1e-6 of 1 where a frame fully covers a pixel.
_MAX_COVER = 1.0 - 1e-6


@dataclass(frozen=True)
class RasterSettings:
    """Renderer settings.

    Attributes:
        eps_mm: softness of the SDF sigmoid, mm; None = a quarter pixel of the canvas, where
            sigmoid(d / eps) has the unit slope at the edge that a pixel's area coverage of a
            straight edge has (measured: IoU 0.99-0.996 against the simulator's area-coverage
            ink of the same contact states, 0.96 at half a pixel, 0.91-0.92 at 0.1 px).
        tau_c: temperature of the contact gate g = sigmoid((c - 0.5) / tau_c), dimensionless.
        gate_min: frames with gate below this are skipped (see module docstring).
        margin: window half-margin around each footprint's bounding box, in units of eps.
        chunk_elems: (pixel, segment) pairs evaluated at once; peak memory ~ 32 B x chunk_elems.
        full_canvas: evaluate every frame on the whole canvas (the unwindowed reference; slow).
        checkpoint: recompute chunks in backward instead of storing their intermediates
            (off by default: :func:`polygon_sdf` already keeps only (n, Q) tensors for
            backward, and recomputing the (n, Q, P) search costs about a second forward).
        backend: "auto" (default): the native CPU kernel (:mod:`callibench.forward.raster_native`)
            for CPU tensors where it builds, else "torch"; "native": require it; "torch": the
            chunked torch implementation (any device; the reference the native kernel is tested
            against). Both compute the same function and gradient (see the module docstring).
        contour_stride: use every k-th contour point as the polygon (1 = all 128): k times
            fewer segments, but 64 points sample the 16th harmonic at only 4 points per
            period, so chords cut its corners (measured at k = 2 on surrogate footprints:
            per-pixel coverage off by up to 0.25, ink IoU 0.992 against k = 1).
        sdf_clamp: native kernel only: None (default) the torch renderer's function and gradient
            exactly (each pixel searches only the segment groups that can hold its nearest
            segment, which is exact); a number k: the distance enters as min(d, k eps), so that
            no segment farther than k eps is searched (alpha moves by at most sigmoid(-k), 1.1e-7
            at k = 16, but through 1 / (1 - cover) the gradient by up to ~2e-5 relative; measured
            at 256 px on surrogate-like footprints it saves ~2 % of the kernel's time).
    """

    eps_mm: float | None = None
    tau_c: float = 0.05
    gate_min: float = 1e-4
    margin: float = 12.0
    chunk_elems: int = 2**21
    full_canvas: bool = False
    checkpoint: bool = False
    contour_stride: int = 1
    backend: str = "auto"
    sdf_clamp: float | None = None


def _fourier_basis(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of 2 pi k i / 128 for the 32 kept bins k in F's order (+1..+16, -1..-16): (32, 128)."""
    k = torch.cat([torch.arange(1, N_FREQ + 1), -torch.arange(1, N_FREQ + 1)]).to(torch.float64)
    i = torch.arange(N_POINTS, dtype=torch.float64)
    ang = 2.0 * math.pi * k[:, None] * i[None, :] / N_POINTS
    return torch.cos(ang).to(dtype=dtype, device=device), torch.sin(ang).to(dtype=dtype, device=device)


def decode_contour_torch(mu: torch.Tensor, sigma: torch.Tensor, F: torch.Tensor) -> torch.Tensor:
    """Torch version of :func:`callibench.contact.decode_contour` (same layout, differentiable).

    Args:
        mu: (..., 2) centroid in mm.
        sigma: (...,) RMS radius in mm.
        F: (..., 64) Fourier coefficients [Re c_+, Re c_-, Im c_+, Im c_-].

    Returns:
        (..., 128, 2) contour points in mm: z_i = sum_k c_k exp(+2 pi 1j k i / 128),
        p_i = mu + sigma (Re z_i, Im z_i).
    """
    if F.shape[-1] != F_DIM:
        raise ValueError(f"F must have a last axis of length {F_DIM}, got shape {tuple(F.shape)}")
    cos, sin = _fourier_basis(F.dtype, F.device)
    re, im = F[..., : 2 * N_FREQ], F[..., 2 * N_FREQ :]
    # (a + ib)(cos + i sin) = (a cos - b sin) + i (a sin + b cos).
    x = re @ cos - im @ sin
    y = re @ sin + im @ cos
    z = torch.stack([x, y], dim=-1)
    return mu[..., None, :] + sigma[..., None, None] * z


def polygon_sdf(poly: torch.Tensor, qx: torch.Tensor, qy: torch.Tensor) -> torch.Tensor:
    """Exact signed distance from query points to closed polygons, positive inside.

    Args:
        poly: (n, P, 2) polygon vertices (closed implicitly, vertex P-1 joins vertex 0).
        qx, qy: (n, Q) query coordinates, in the same units as ``poly``.

    Returns:
        (n, Q) signed distance: min over segments of the point-segment distance, positive
        where the crossing number (even-odd rule) is odd. Differentiable w.r.t. ``poly``
        and the queries except exactly on the boundary.

    Cost. The search over the P segments (which segment is nearest, and the crossing
    number) runs without autograd on (n, Q, P) tensors; the distance is then recomputed
    with autograd for the nearest segment only, on (n, Q) tensors. The gradient of a
    minimum is the gradient of its minimiser, so this is the same function and the same
    gradient as differentiating through the full min (up to ties, a set of measure zero),
    while backward touches 1/P of the elements and stores no (n, Q, P) intermediates.
    """
    ax, ay = poly[..., 0], poly[..., 1]  # (n, P)
    bx, by = torch.roll(ax, -1, dims=-1), torch.roll(ay, -1, dims=-1)
    with torch.no_grad():
        Ax, Ay, Bx, By = ax[:, None, :], ay[:, None, :], bx[:, None, :], by[:, None, :]  # (n, 1, P)
        ex, ey = Bx - Ax, By - Ay
        px, py = qx.detach()[..., None], qy.detach()[..., None]  # (n, Q, 1)
        wx, wy = px - Ax, py - Ay  # (n, Q, P)
        # Crossing number of the ray to +x: a segment straddling the query's row is crossed
        # right of the query when x_cross - px = -(w x e) / ey > 0, i.e. (w x e) ey < 0
        # (no division; straddling implies ey != 0).
        straddle = (Ay > py) != (By > py)
        right = (wx * ey).addcmul_(wy, ex, value=-1.0).mul_(ey) < 0
        crossings = (straddle & right).sum(dim=-1)
        sign = 1.0 - 2.0 * (crossings % 2 == 0).to(poly.dtype)
        inv_ee = 1.0 / (ex * ex + ey * ey).clamp_min(1e-20)
        t = ((wx * ex).addcmul_(wy, ey).mul_(inv_ee)).clamp_(0.0, 1.0)
        dx = wx.addcmul_(t, ex, value=-1.0)
        dy = wy.addcmul_(t, ey, value=-1.0)
        nearest = (dx.mul_(dx).addcmul_(dy, dy)).argmin(dim=-1)  # (n, Q)
    # The nearest segment of each query, with autograd: (n, Q) tensors only.
    sx, sy = ax.gather(1, nearest), ay.gather(1, nearest)
    fx, fy = bx.gather(1, nearest) - sx, by.gather(1, nearest) - sy
    vx, vy = qx - sx, qy - sy
    ee = (fx * fx + fy * fy).clamp_min(1e-20)
    tt = ((vx * fx + vy * fy) / ee).clamp(0.0, 1.0)
    gx, gy = vx - tt * fx, vy - tt * fy
    # sqrt'(0) is infinite; the floor only matters for a query exactly on a vertex.
    dist = torch.sqrt(gx * gx + gy * gy + 1e-18)
    return sign * dist


def contact_gate(c: torch.Tensor, tau_c: float = 0.05) -> torch.Tensor:
    """g = sigmoid((c - 0.5) / tau_c) for contact probabilities ``c`` in [0, 1] (any shape)."""
    return torch.sigmoid((c - 0.5) / tau_c)


def _chunk_logs(
    poly_px: torch.Tensor, gate: torch.Tensor, r0: torch.Tensor, c0: torch.Tensor, h: int, w: int, inv_eps: float
) -> torch.Tensor:
    """log(1 - g alpha) on each frame's (h, w) window starting at pixel (r0, c0): (n, h, w)."""
    dt, dev = poly_px.dtype, poly_px.device
    rows = r0[:, None].to(dt) + torch.arange(h, dtype=dt, device=dev)[None, :] + 0.5  # v of centres (n, h)
    cols = c0[:, None].to(dt) + torch.arange(w, dtype=dt, device=dev)[None, :] + 0.5  # u of centres (n, w)
    n = poly_px.shape[0]
    qx = cols[:, None, :].expand(n, h, w).reshape(n, h * w)
    qy = rows[:, :, None].expand(n, h, w).reshape(n, h * w)
    alpha = torch.sigmoid(polygon_sdf(poly_px, qx, qy) * inv_eps)
    cover = (gate[:, None] * alpha).clamp(max=_MAX_COVER)
    return torch.log1p(-cover).reshape(n, h, w)


def _native_usable(settings: RasterSettings, dt: torch.dtype, dev: torch.device) -> bool:
    """Whether ``settings`` select the native kernel for tensors of this dtype and device (raises for a bad
    backend name, or for backend="native" where the kernel cannot run)."""
    if settings.backend not in ("auto", "native", "torch"):
        raise ValueError(f"RasterSettings.backend must be 'auto', 'native' or 'torch', got {settings.backend!r}")
    if settings.backend == "torch":
        return False
    from . import raster_native

    usable = dev.type == "cpu" and dt in (torch.float32, torch.float64) and raster_native.available()
    if settings.backend == "native" and not usable:
        raise RuntimeError("RasterSettings(backend='native') needs CPU float32/float64 tensors and a C++ compiler "
                           f"(g++ or c++ on PATH): {raster_native.unavailable_reason() or f'got {dev.type} {dt}'}")
    return usable


def _render_native(
    poly: torch.Tensor, g: torch.Tensor, ex: torch.Tensor | None, B: int, T: int, H: int, W: int, eps_px: float,
    settings: RasterSettings,
) -> torch.Tensor | None:
    """(B, H, W) ink from (B T, P, 2) pixel-coordinate polygons by the native kernel, or None where the torch
    implementation is to be used."""
    if not _native_usable(settings, poly.dtype, poly.device):
        return None
    from . import raster_native

    return raster_native.render_windows(poly, g, ex, B, T, H, W, margin_px=settings.margin * eps_px,
                                        gate_min=settings.gate_min, full_canvas=settings.full_canvas,
                                        inv_eps=1.0 / eps_px, max_cover=_MAX_COVER, cap=_cap_px(settings, eps_px))


def _cap_px(settings: RasterSettings, eps_px: float) -> float:
    """The native kernel's distance clamp in px (inf: none), from ``settings.sdf_clamp`` in units of eps."""
    if settings.sdf_clamp is not None and not settings.sdf_clamp > 0:
        raise ValueError(f"RasterSettings.sdf_clamp must be > 0 (units of eps) or None, got {settings.sdf_clamp}")
    return float("inf") if settings.sdf_clamp is None else settings.sdf_clamp * eps_px


def render_contours(
    contours: torch.Tensor, gate: torch.Tensor, canvas: Canvas, settings: RasterSettings = RasterSettings(),
    exposure: torch.Tensor | None = None,
) -> torch.Tensor:
    """Render footprint polygons into ink coverage by eq. (5).

    Args:
        contours: (B, T, P, 2) polygon vertices in mm, paper frame (x right, y up). Frames
            with any non-finite vertex are skipped (e.g. NaN off contact).
        gate: (B, T) gates g_t in [0, 1] (already passed through the contact gate).
        canvas: the pixel grid of the output.
        settings: see :class:`RasterSettings`.
        exposure: optional (B, T) >= 0, frames of the reference rate each frame stands for
            (:func:`callibench.sim.frame_exposure`); each frame's log-transmittance is scaled by
            it, as the simulator's ink is. None = 1 (trajectories at the reference rate, 120 Hz,
            as the contact surrogate's are).

    Returns:
        (B, H, W) coverage in [0, 1], 1 = ink, rows running down (row 0 = top of the cell).
        Differentiable w.r.t. ``contours`` and ``gate``.
    """
    if contours.ndim != 4 or contours.shape[-1] != 2:
        raise ValueError(f"contours must have shape (B, T, P, 2) in mm, got {tuple(contours.shape)}")
    _check_stride(settings, contours.shape[2])
    s = canvas.px / canvas.size_mm
    # mm -> continuous pixel coordinates (u, v): u = x s, v = (size - y) s.
    u = contours[..., 0] * s
    v = (canvas.size_mm - contours[..., 1]) * s
    u, v = u[..., :: settings.contour_stride], v[..., :: settings.contour_stride]
    return _render_px(torch.stack([u, v], dim=-1), gate, canvas, settings, exposure)


def _frame_args(
    B: int, T: int, gate: torch.Tensor, exposure: torch.Tensor | None, canvas: Canvas, settings: RasterSettings,
    dt: torch.dtype, dev: torch.device,
) -> tuple[torch.Tensor | None, float]:
    """Checked (B T,) exposures (or None) and eps in px."""
    if gate.shape != (B, T):
        raise ValueError(f"gate must have shape (B, T) = ({B}, {T}), got {tuple(gate.shape)}")
    ex = None
    if exposure is not None:
        if exposure.shape != (B, T):
            raise ValueError(f"exposure must have shape (B, T) = ({B}, {T}), got {tuple(exposure.shape)}")
        if not bool(torch.all(exposure >= 0)):
            raise ValueError("exposure must be >= 0 (frames of the reference rate)")
        ex = exposure.reshape(B * T).to(dtype=dt, device=dev)
    eps_mm = settings.eps_mm if settings.eps_mm is not None else 0.25 * canvas.mm_per_px
    if not eps_mm > 0:
        raise ValueError(f"eps_mm must be > 0 mm, got {eps_mm}")
    return ex, eps_mm * canvas.px / canvas.size_mm


def _check_stride(settings: RasterSettings, P: int) -> None:
    if settings.contour_stride < 1 or P % settings.contour_stride:
        raise ValueError(f"contour_stride must be >= 1 and divide the {P} contour points, got {settings.contour_stride}")


def _render_px(
    poly_px: torch.Tensor, gate: torch.Tensor, canvas: Canvas, settings: RasterSettings, exposure: torch.Tensor | None,
) -> torch.Tensor:
    """:func:`render_contours` from (B, T, P, 2) polygons in continuous pixel coordinates (u, v)."""
    B, T, P, _ = poly_px.shape
    dt, dev = poly_px.dtype, poly_px.device
    ex, eps_px = _frame_args(B, T, gate, exposure, canvas, settings, dt, dev)
    H = W = int(canvas.px)
    poly = poly_px.reshape(B * T, P, 2)
    g = gate.reshape(B * T)
    ink = _render_native(poly, g, ex, B, T, H, W, eps_px, settings)
    if ink is not None:
        return ink

    with torch.no_grad():
        finite = torch.isfinite(poly).all(dim=-1).all(dim=-1)
        keep = finite & (g.detach() >= settings.gate_min)
        idx = torch.nonzero(keep).flatten()
        if settings.full_canvas:
            r0 = torch.zeros_like(idx)
            c0 = torch.zeros_like(idx)
            hh = torch.full_like(idx, H)
            ww = torch.full_like(idx, W)
        else:
            m = settings.margin * eps_px
            pk = poly[idx]
            lo = pk.amin(dim=1) - m
            hi = pk.amax(dim=1) + m
            # Pixel i is inside [lo, hi] when its centre i + 0.5 is: i from ceil(lo - 0.5) to floor(hi - 0.5).
            c0 = torch.ceil(lo[:, 0] - 0.5).clamp(0, W).long()
            c1 = (torch.floor(hi[:, 0] - 0.5) + 1).clamp(0, W).long()
            r0 = torch.ceil(lo[:, 1] - 0.5).clamp(0, H).long()
            r1 = (torch.floor(hi[:, 1] - 0.5) + 1).clamp(0, H).long()
            ww, hh = c1 - c0, r1 - r0
        on = (ww > 0) & (hh > 0)
        idx, r0, c0, hh, ww = idx[on], r0[on], c0[on], hh[on], ww[on]
    with torch.no_grad():
        order = torch.argsort(hh * ww, descending=True)
        idx, r0, c0, hh, ww = idx[order], r0[order], c0[order], hh[order], ww[order]
        Hp, Wp = H + (int(hh.max()) if len(hh) else 0), W + (int(ww.max()) if len(ww) else 0)

    total = torch.zeros(B * Hp * Wp, dtype=dt, device=dev)
    n_all = len(idx)
    start = 0
    use_ckpt = settings.checkpoint and torch.is_grad_enabled() and (poly.requires_grad or g.requires_grad)
    while start < n_all:
        # One (h, w) window per chunk: the largest height and width among its frames.
        n = max(1, min(n_all - start, settings.chunk_elems // max(1, int(hh[start] * ww[start]) * P)))
        while True:
            h, w = int(hh[start : start + n].max()), int(ww[start : start + n].max())
            fit = max(1, settings.chunk_elems // max(1, h * w * P))
            if n <= fit:
                break
            n = fit
        sl = slice(start, start + n)
        fi = idx[sl]
        args = (poly[fi], g[fi], r0[sl], c0[sl], h, w, 1.0 / eps_px)
        logs = checkpoint(_chunk_logs, *args, use_reentrant=False) if use_ckpt else _chunk_logs(*args)
        if exposure is not None:
            logs = logs * ex[fi][:, None, None]
        with torch.no_grad():
            b = fi // T
            rows = r0[sl][:, None] + torch.arange(h, device=dev)[None, :]
            cols = c0[sl][:, None] + torch.arange(w, device=dev)[None, :]
            # Pixels of the (h, w) window beyond the frame's own window (or the canvas) land
            # in the padding of the (Hp, Wp) buffer or carry a value below the margin bound.
            flat = (b[:, None, None] * Hp + rows[:, :, None]) * Wp + cols[:, None, :]
        total = total.index_add(0, flat.reshape(-1), logs.reshape(-1))
        start += n
    ink = 1.0 - torch.exp(total.reshape(B, Hp, Wp)[:, :H, :W])
    return ink


def render_states(
    c: torch.Tensor,
    mu: torch.Tensor,
    sigma: torch.Tensor,
    F: torch.Tensor,
    canvas: Canvas,
    settings: RasterSettings = RasterSettings(),
    exposure: torch.Tensor | None = None,
) -> torch.Tensor:
    """Render contact states C_t = (c, mu, sigma, F) into ink coverage.

    Args:
        c: (B, T) contact probability in [0, 1].
        mu: (B, T, 2) centroid, mm. sigma: (B, T) RMS radius, mm. F: (B, T, 64) shape.
        canvas, settings, exposure: as :func:`render_contours`.

    Returns:
        (B, H, W) coverage in [0, 1]; differentiable w.r.t. every input.
    """
    gate = contact_gate(c, settings.tau_c)
    dt = torch.promote_types(torch.promote_types(mu.dtype, sigma.dtype), F.dtype)
    if _native_usable(settings, dt, F.device) and mu.ndim == 3 and mu.shape[-1] == 2 and F.shape[-1] == F_DIM \
            and sigma.shape == mu.shape[:2] and F.shape[:2] == mu.shape[:2]:
        # The native kernel's route: the contours (those of decode_contour_torch) decoded in the kernel,
        # straight to pixel coordinates, with no polygon tensor or decode nodes in the autograd graph.
        _check_stride(settings, N_POINTS)
        B, T = mu.shape[:2]
        ex, eps_px = _frame_args(B, T, gate, exposure, canvas, settings, dt, F.device)
        from . import raster_native

        M = _decode_px_matrix(dt, F.device).unflatten(1, (N_POINTS, 2))[:, :: settings.contour_stride].flatten(1)
        return raster_native.render_states_windows(
            mu.reshape(B * T, 2), sigma.reshape(B * T), F.reshape(B * T, F_DIM), gate.reshape(B * T), ex, M, B, T,
            int(canvas.px), int(canvas.px), px_per_mm=canvas.px / canvas.size_mm, size_mm=canvas.size_mm,
            margin_px=settings.margin * eps_px, gate_min=settings.gate_min, full_canvas=settings.full_canvas,
            inv_eps=1.0 / eps_px, max_cover=_MAX_COVER, cap=_cap_px(settings, eps_px))
    contours = decode_contour_torch(mu, sigma, F)
    return render_contours(contours, gate, canvas, settings, exposure)


@functools.lru_cache(maxsize=8)
def _decode_px_matrix(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(64, 256) M with F @ M = the unit contour (x_0, -y_0, x_1, -y_1, ...) of :func:`decode_contour_torch`
    (y negated: pixel rows run down)."""
    cos, sin = _fourier_basis(torch.float64, torch.device("cpu"))  # (32, 128) each
    x = torch.cat([cos, -sin])  # rows: Re c (32), Im c (32); x = Re c cos - Im c sin
    y = torch.cat([sin, cos])  # y = Re c sin + Im c cos
    return torch.stack([x, -y], dim=-1).reshape(F_DIM, 2 * N_POINTS).to(dtype=dtype, device=device)


def boundary_weights(target: np.ndarray, d0_px: float = 3.0, threshold: float = 0.5) -> np.ndarray:
    """Boundary-distance weights of a target ink image for L_bd.

    The target is binarised at ``threshold``; d is each pixel's Euclidean distance to the
    ink boundary, in px (the exact Euclidean distance transform of the ink inside and of the
    paper outside, minus half a pixel so that the boundary lies between pixel centres);
    w = exp(-d / d0_px). Pixels next to a stroke edge weigh ~0.85 (for d0 = 3 px) and fall
    off over a few pixels, so the term concentrates on contours and width changes.
    The transform is OpenCV's exact one (``cv2.distanceTransform``, ``DIST_MASK_PRECISE``):
    the same distances as ``scipy.ndimage.distance_transform_edt`` to float32 rounding, about
    5x faster (it runs on every training step's targets).

    Args:
        target: (H, W) or (B, H, W) coverage in [0, 1].
        d0_px: decay length in px.

    Returns:
        float32 weights of the same shape; all zero for an image without a boundary.
    """
    t = np.asarray(target)
    if t.ndim == 3:
        return np.stack([boundary_weights(x, d0_px, threshold) for x in t])
    ink = t >= threshold
    if ink.all() or not ink.any():
        return np.zeros(t.shape, dtype=np.float32)
    d = np.where(ink, _edt(ink), _edt(~ink)) - 0.5
    return np.exp(-d / d0_px).astype(np.float32)


def _edt(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (px, float32) from each True pixel of a 2-D mask to the nearest False one."""
    import cv2

    return cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def image_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
    *,
    lambda_bd: float = 1.0,
    d0_px: float = 3.0,
    eps: float = 1e-6,
    backend: str = "auto",
) -> dict[str, torch.Tensor]:
    """The image loss of eq. (6): L = BCE + Dice + 0.25 L1 + lambda_bd L_bd.

    Args:
        pred: (B, H, W) predicted coverage in [0, 1].
        target: (B, H, W) target coverage in [0, 1].
        weights: (B, H, W) boundary weights from :func:`boundary_weights`; computed from
            ``target`` when None (no gradient flows through them).
        lambda_bd: weight of the boundary term.
        d0_px: decay length of the boundary weights when they are computed here, px.
        eps: clamp of ``pred`` inside the logs and smoothing of Dice.
        backend: "auto" (default): the native kernel (:func:`raster_native.image_loss_terms`: two fused
            passes per image, sums in double) for CPU float32/float64 ``pred`` with constant target and
            weights, where it builds, else "torch": the autograd expression below (the reference it
            is tested against; same values and gradients to rounding).

    Returns:
        dict with ``loss`` and its terms ``bce``, ``dice``, ``l1``, ``bd`` (scalars):
        BCE is the per-pixel mean; Dice = 1 - (2 sum p t + 1) / (sum p + sum t + 1) per image,
        averaged; L1 the per-pixel mean |p - t|; L_bd = sum(w BCE) / sum(w) per image,
        averaged over images that have a boundary.
    """
    if pred.shape != target.shape or pred.ndim != 3:
        raise ValueError(f"pred and target must both be (B, H, W); got {tuple(pred.shape)} and {tuple(target.shape)}")
    if backend not in ("auto", "torch"):
        raise ValueError(f"image_loss backend must be 'auto' or 'torch', got {backend!r}")
    target = target.to(pred.dtype)
    if weights is None:
        weights = torch.from_numpy(boundary_weights(target.detach().cpu().numpy(), d0_px)).to(pred)
    if backend == "auto" and pred.device.type == "cpu" and pred.dtype in (torch.float32, torch.float64) \
            and not target.requires_grad and not weights.requires_grad:
        from . import raster_native

        if raster_native.available():
            names = ("loss", "bce", "dice", "l1", "bd")
            return dict(zip(names, raster_native.image_loss_terms(pred, target, weights, lambda_bd, eps)))
    p = pred.clamp(eps, 1.0 - eps)
    bce_map = -(target * torch.log(p) + (1.0 - target) * torch.log1p(-p))
    bce = bce_map.mean()
    inter = (pred * target).sum(dim=(1, 2))
    dice = (1.0 - (2.0 * inter + 1.0) / (pred.sum(dim=(1, 2)) + target.sum(dim=(1, 2)) + 1.0)).mean()
    l1 = (pred - target).abs().mean()
    wsum = weights.sum(dim=(1, 2))
    has = wsum > 0
    per = (weights * bce_map).sum(dim=(1, 2)) / wsum.clamp_min(1e-12)
    bd = per[has].mean() if bool(has.any()) else pred.sum() * 0.0
    loss = bce + dice + 0.25 * l1 + lambda_bd * bd
    return {"loss": loss, "bce": bce, "dice": dice, "l1": l1, "bd": bd}


def training_canvas(canvas: Canvas, px: int) -> Canvas:
    """The same cell as ``canvas`` on ``px`` x ``px`` pixels, for rendering and the loss during training.

    ``px`` must divide ``canvas.px`` (so that targets downsample by whole blocks, see
    :func:`downsample_coverage`); the default eps (a quarter pixel) follows the training pixel.
    """
    if px <= 0 or canvas.px % px:
        raise ValueError(f"training resolution {px} px must divide the canvas's {canvas.px} px (e.g. one of {TRAIN_RESOLUTIONS})")
    return Canvas(size_mm=canvas.size_mm, px=px)


def downsample_coverage(img: torch.Tensor, px: int) -> torch.Tensor:
    """Area-average (..., H, W) coverage images to (..., px, px) (H = W a multiple of px): each output pixel
    is the mean coverage of the block of input pixels it covers, the training target at that resolution."""
    H, W = img.shape[-2:]
    if H != W or H % px:
        raise ValueError(f"downsample_coverage: images must be square with a side that {px} divides, got {H} x {W}")
    k = H // px
    if k == 1:
        return img
    lead = img.shape[:-2]
    out = torch.nn.functional.avg_pool2d(img.reshape(-1, 1, H, W), k)
    return out.reshape(*lead, px, px)
