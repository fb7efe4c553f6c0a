"""CalliMaster's single-stroke predictor g_phi (paper Sec. III-E.1, eqs. 7-8).

Targets (eq. 7). A stroke's poses, after resolving quaternion sign flips
(:func:`callibench.geometry.quat_continuity`, first frame w >= 0), are sampled at M = 48
control poses uniformly in time: C (M, 7) = [x, y, z (mm), qx, qy, qz, qw]. Each channel is
normalised with the training set's mean and standard deviation (:class:`PoseNorm`), giving
C^n, and the target is the lowest K_c = 32 DCT-II coefficients alpha = (Phi^T C^n)[:K_c]
(Phi = :func:`callibench.geometry.dct2_basis`, orthonormal, so Phi[:, :K_c] alpha is the
least-squares low-pass reconstruction of C^n).

Model. A residual convolutional encoder over the stroke image (coverage in [0, 1], plus two
coordinate channels so absolute position in the cell is visible to the convolutions) gives
a grid of feature tokens with learned 2-D position embeddings; a Transformer decoder with
K_c learnable frequency queries cross-attends to them and each query predicts its 7 DCT
coefficients. An extra head predicts the stroke's log duration from the pooled tokens (the
paper does not say how the time base is recovered; the DCT targets carry none).

Decoding. alpha-hat -> inverse DCT -> de-normalise -> quaternion renormalisation -> the
cumulative cubic SE(3) B-spline (:func:`callibench.geometry.se3_bspline_torch`, which
passes exactly through the first and last control pose and approximates the others) at any rate over the predicted duration.

Loss (eq. 8), :func:`action_loss`:
    L_act = mean_{k,c} w_k (alpha-hat - alpha)^2 + 0.2 S(P-hat, P) + 0.2 S(P-hat_xyz, P_xyz)
            + 0.25 S(dP-hat, dP) [+ w_dur S(log d-hat, log d)]
with P the normalised control poses, S the Smooth L1 loss (beta 0.1, normalised units), and
w_k = exp(-k / k0) scaled to mean 1 over the K_c coefficients (low frequencies weigh more, as
the paper asks; k0 = 8). The squared Frobenius norm is taken as a mean over the 32 x 7
entries so that its scale matches the per-element Smooth L1 terms; the duration term is an
addition (weight 0.1).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from callibench.geometry import dct2_basis, normalize_quat, quat_continuity, se3_bspline_torch
from callibench.trajectory import Trajectory

__all__ = [
    "M_CONTROL",
    "K_COEF",
    "N_CH",
    "StrokeDataError",
    "StrokeConfig",
    "PoseNorm",
    "control_poses",
    "dct_targets",
    "coefficient_weights",
    "StrokePredictor",
    "action_loss",
    "controls_from_coefficients",
    "controls_to_trajectory",
    "save_predictor",
    "load_predictor",
    "count_parameters",
]

M_CONTROL = 48
K_COEF = 32
N_CH = 7
CHECKPOINT_VERSION = 1


class StrokeDataError(ValueError):
    """A stroke sample that cannot be used (no ink, fewer than 2 frames, non-finite pose).

    Training loops catch it per sample and count the skip; ``reason`` is a short key for the
    log ("no_ink", "too_short", "non_finite", ...)."""

    def __init__(self, where: str, reason: str, detail: str) -> None:
        super().__init__(f"{where}: {detail}")
        self.where, self.reason = where, reason


@dataclass(frozen=True)
class StrokeConfig:
    """Architecture of g_phi (see ``config.json`` for the named configs).

    Attributes:
        image_px: side of the (square) input image the stroke image is resized to, px.
        widths: channels of the encoder stages; each stage halves the resolution.
        blocks_per_stage: residual blocks per stage.
        d_model: token width of the decoder.
        n_heads, n_layers, dim_ff: Transformer decoder size.
        dropout: decoder dropout.
        m_control, k_coef: M and K_c of eq. 7.
        k0: decay of the low-frequency weights w_k = exp(-k / k0).
    """

    name: str = "small"
    image_px: int = 96
    widths: tuple[int, ...] = (24, 48, 96)
    blocks_per_stage: int = 1
    d_model: int = 96
    n_heads: int = 4
    n_layers: int = 2
    dim_ff: int = 192
    dropout: float = 0.0
    m_control: int = M_CONTROL
    k_coef: int = K_COEF
    k0: float = 8.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "StrokeConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"StrokeConfig: unknown fields {unknown} (known: {sorted(known)})")
        d = dict(d)
        if "widths" in d:
            d["widths"] = tuple(int(w) for w in d["widths"])
        return cls(**d)


@dataclass
class PoseNorm:
    """Per-channel normalisation of control poses: C^n = (C - mean) / std.

    Attributes:
        mean, std: (7,) lists, [x, y, z] mm then [qx, qy, qz, qw]; std floored (1 mm, 0.02).
        log_dur_mean, log_dur_std: mean and std of log(duration / s) of the training strokes.
    """

    mean: list[float] = field(default_factory=lambda: [40.0, 40.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    std: list[float] = field(default_factory=lambda: [15.0, 15.0, 2.0, 0.1, 0.1, 0.1, 0.05])
    log_dur_mean: float = 0.0
    log_dur_std: float = 0.5

    @classmethod
    def fit(cls, controls: np.ndarray, durations: np.ndarray) -> "PoseNorm":
        """From training controls (N, M, 7) and durations (N,) s."""
        c = np.asarray(controls, np.float64).reshape(-1, N_CH)
        floor = np.array([1.0, 1.0, 1.0, 0.02, 0.02, 0.02, 0.02])
        ld = np.log(np.asarray(durations, np.float64))
        return cls(c.mean(0).tolist(), np.maximum(c.std(0), floor).tolist(), float(ld.mean()), float(max(ld.std(), 0.05)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PoseNorm":
        return cls(**d)

    def normalize(self, c: np.ndarray) -> np.ndarray:
        return (np.asarray(c, np.float64) - np.asarray(self.mean)) / np.asarray(self.std)


def control_poses(traj: Trajectory, m: int = M_CONTROL, *, where: str = "stroke") -> tuple[np.ndarray, float]:
    """The stroke's M control poses uniformly in time: ((m, 7) [pos mm, quat xyzw], duration s).

    Quaternion signs are made continuous with the first frame's w >= 0, so the same
    rotation always has the same representative (the normaliser and the DCT need it).

    Raises:
        StrokeDataError: fewer than 2 frames, zero duration, or non-finite poses.
    """
    if len(traj) < 2:
        raise StrokeDataError(where, "too_short", f"a stroke needs at least 2 frames, got {len(traj)}")
    if not (np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat))):
        raise StrokeDataError(where, "non_finite", "the stroke has non-finite poses (NaN or inf)")
    dur = float(traj.t[-1] - traj.t[0])
    if not dur > 0:
        raise StrokeDataError(where, "too_short", f"the stroke lasts {dur} s; it needs a positive duration")
    tr = traj.at_times(np.linspace(traj.t[0], traj.t[-1], m))
    q = quat_continuity(normalize_quat(tr.quat))
    if q[0, 3] < 0:
        q = -q
    return np.concatenate([tr.pos, q], axis=1), dur


def dct_targets(controls_n: np.ndarray, k: int = K_COEF) -> np.ndarray:
    """alpha = (Phi^T C^n)[:k] for normalised controls (..., M, 7) -> (..., k, 7)  (eq. 7)."""
    c = np.asarray(controls_n, np.float64)
    phi = dct2_basis(c.shape[-2], k)
    return np.einsum("mk,...mc->...kc", phi, c)


def coefficient_weights(k: int = K_COEF, k0: float = 8.0) -> np.ndarray:
    """Low-frequency weights w_j = exp(-j / k0), j = 0..k-1, scaled to mean 1: (k,)."""
    w = np.exp(-np.arange(k) / k0)
    return w / w.mean()


# --------------------------------------------------------------------------- model


class _ResBlock(nn.Module):
    """Pre-activation residual block; ``stride`` 2 halves the resolution (1x1 shortcut)."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.n1 = nn.GroupNorm(min(8, cin), cin)
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n2 = nn.GroupNorm(min(8, cout), cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.short = nn.Conv2d(cin, cout, 1, stride, bias=False) if (stride != 1 or cin != cout) else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.c1(Fn.silu(self.n1(x)))
        h = self.c2(Fn.silu(self.n2(h)))
        return self.short(x) + h


class StrokePredictor(nn.Module):
    """g_phi: stroke image -> K_c x 7 DCT coefficients (normalised units) and log duration.

    Args:
        config: architecture.
        norm: control-pose normalisation (stored with the weights).
    """

    def __init__(self, config: StrokeConfig = StrokeConfig(), norm: PoseNorm | None = None) -> None:
        super().__init__()
        self.config = config
        self.norm = norm or PoseNorm()
        w = config.widths
        self.stem = nn.Conv2d(3, w[0], 3, 2, 1)  # image + 2 coordinate channels, /2
        blocks: list[nn.Module] = []
        cin = w[0]
        for i, cout in enumerate(w):
            for b in range(config.blocks_per_stage):
                blocks.append(_ResBlock(cin, cout, 2 if (b == 0 and i > 0) else 1))
                cin = cout
        blocks.append(nn.GroupNorm(min(8, cin), cin))
        self.encoder = nn.Sequential(*blocks)
        side = config.image_px // (2 ** len(w))
        if side < 1 or config.image_px % (2 ** len(w)):
            raise ValueError(f"image_px {config.image_px} must be divisible by 2^{len(w)} (one halving per stage)")
        self.n_tokens = side * side
        self.proj = nn.Linear(cin, config.d_model)
        self.pos_emb = nn.Parameter(torch.randn(1, self.n_tokens, config.d_model) * 0.02)
        self.queries = nn.Parameter(torch.randn(1, config.k_coef, config.d_model) * 0.02)
        layer = nn.TransformerDecoderLayer(
            config.d_model, config.n_heads, config.dim_ff, config.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, config.n_layers)
        self.out_norm = nn.LayerNorm(config.d_model)
        self.head = nn.Linear(config.d_model, N_CH)
        self.dur_head = nn.Sequential(nn.LayerNorm(config.d_model), nn.Linear(config.d_model, 1))
        # Higher frequencies start near zero: the low-pass prior of eq. 7 at initialisation.
        nn.init.zeros_(self.head.bias)
        nn.init.normal_(self.head.weight, std=0.01)
        self.register_buffer("phi", torch.from_numpy(dct2_basis(config.m_control, config.k_coef)).float(), persistent=False)

    def prepare_image(self, image: torch.Tensor) -> torch.Tensor:
        """(B, H, W) or (B, 1, H, W) coverage -> (B, 3, px, px): area-resized + coordinates."""
        x = image[:, None] if image.ndim == 3 else image
        px = self.config.image_px
        if x.shape[-1] != px or x.shape[-2] != px:
            x = Fn.adaptive_avg_pool2d(x, (px, px)) if x.shape[-1] % px == 0 else Fn.interpolate(x, (px, px), mode="area")
        g = torch.linspace(-1.0, 1.0, px, dtype=x.dtype, device=x.device)
        yy, xx = torch.meshgrid(g, g, indexing="ij")
        coords = torch.stack([xx, yy])[None].expand(x.shape[0], -1, -1, -1)
        return torch.cat([x, coords], dim=1)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """Args: image (B, H, W) coverage in [0, 1] (any H = W; resized to ``image_px``).

        Returns: ``alpha`` (B, K_c, 7) normalised DCT coefficients, ``log_dur_n`` (B,)
        normalised log duration, ``controls_n`` (B, M, 7) = Phi alpha (normalised poses).
        """
        f = self.encoder(self.stem(self.prepare_image(image)))  # (B, C, s, s)
        tok = self.proj(f.flatten(2).transpose(1, 2)) + self.pos_emb
        q = self.queries.expand(image.shape[0], -1, -1)
        h = self.out_norm(self.decoder(q, tok))
        alpha = self.head(h)
        log_dur_n = self.dur_head(tok.mean(dim=1))[:, 0]
        return {"alpha": alpha, "log_dur_n": log_dur_n, "controls_n": torch.einsum("mk,bkc->bmc", self.phi, alpha)}

    def decode(self, out: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Model outputs -> (controls (B, M, 7) mm + unit quats, duration (B,) s)."""
        controls = controls_from_coefficients(out["alpha"], self.norm, self.phi)
        dur = torch.exp(out["log_dur_n"] * self.norm.log_dur_std + self.norm.log_dur_mean)
        return controls, dur


def controls_from_coefficients(alpha: torch.Tensor, norm: PoseNorm, phi: torch.Tensor | None = None) -> torch.Tensor:
    """Inverse DCT, de-normalisation and quaternion renormalisation: (B, K, 7) -> (B, M, 7)."""
    if phi is None:
        phi = torch.from_numpy(dct2_basis(M_CONTROL, alpha.shape[-2])).to(alpha)
    cn = torch.einsum("mk,bkc->bmc", phi.to(alpha), alpha)
    c = cn * alpha.new_tensor(norm.std) + alpha.new_tensor(norm.mean)
    q = c[..., 3:]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.cat([c[..., :3], q], dim=-1)


def controls_to_trajectory(controls: np.ndarray | torch.Tensor, duration_s: float, rate_hz: float = 120.0,
                           t0: float = 0.0) -> Trajectory:
    """One stroke's control poses (M, 7) -> a Trajectory at ``rate_hz`` over ``duration_s``
    through the cumulative SE(3) B-spline (both ends included; at least 2 frames)."""
    c = torch.as_tensor(np.asarray(controls, np.float64) if not torch.is_tensor(controls) else controls.detach().double())
    n = max(2, int(round(duration_s * rate_hz)) + 1)
    tau = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    p, q = se3_bspline_torch(c[:, :3], c[:, 3:], tau * (c.shape[0] - 1))
    return Trajectory(t0 + tau.numpy() * duration_s, p.numpy(), q.numpy())


# --------------------------------------------------------------------------- loss


def _smooth_l1(a: torch.Tensor, b: torch.Tensor, beta: float) -> torch.Tensor:
    return Fn.smooth_l1_loss(a, b, beta=beta)


def action_loss(
    out: dict[str, torch.Tensor],
    alpha: torch.Tensor,
    controls_n: torch.Tensor,
    log_dur_n: torch.Tensor | None = None,
    *,
    k0: float = 8.0,
    beta: float = 0.1,
    w_dur: float = 0.1,
) -> dict[str, torch.Tensor]:
    """L_act of eq. 8 (see the module docstring for the exact form).

    Args:
        out: :meth:`StrokePredictor.forward` outputs.
        alpha: (B, K_c, 7) target coefficients; controls_n: (B, M, 7) target normalised poses.
        log_dur_n: (B,) target normalised log duration, or None to leave the term out.

    Returns: dict with ``loss`` and the terms ``coef``, ``pose``, ``xyz``, ``diff``, ``dur``.
    """
    w = torch.from_numpy(coefficient_weights(alpha.shape[-2], k0)).to(alpha)
    coef = (w[None, :, None] * (out["alpha"] - alpha) ** 2).mean()
    p_hat, p = out["controls_n"], controls_n
    pose = _smooth_l1(p_hat, p, beta)
    xyz = _smooth_l1(p_hat[..., :3], p[..., :3], beta)
    diff = _smooth_l1(p_hat[:, 1:] - p_hat[:, :-1], p[:, 1:] - p[:, :-1], beta)
    dur = _smooth_l1(out["log_dur_n"], log_dur_n, beta) if log_dur_n is not None else coef * 0.0
    loss = coef + 0.2 * pose + 0.2 * xyz + 0.25 * diff + w_dur * dur
    return {"loss": loss, "coef": coef, "pose": pose, "xyz": xyz, "diff": diff, "dur": dur}


# --------------------------------------------------------------------------- checkpoints


def save_predictor(path: str | Path, model: StrokePredictor, info: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` + ``config.json`` (model config, normalisation, ``info``)."""
    from safetensors.torch import save_file

    from callibench.atomic import atomic_write_text

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {"version": CHECKPOINT_VERSION, "model": model.config.to_dict(), "normalization": model.norm.to_dict(), **info}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    tmp = path / "model.safetensors.tmp"
    save_file(state, str(tmp), metadata={"config": json.dumps(cfg["model"], sort_keys=True)})
    tmp.replace(path / "model.safetensors")
    atomic_write_text(path / "config.json", json.dumps(cfg, indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    return path


def load_predictor(path: str | Path, expect: StrokeConfig | None = None) -> tuple[StrokePredictor, dict[str, Any]]:
    """Load a folder written by :func:`save_predictor` (model in eval mode, config dict).

    Raises ValueError naming the differing fields when ``expect`` is given and the stored
    model config differs, or when the stored config does not match the weights."""
    from safetensors.torch import load_file

    path = Path(path)
    f = path / "config.json"
    if not f.is_file():
        raise FileNotFoundError(f"{path}: no config.json; a g_phi checkpoint folder holds config.json and model.safetensors")
    cfg = json.loads(f.read_text("utf-8"))
    if cfg.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{f}: field 'version' is {cfg.get('version')!r}, this code reads {CHECKPOINT_VERSION}")
    conf = StrokeConfig.from_dict(cfg["model"])
    if expect is not None and conf != expect:
        a, b = conf.to_dict(), expect.to_dict()
        diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
        raise ValueError(f"{f}: model config differs from the requested one in {diff} (stored, requested)")
    model = StrokePredictor(conf, PoseNorm.from_dict(cfg["normalization"]))
    state = load_file(str(path / "model.safetensors"))
    missing, unexpected = model.load_state_dict(state, strict=False)
    bad_shape = [k for k, v in state.items() if k in model.state_dict() and model.state_dict()[k].shape != v.shape]
    if missing or unexpected or bad_shape:
        raise ValueError(f"{path}: weights do not match the config (missing {missing}, unexpected {unexpected}, shapes {bad_shape})")
    model.eval()
    return model, cfg


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))

