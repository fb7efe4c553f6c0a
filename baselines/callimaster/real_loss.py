"""Stage V's objective L_real (paper eq. 11) through the frozen surrogate and the renderer.

    L_real = L_img + lambda_z Omega_z + lambda_l Omega_len + lambda_r Omega_revisit
             + lambda_b Omega_break + lambda_v Omega_vel

Path of a predicted whole-character trajectory (T points uniform in time over its duration):

1. **Frames.** The T poses are read at the contact surrogate's rate (120 Hz for the committed
   surrogate, which is tied to one rate): sample b gets n_b = clip(round(d_b rate) + 1, 2,
   ``max_frames``) frames (the count is not differentiable, as in Stage III's
   :func:`.weak.spline_batch`; frames past n_b hold the last pose with mask 0); positions are
   linearly interpolated between the bracketing points, orientations by normalised linear
   interpolation of their quaternions (signs aligned), both differentiable.
   Rotation matrices become quaternions by :func:`matrix_to_quat_torch` (w >= 0, the
   hemisphere the surrogate's training quaternions lie in for a brush tilted less than 90 deg).
2. **Physics.** The frozen S_psi (default: the committed ``callibench/assets/surrogate/small``)
   predicts contact c, centre mu, size sigma and shape F per frame; gates g = sigmoid((c - 0.5)
   / tau_c) times the frame mask; footprint contours (:func:`callibench.forward.raster.decode_contour_torch`).
3. **Ink.** The soft rasterizer (eq. 5, :func:`callibench.forward.raster.render_contours`) on the
   cell at ``render_px`` (128 for training), compared with the target ink by eq. 6
   (:func:`callibench.forward.raster.image_loss`, BCE + Dice + 0.25 L1 + boundary term).
4. **Priors** (:mod:`.priors`) on the T points: Omega_z on the predicted heights with the
   contact head's probability (ties the head to the physics: contact <=> tip below the paper);
   Omega_len, Omega_revisit and Omega_break on the surrogate's gate read back at the T points
   (the frame nearest each point), i.e. on what actually inks; Omega_vel against the frozen
   Stage IV model's positions when given.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as Fn

from callibench.canvas import Canvas
from callibench.forward.raster import (
    RasterSettings,
    contact_gate,
    decode_contour_torch,
    downsample_coverage,
    image_loss,
    render_contours,
    training_canvas,
)

from .priors import Z_BAND_MM, contact_path_length, omega_break, omega_len, omega_revisit, omega_vel, omega_z

__all__ = ["RealLossWeights", "matrix_to_quat_torch", "frames_at_rate", "default_surrogate", "real_loss"]

#: Longest character the loss renders, frames at 120 Hz (33.3 s; the longest v2 train log is 27.4 s, the
#: longest of the 1,000 cached pseudo-actions 30.3 s).
MAX_FRAMES = 4000


@dataclass(frozen=True)
class RealLossWeights:
    """Weights and constants of eq. 11. The paper gives no values; these are scale choices, not
    tuned (no Stage V run had been made when they were set), each making a gross violation cost
    a noticeable fraction of L_img. Measured on 32 cached Stage IV pseudo-actions with their clean
    font images as targets (128 px; ``data_checks pseudo-check``): L_img 4.77 [4.33, 5.17] (batch
    means), while the priors are small there (Omega_z 0.001, contact-path / skeleton length 1.17,
    Omega_revisit 0.023, Omega_break 0.0014), so on plausible trajectories the image term dominates:

    Attributes:
        lambda_z: Omega_z, mm^-2 (the whole trajectory 1 mm outside its band costs 0.1).
        lambda_len: Omega_len (a contact path 50 % too short costs 0.12 beyond the tolerance).
        lambda_revisit: Omega_revisit (writing a character twice over costs ~0.5).
        lambda_break: Omega_break (flicker every step costs ~1.5 with window 3).
        lambda_vel: Omega_vel, per mm/step (a speed off by 1 mm/step, about the median speed
            of a v2 train log at T = 384, costs 0.15).
        z_band_mm: Omega_z's band (:data:`.priors.Z_BAND_MM`, from the v2 train split).
        len_ratio, len_tol: Omega_len's target L / S and free tolerance. Measured over the 540
            v2 train logs (true trajectory at T = 384 against the skeleton of its scan): median
            0.946, quartiles 0.836 and 1.009, 5-95 % 0.71-1.36.
        revisit_radius_mm, revisit_min_gap: Omega_revisit's neighbourhood (2 mm) and gap (16
            steps, ~0.5 s of a 12 s character). On the v2 train logs the prior is 0.0049 at the
            median, 0.017 at the 95th percentile, 0.14 at most.
        break_window: Omega_break's window, steps (v2 train logs: 0 at the median, 0.016 at
            the 95th percentile, 0.034 at most: their briefest touches are 1-step runs).
        vel_beta_mm: Omega_vel's Smooth L1 beta, mm per step.
        tau_c: contact gate temperature (the renderer's default).
        max_frames: frame cap per character (:data:`MAX_FRAMES`).
    """

    lambda_z: float = 0.1
    lambda_len: float = 1.0
    lambda_revisit: float = 0.5
    lambda_break: float = 0.5
    lambda_vel: float = 0.2
    z_band_mm: tuple[float, float] = Z_BAND_MM
    len_ratio: float = 0.95
    len_tol: float = 0.15
    revisit_radius_mm: float = 2.0
    revisit_min_gap: int = 16
    break_window: int = 3
    vel_beta_mm: float = 0.5
    tau_c: float = 0.05
    max_frames: int = MAX_FRAMES

    def to_dict(self) -> dict:
        d = asdict(self)
        d["z_band_mm"] = list(self.z_band_mm)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RealLossWeights":
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"RealLossWeights: unknown fields {bad} (known: {sorted(known)})")
        d = dict(d)
        if "z_band_mm" in d:
            d["z_band_mm"] = tuple(float(v) for v in d["z_band_mm"])
        return cls(**d)


def matrix_to_quat_torch(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) xyzw with w >= 0, differentiable.

    Of the four algebraically equal forms (each divides by one of 4w^2, 4x^2, 4y^2, 4z^2), the
    one with the largest denominator is taken (chosen without gradient), so the result is
    well-conditioned for every rotation; matches :func:`callibench.geometry.matrix_to_quat`."""
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_quat_torch: expected (..., 3, 3), got {tuple(R.shape)}")
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    four = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    r = torch.sqrt(four.clamp_min(1e-12))  # 2|w|, 2|x|, 2|y|, 2|z|
    # candidates as (x, y, z, w), each exact when its own component is the largest
    cw = torch.stack([m21 - m12, m02 - m20, m10 - m01, r[..., 0] ** 2], -1) / (2 * r[..., 0:1])
    cx = torch.stack([r[..., 1] ** 2, m01 + m10, m02 + m20, m21 - m12], -1) / (2 * r[..., 1:2])
    cy = torch.stack([m01 + m10, r[..., 2] ** 2, m12 + m21, m02 - m20], -1) / (2 * r[..., 2:3])
    cz = torch.stack([m02 + m20, m12 + m21, r[..., 3] ** 2, m10 - m01], -1) / (2 * r[..., 3:4])
    cand = torch.stack([cw, cx, cy, cz], -2)  # (..., 4, 4)
    pick = four.detach().argmax(-1)
    q = cand.gather(-2, pick[..., None, None].expand(*pick.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    sign = torch.where(q[..., 3:4].detach() < 0, -1.0, 1.0).to(q)
    return q * sign


def frames_at_rate(xyz_mm: torch.Tensor, quat: torch.Tensor, duration_s: torch.Tensor, rate_hz: float,
                   max_frames: int = MAX_FRAMES) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """T points uniform over each duration -> frames at ``rate_hz`` (step 1 of the module docstring).

    Args:
        xyz_mm: (B, T, 3); quat: (B, T, 4) unit xyzw; duration_s: (B,) s (no gradient).

    Returns: pos (B, F, 3), quat (B, F, 4), mask (B, F) float, point_frame (B, T) long, the frame
    nearest each of the T points (for reading per-frame quantities back at the points).
    """
    B, T = xyz_mm.shape[:2]
    n = torch.clamp(torch.round(duration_s.detach().to(torch.float64) * rate_hz).long() + 1, 2, int(max_frames))
    F = int(n.max())
    dev, dt = xyz_mm.device, xyz_mm.dtype
    ar = torch.arange(F, device=dev)
    s = (ar[None].to(dt) / (n[:, None] - 1).to(dt)).clamp(max=1.0) * (T - 1)  # point coordinate of each frame
    i0 = s.detach().floor().long().clamp(0, T - 2)
    w = (s - i0.to(dt))[..., None]
    take = lambda x, i: x.gather(1, i[..., None].expand(-1, -1, x.shape[-1]))  # noqa: E731
    pos = take(xyz_mm, i0) * (1 - w) + take(xyz_mm, i0 + 1) * w
    q0, q1 = take(quat, i0), take(quat, i0 + 1)
    flip = torch.where((q0 * q1).sum(-1, keepdim=True).detach() < 0, -1.0, 1.0).to(dt)
    q = q0 * (1 - w) + q1 * flip * w
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    mask = (ar[None] < n[:, None]).to(dt)
    point_frame = torch.round(torch.linspace(0, 1, T, device=dev, dtype=torch.float64)[None] * (n[:, None] - 1).to(torch.float64)).long()
    return pos, q, mask, point_frame


def default_surrogate() -> torch.nn.Module:
    """The committed small contact surrogate, frozen (eval mode, no parameter gradients)."""
    import callibench
    from callibench.forward.surrogate import load_checkpoint

    model, _ = load_checkpoint(Path(callibench.__file__).resolve().parent / "assets" / "surrogate" / "small")
    for p in model.parameters():
        p.requires_grad_(False)
    return model.eval()


_SURROGATE: list[torch.nn.Module] = []


def real_loss(
    xyz_mm: torch.Tensor,
    R: torch.Tensor,
    contact_logit: torch.Tensor,
    duration_s: torch.Tensor,
    target_ink: torch.Tensor,
    canvas: Canvas,
    skeleton_len_mm: torch.Tensor,
    teacher_xyz_mm: torch.Tensor | None,
    weights: RealLossWeights = RealLossWeights(),
    *,
    surrogate: torch.nn.Module | None = None,
    render_px: int = 128,
    settings: RasterSettings | None = None,
    keep: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """L_real of eq. 11 for a batch of predicted whole-character trajectories.

    Args:
        xyz_mm: (B, T, 3) tip positions, mm (paper frame).
        R: (B, T, 3, 3) brush rotations (columns: the brush frame's axes).
        contact_logit: (B, T) the contact head's logits.
        duration_s: (B,) durations, s (sets the frame count; no gradient).
        target_ink: (B, P, P) target coverage in [0, 1] of the cell ``canvas`` (P a multiple of
            ``render_px``, or resized by area).
        canvas: the character cell (its ``size_mm``; its ``px`` must be a multiple of ``render_px``).
        skeleton_len_mm: (B,) skeleton length of each target, mm (:func:`.priors.skeleton_length_mm`).
        teacher_xyz_mm: (B, T, 3) the frozen Stage IV model's positions, or None (no Omega_vel).
        weights: :class:`RealLossWeights`.
        surrogate: the frozen S_psi (default :func:`default_surrogate`, loaded once).
        render_px: render resolution, px.
        settings: renderer settings (default: the renderer's, with ``weights.tau_c``).
        keep: if a dict, receives the tensors ``ink`` (B, render_px, render_px), ``target`` (same),
            ``gate`` (B, F) per frame and ``gate_T`` (B, T) at the points (for figures and checks).

    Returns: (loss scalar tensor, dict of floats: ``loss``, ``img`` and its terms ``bce``,
    ``dice``, ``l1``, ``bd``, the priors ``z``, ``len``, ``revisit``, ``break``, ``vel``, and
    ``contact`` (mean gate over frames), ``frames`` (mean frame count), ``len_ratio`` (mean
    contact-path length / skeleton length)).
    """
    B, T = xyz_mm.shape[:2]
    if xyz_mm.shape != (B, T, 3) or R.shape != (B, T, 3, 3) or contact_logit.shape != (B, T) or duration_s.shape != (B,):
        raise ValueError(f"real_loss: shapes xyz {tuple(xyz_mm.shape)}, R {tuple(R.shape)}, contact_logit "
                         f"{tuple(contact_logit.shape)}, duration {tuple(duration_s.shape)}; want (B, T, 3), (B, T, 3, 3), (B, T), (B,)")
    if target_ink.ndim != 3 or target_ink.shape[0] != B:
        raise ValueError(f"real_loss: target_ink must be (B, P, P) = ({B}, P, P), got {tuple(target_ink.shape)}")
    if surrogate is None:
        if not _SURROGATE:
            _SURROGATE.append(default_surrogate())
        surrogate = _SURROGATE[0]
    settings = settings or RasterSettings(tau_c=weights.tau_c)
    dev = xyz_mm.device
    surrogate = surrogate.to(dev)
    rate = float(surrogate.config.rate_hz)

    quat = matrix_to_quat_torch(R)
    pos_f, quat_f, mask, point_frame = frames_at_rate(xyz_mm, quat, duration_s.to(dev), rate, weights.max_frames)
    out = surrogate(pos_f.float(), quat_f.float())
    gate = contact_gate(out["c"], settings.tau_c) * mask.float()
    contours = decode_contour_torch(out["mu"], out["sigma"], out["F"])
    ink = render_contours(contours, gate, training_canvas(canvas, render_px), settings)

    tgt = target_ink.to(ink)
    if tgt.shape[-1] != render_px:
        tgt = downsample_coverage(tgt, render_px) if tgt.shape[-1] % render_px == 0 else \
            Fn.interpolate(tgt[:, None], (render_px, render_px), mode="area")[:, 0]
    li = image_loss(ink, tgt)

    gate_T = gate.gather(1, point_frame.clamp(max=gate.shape[1] - 1)).to(xyz_mm)
    contact_p = torch.sigmoid(contact_logit).to(xyz_mm)
    xy = xyz_mm[..., :2]
    w = weights
    terms = {
        "z": omega_z(xyz_mm[..., 2], contact_p, w.z_band_mm),
        "len": omega_len(xy, gate_T, skeleton_len_mm.to(xyz_mm), ratio=w.len_ratio, tol=w.len_tol),
        "revisit": omega_revisit(xy, gate_T, radius_mm=w.revisit_radius_mm, min_gap=w.revisit_min_gap),
        "break": omega_break(gate_T, window=w.break_window),
        "vel": omega_vel(xyz_mm, teacher_xyz_mm, beta_mm=w.vel_beta_mm) if teacher_xyz_mm is not None else xyz_mm.sum() * 0.0,
    }
    lam = {"z": w.lambda_z, "len": w.lambda_len, "revisit": w.lambda_revisit, "break": w.lambda_break, "vel": w.lambda_vel}
    loss = li["loss"].to(xyz_mm) + sum(lam[k] * v for k, v in terms.items())
    with torch.no_grad():
        ratio = (contact_path_length(xy, gate_T) / skeleton_len_mm.to(xyz_mm)).mean()
    if keep is not None:
        keep.update(ink=ink, target=tgt, gate=gate, gate_T=gate_T)
    info = {"loss": float(loss.detach()), "img": float(li["loss"].detach())}
    info.update({k: float(li[k].detach()) for k in ("bce", "dice", "l1", "bd")})
    info.update({k: float(v.detach()) for k, v in terms.items()})
    info.update({"contact": float((gate.sum(1) / mask.sum(1)).mean().detach()), "frames": float(mask.sum(1).mean()),
                 "len_ratio": float(ratio)})
    return loss, info
