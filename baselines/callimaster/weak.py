"""Stage III's weak physical supervision (paper eq. 9): L_weak = L_img + lambda_mid L_midline.

Predicted control poses -> the SE(3) B-spline at the contact surrogate's rate over the
predicted duration (held fixed here: the frame count is not differentiable) -> the frozen
surrogate S_psi -> contact footprints -> the soft rasterizer -> ink at the render
resolution, compared with the stroke's clean mask by eq. 6
(:func:`callibench.forward.raster.image_loss`).

L_midline matches contact centres to the stroke median, both resampled by arc length: the
surrogate's footprint centres mu_t, weighted by their gates g_t, define a path whose
gated arc length s_t = sum_{u<t} |mu_{u+1} - mu_u| (g_u + g_{u+1}) / 2 runs from 0 to 1 after
normalisation; the path is read at n_mid equally spaced fractions (linear interpolation,
differentiable in mu; the bracketing frames are chosen without gradient) and compared with
the median's n_mid arc-length points by Smooth L1 in mm (beta 1 mm), averaged. A stroke
whose prediction touches the paper nowhere (gated length < 0.5 mm) uses its ungated centre
path instead, so the term still pulls the brush toward the stroke.
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fn

from callibench.canvas import Canvas
from callibench.forward.raster import RasterSettings, contact_gate, decode_contour_torch, image_loss, render_contours

from callibench.geometry import se3_bspline_torch

__all__ = ["spline_batch", "arc_resample", "midline_loss", "weak_loss"]


def spline_batch(controls: torch.Tensor, durations_s: torch.Tensor, rate_hz: float, max_frames: int = 480) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample each stroke's spline at ``rate_hz``: (pos (B, T, 3), quat (B, T, 4), mask (B, T) float).

    Stroke b gets n_b = clip(round(d_b rate) + 1, 2, max_frames) frames; frames past n_b hold
    the last pose and have mask 0."""
    B = controls.shape[0]
    n = torch.clamp(torch.round(durations_s.detach() * rate_hz).long() + 1, 2, max_frames)
    T = int(n.max())
    ar = torch.arange(T, device=controls.device, dtype=controls.dtype)[None]
    tau = (ar / (n[:, None] - 1).to(controls.dtype)).clamp(max=1.0)
    mask = (ar < n[:, None]).to(controls.dtype)
    pos, quat = se3_bspline_torch(controls[..., :3], controls[..., 3:], tau.expand(B, T) * (controls.shape[1] - 1))
    return pos, quat, mask


def arc_resample(path: torch.Tensor, weight: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Read paths (B, T, 2) at n equal fractions of their weighted arc length.

    weight (B, T) in [0, 1] scales each step's length (mean of its two frames). Returns
    (points (B, n, 2), total weighted length (B,))."""
    step = (path[:, 1:] - path[:, :-1]).norm(dim=-1) * 0.5 * (weight[:, 1:] + weight[:, :-1])
    s = torch.cat([torch.zeros_like(step[:, :1]), torch.cumsum(step, dim=1)], dim=1)  # (B, T)
    total = s[:, -1]
    sn = s / total.clamp_min(1e-9)[:, None]
    f = torch.linspace(0.0, 1.0, n, dtype=path.dtype, device=path.device)[None].expand(path.shape[0], n).contiguous()
    with torch.no_grad():
        hi = torch.searchsorted(sn.detach().contiguous(), f, right=False).clamp(1, path.shape[1] - 1)
    lo = hi - 1
    s_lo, s_hi = sn.gather(1, lo), sn.gather(1, hi)
    w = ((f - s_lo) / (s_hi - s_lo).clamp_min(1e-9)).clamp(0.0, 1.0)
    p_lo = path.gather(1, lo[..., None].expand(-1, -1, 2))
    p_hi = path.gather(1, hi[..., None].expand(-1, -1, 2))
    return p_lo + w[..., None] * (p_hi - p_lo), total


def midline_loss(mu: torch.Tensor, gate: torch.Tensor, mask: torch.Tensor, medians: torch.Tensor) -> torch.Tensor:
    """L_midline (see the module docstring): mu (B, T, 2) mm, gate and mask (B, T), medians (B, n, 2) mm."""
    n = medians.shape[1]
    pts, total = arc_resample(mu, gate * mask, n)
    pts_u, _ = arc_resample(mu, mask, n)
    none = (total < 0.5)[:, None, None]
    pts = torch.where(none, pts_u, pts)
    return Fn.smooth_l1_loss(pts, medians.to(pts), beta=1.0)


def weak_loss(
    controls: torch.Tensor,
    durations_s: torch.Tensor,
    surrogate: torch.nn.Module,
    target: torch.Tensor,
    medians: torch.Tensor,
    canvas: Canvas,
    *,
    lambda_mid: float = 0.1,
    settings: RasterSettings = RasterSettings(),
    max_frames: int = 480,
) -> dict[str, torch.Tensor]:
    """L_weak of eq. 9 for a batch of predicted strokes.

    Args:
        controls: (B, M, 7) predicted control poses, mm and unit xyzw.
        durations_s: (B,) stroke durations, s (no gradient).
        surrogate: the frozen :class:`callibench.forward.surrogate.ContactSurrogate`.
        target: (B, H, W) clean stroke masks on ``canvas`` (coverage in [0, 1]).
        medians: (B, n, 2) median points resampled by arc length, mm.

    Returns: dict with ``loss``, ``img`` (eq. 6), ``mid``, ``ink`` (B, H, W) and ``contact`` (B,)
    mean gate over each stroke's frames.
    """
    rate = float(surrogate.config.rate_hz)
    pos, quat, mask = spline_batch(controls, durations_s, rate, max_frames)
    out = surrogate(pos, quat)
    gate = contact_gate(out["c"], settings.tau_c) * mask
    contours = decode_contour_torch(out["mu"], out["sigma"], out["F"])
    ink = render_contours(contours, gate, canvas, settings)
    li = image_loss(ink, target.to(ink.dtype))
    lm = midline_loss(out["mu"], gate, mask, medians)
    contact = (gate.sum(1) / mask.sum(1)).detach()
    return {"loss": li["loss"] + lambda_mid * lm, "img": li["loss"].detach(), "mid": lm.detach(), "ink": ink, "contact": contact}
