"""The physical priors of Stage V (paper eq. 11) and the skeleton length they compare with.

L_real = L_img + lambda_z Omega_z + lambda_l Omega_len + lambda_r Omega_revisit
         + lambda_b Omega_break + lambda_v Omega_vel.

All priors are torch functions, differentiable in their trajectory arguments, batch-first,
returning the mean over the batch of a per-sample penalty (a scalar tensor). Positions are in
mm in the paper frame (z up, the paper at z = 0, z < 0 pressing into it); ``contact_p`` is a
per-point contact probability in [0, 1] (the frozen surrogate's gate, or the contact head).
The T points are uniform in time over the character's duration (the whole-character action
sequence), so "per step" below means per 1/(T-1) of the duration.

| prior | penalises | zero when | units |
|---|---|---|---|
| :func:`omega_z` | tip heights outside the working band, and heights inconsistent with contact | every z in band, z <= 0 in contact, z >= 0 out of it | mm^2 |
| :func:`omega_len` | contact-path length away from ``ratio`` x the image's skeleton length | relative error within ``tol`` | - |
| :func:`omega_revisit` | contact points at least ``min_gap`` steps apart within ``radius_mm`` of each other | no distant pair of contact points closer than the radius | pairs per contact point |
| :func:`omega_break` | contact switches followed by another switch within ``window`` steps | every contact run and every gap longer than ``window`` steps (binary contact) | per step |
| :func:`omega_vel` | tip speed profile away from the Stage IV teacher's | same speed at every step | mm per step |

Default constants (each documented at its function) come from the CalliTraj-synth v2 train
split and the synth writer; none was tuned on a test set.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as Fn

__all__ = ["Z_BAND_MM", "skeleton_length_mm", "contact_path_length", "omega_z", "omega_len", "omega_revisit",
           "omega_break", "omega_vel"]

_SQRT2 = math.sqrt(2.0)
_EPS_MM = 1e-9  # inside square roots, mm: a zero step has a finite (zero) gradient

#: Working height band of the brush tip, mm: (deepest press, highest air move). Over the 540
#: logs of the CalliTraj-synth v2 train split the lowest tip point is -7.57 mm (the synth
#: writer presses at most MAX_DEPTH_MM = 7 mm; its tip corrections add the rest) and the highest
#: 24.86 mm (the Regular styles' air_height_mm cap is 24.8 mm); about 0.5 mm of slack each side.
#: Omega_z is exactly 0 on every one of those 540 trajectories (resampled to T = 384).
Z_BAND_MM: tuple[float, float] = (-8.0, 25.5)


def _check(name: str, x: torch.Tensor, ndim: int, last: int | None = None) -> None:
    if not torch.is_tensor(x) or x.ndim != ndim or (last is not None and x.shape[-1] != last):
        shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
        want = "(B, T)" if ndim == 2 else f"(B, T, {last})"
        raise ValueError(f"{name} must be a tensor of shape {want}, got {shape}")


def omega_z(z_mm: torch.Tensor, contact_p: torch.Tensor, band_mm: tuple[float, float] = Z_BAND_MM) -> torch.Tensor:
    """Omega_z, the height prior: keep the brush tip in the working range (paper: "within a
    plausible working range").

    Per point, with band (lo, hi) and c = contact_p:
        c [relu(lo - z)^2 + relu(z)^2] + (1 - c) [relu(-z)^2 + relu(z - hi)^2]
    i.e. in contact the tip lies between the deepest press ``lo`` and the paper, out of contact
    between the paper and the highest air move ``hi``; averaged over points and the batch.

    Args:
        z_mm: (B, T) tip height, mm (paper z = 0, z < 0 pressed in).
        contact_p: (B, T) contact probability in [0, 1].
        band_mm: (lo, hi) with lo < 0 < hi, mm (default :data:`Z_BAND_MM`).

    Returns: scalar, mm^2; 0 exactly when every point satisfies its band.
    """
    _check("z_mm", z_mm, 2)
    _check("contact_p", contact_p, 2)
    lo, hi = float(band_mm[0]), float(band_mm[1])
    if not lo < 0.0 < hi:
        raise ValueError(f"band_mm must be (lo, hi) with lo < 0 < hi mm, got {band_mm}")
    c = contact_p.to(z_mm)
    inside = Fn.relu(lo - z_mm) ** 2 + Fn.relu(z_mm) ** 2
    outside = Fn.relu(-z_mm) ** 2 + Fn.relu(z_mm - hi) ** 2
    return (c * inside + (1.0 - c) * outside).mean()


def contact_path_length(xy_mm: torch.Tensor, contact_p: torch.Tensor) -> torch.Tensor:
    """Length of the path drawn in contact, mm: sum_t |xy_{t+1} - xy_t| (c_t + c_{t+1}) / 2 per sample, (B,).

    The weighting is Stage III's gated arc length (:func:`.weak.arc_resample`)."""
    _check("xy_mm", xy_mm, 3, 2)
    _check("contact_p", contact_p, 2)
    d = xy_mm[:, 1:] - xy_mm[:, :-1]
    step = torch.sqrt((d * d).sum(-1) + _EPS_MM**2)
    c = contact_p.to(xy_mm)
    return (step * 0.5 * (c[:, 1:] + c[:, :-1])).sum(1)


def omega_len(xy_mm: torch.Tensor, contact_p: torch.Tensor, skeleton_len_mm: torch.Tensor, *,
              ratio: float = 1.0, tol: float = 0.0) -> torch.Tensor:
    """Omega_len, the length prior: the contact-path length should match the character's
    geometry (paper: "matches contact-path length to character geometry").

    With L = :func:`contact_path_length` and S the skeleton length of the character image
    (:func:`skeleton_length_mm`), per sample ``relu(|L / (ratio S) - 1| - tol)^2``, averaged over
    the batch. A trajectory that writes only part of the character (short L) or scribbles over
    it (long L) is penalised; within ``tol`` of the target it is free.

    Args:
        xy_mm: (B, T, 2) tip xy, mm. contact_p: (B, T) in [0, 1].
        skeleton_len_mm: (B,) skeleton length, mm (> 0).
        ratio: expected L / S (the brush path runs a little past the skeleton's ends; see
            :class:`.real_loss.RealLossWeights` for the value measured on CalliTraj-synth).
        tol: free relative deviation.

    Returns: scalar, dimensionless (squared relative error).
    """
    S = torch.as_tensor(skeleton_len_mm, dtype=xy_mm.dtype, device=xy_mm.device)
    if S.ndim != 1 or S.shape[0] != xy_mm.shape[0] or not bool(torch.all(S > 0)):
        raise ValueError(f"skeleton_len_mm must be (B,) = ({xy_mm.shape[0]},) positive lengths in mm, got {tuple(S.shape)}")
    L = contact_path_length(xy_mm, contact_p)
    rel = (L / (ratio * S) - 1.0).abs()
    return (Fn.relu(rel - tol) ** 2).mean()


def omega_revisit(xy_mm: torch.Tensor, contact_p: torch.Tensor, *, radius_mm: float, min_gap: int) -> torch.Tensor:
    """Omega_revisit, the revisit prior: temporally distant contact points should not visit the
    same place again (paper: "discourages temporally distant contact points from repeatedly
    visiting the same spatial region"), e.g. re-inking a stroke already written.

    Per sample, over point pairs i < j with j - i >= ``min_gap``:
        sum_{i,j} c_i c_j k(|xy_i - xy_j|) / (sum_i c_i + 1),  k(d) = relu(1 - d / radius)^2,
    the (soft) number of earlier distant contact points within ``radius_mm`` of a contact point,
    per contact point; averaged over the batch. k is 1 at the same place, falls smoothly to 0 at
    the radius (zero value and zero gradient beyond it). Two strokes crossing once cost a few
    pairs near the crossing; writing over a stroke again costs about one per point.

    Args:
        xy_mm: (B, T, 2) tip xy, mm. contact_p: (B, T) in [0, 1].
        radius_mm: neighbourhood radius, mm. min_gap: minimum separation in steps (>= 1).

    Returns: scalar, pairs per contact point.
    """
    _check("xy_mm", xy_mm, 3, 2)
    _check("contact_p", contact_p, 2)
    if not radius_mm > 0 or int(min_gap) < 1:
        raise ValueError(f"radius_mm must be > 0 mm and min_gap >= 1 step, got {radius_mm}, {min_gap}")
    T = xy_mm.shape[1]
    c = contact_p.to(xy_mm)
    d2 = (xy_mm[:, :, None, :] - xy_mm[:, None, :, :]).pow(2).sum(-1)
    k = Fn.relu(1.0 - torch.sqrt(d2 + _EPS_MM**2) / radius_mm) ** 2
    idx = torch.arange(T, device=xy_mm.device)
    far = (idx[None, :] - idx[:, None]) >= int(min_gap)  # j - i >= gap, upper triangle
    pairs = (c[:, :, None] * c[:, None, :] * k * far.to(k)).sum(dim=(1, 2))
    return (pairs / (c.sum(1) + 1.0)).mean()


def omega_break(contact_p: torch.Tensor, *, window: int = 3) -> torch.Tensor:
    """Omega_break, the switching prior: no high-frequency alternation between contact and
    lift-off (paper: "suppresses implausible high-frequency alternation").

    With the expected switch at step t of independent gates, s_t = c_t (1 - c_{t+1}) + (1 - c_t) c_{t+1},
    per sample ``sum_t sum_{k=1..window} s_t s_{t+k} / (T - 1)``: pairs of switches at most
    ``window`` steps apart (a contact run or a gap of at most ``window`` steps), per step;
    averaged over the batch. A binary contact sequence whose runs and gaps all last longer than
    ``window`` steps costs exactly 0, however many strokes it has; flicker every step costs
    about ``window``; an undecided gate (c = 0.5) costs window / 4.

    Args:
        contact_p: (B, T) contact probability in [0, 1].
        window: steps; at T = 384 over a 10-20 s character one step is 26-52 ms, so the default
            3 flags runs or gaps shorter than about 0.1-0.15 s (the synth writer's shortest pen-up,
            its lift, takes 0.05-0.25 s plus the air move).

    Returns: scalar, switch pairs per step.
    """
    _check("contact_p", contact_p, 2)
    if int(window) < 1:
        raise ValueError(f"window must be >= 1 step, got {window}")
    c = contact_p
    s = c[:, :-1] * (1.0 - c[:, 1:]) + (1.0 - c[:, :-1]) * c[:, 1:]  # (B, T - 1)
    total = torch.zeros(c.shape[0], dtype=c.dtype, device=c.device)
    for k in range(1, int(window) + 1):
        if k < s.shape[1]:
            total = total + (s[:, :-k] * s[:, k:]).sum(1)
    return (total / max(1, c.shape[1] - 1)).mean()


def omega_vel(xyz_mm: torch.Tensor, teacher_xyz_mm: torch.Tensor, *, beta_mm: float = 0.5) -> torch.Tensor:
    """Omega_vel, the velocity prior: the Stage IV model is a soft teacher of the motion rhythm
    (paper: "uses the Stage IV model as a soft teacher to constrain motion rhythm").

    The rhythm is the tip speed profile: per step v_t = |xyz_{t+1} - xyz_t| (mm per step) for the
    prediction and the teacher (no gradient through the teacher), compared by Smooth L1
    (beta ``beta_mm``), averaged over steps and the batch. Only speeds are matched, not
    directions or positions, so the image loss stays free to move the path; a prediction with the
    teacher's speed at every step costs 0.

    Args:
        xyz_mm: (B, T, 3) predicted tip positions, mm.
        teacher_xyz_mm: (B, T, 3) the frozen Stage IV model's prediction on the same images, mm.
        beta_mm: Smooth L1 transition, mm per step.

    Returns: scalar, mm per step.
    """
    _check("xyz_mm", xyz_mm, 3, 3)
    _check("teacher_xyz_mm", teacher_xyz_mm, 3, 3)
    if teacher_xyz_mm.shape != xyz_mm.shape:
        raise ValueError(f"teacher_xyz_mm {tuple(teacher_xyz_mm.shape)} must match xyz_mm {tuple(xyz_mm.shape)}")

    def speed(p: torch.Tensor) -> torch.Tensor:
        d = p[:, 1:] - p[:, :-1]
        return torch.sqrt((d * d).sum(-1) + _EPS_MM**2)

    return Fn.smooth_l1_loss(speed(xyz_mm), speed(teacher_xyz_mm.detach().to(xyz_mm)), beta=beta_mm)


def skeleton_length_mm(image: np.ndarray, size_mm: float = 80.0, threshold: float = 0.5) -> float:
    """Length of the skeleton of a character image, mm.

    The skeleton is ``S`` of :func:`callibench.data.fontdata.features.image_features` (the
    whole-character input's skeleton channel). Its length counts each link between 8-connected
    skeleton pixels once: 1 px for a horizontal or vertical neighbour, sqrt(2) px for a diagonal
    one unless the two pixels are already joined through a common orthogonal neighbour (a corner
    of three pixels is then 2 px, not 2 + sqrt 2). A straight run of n pixels is n - 1 px long.

    Args:
        image: (H, W) coverage in [0, 1] of the whole cell (H = W).
        size_mm: cell side, mm (80 mm for the default canvas).
        threshold: binarisation threshold of the ink.
    """
    from callibench.data.fontdata.features import image_features

    S = image_features(np.asarray(image, np.float32), threshold)[1] > 0.5
    h = S[:, :-1] & S[:, 1:]
    v = S[:-1, :] & S[1:, :]
    d1 = S[:-1, :-1] & S[1:, 1:] & ~(S[:-1, 1:] | S[1:, :-1])  # down-right, not bridged orthogonally
    d2 = S[:-1, 1:] & S[1:, :-1] & ~(S[:-1, :-1] | S[1:, 1:])  # down-left
    px = float(h.sum() + v.sum()) + _SQRT2 * float(d1.sum() + d2.sum())
    return px * size_mm / S.shape[0]
