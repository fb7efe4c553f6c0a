"""The neural contact simulator S_psi (paper Sec. III-D.2): a 6-DoF trajectory -> contact
states C_t = (c_t, mu_t, sigma_t, F_t) frame by frame, with residual Mamba blocks.

Input features per frame (11 numbers), s_t = [x^n, y^n, z^n, q_t, v^n_t, |v^n_t|]:

* (x, y, z)^n = (p_t - pos_center) / pos_scale, per axis; p_t the tip position in mm.
* q_t the unit quaternion (x, y, z, w), the whole sequence's sign flipped so that the first
  frame has w >= 0 (q and -q are the same rotation; the network should not see the choice).
* v^n_t = (p_t - p_{t-1}) / vel_scale per axis (v_0 = 0), |v^n_t| its Euclidean norm.

v_t is a per-frame difference, so the surrogate is tied to one frame rate, ``rate_hz``
(stored with the model); trajectories are resampled to it first. The normalisation
constants (``Normalization``: means and standard deviations of the training trajectories'
positions and per-frame steps, in mm and mm/frame, floored at 1 mm and 0.01 mm/frame) are
stored in the checkpoint.

Outputs per frame: the contact logit, mu = p_xy + mu_scale_mm * head (the footprint lies
near the tip, so the head predicts an offset in units of ``mu_scale_mm``), sigma =
softplus(head) mm (positive), F (64,) unconstrained.

Loss, eq. (4): BCE on the contact logit over all frames, plus on contact frames only the
Smooth L1 of F, mu and sigma (see :func:`surrogate_loss`).

Checkpoints: a folder with ``model.safetensors`` (weights; its metadata repeats the JSON
config) and ``config.json`` (model config, normalisation, rate, data hash, brush
parameters, training summary).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from ..contact import F_DIM, ContactStates
from .mamba import ResidualMambaBlock

__all__ = [
    "SurrogateConfig",
    "CONFIGS",
    "Normalization",
    "ContactSurrogate",
    "surrogate_features",
    "surrogate_loss",
    "save_checkpoint",
    "load_checkpoint",
    "N_FEATURES",
]

N_FEATURES = 11
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class SurrogateConfig:
    """Architecture of S_psi.

    Attributes:
        name: config name ("small" or "paper" for the built-in ones).
        d_model: hidden size of the residual stream (paper: 192).
        n_blocks: residual Mamba blocks (paper: 6).
        d_state: SSM state size per channel.
        d_conv: causal conv kernel, frames.
        expand: Mamba inner expansion.
        chunk: scan chunk length, frames.
        rate_hz: the frame rate the surrogate works at, Hz.
        mu_scale_mm: unit of the predicted centroid offset from the tip, mm.
    """

    name: str = "small"
    d_model: int = 48
    n_blocks: int = 2
    d_state: int = 16
    d_conv: int = 4
    expand: int = 2
    chunk: int = 32
    rate_hz: float = 120.0
    mu_scale_mm: float = 5.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SurrogateConfig":
        return cls(**d)


CONFIGS: dict[str, SurrogateConfig] = {
    "small": SurrogateConfig(name="small", d_model=48, n_blocks=2),
    "paper": SurrogateConfig(name="paper", d_model=192, n_blocks=6),
}


@dataclass
class Normalization:
    """Feature normalisation constants (see module docstring).

    Attributes:
        pos_center: (3,) mm. pos_scale: (3,) mm. vel_scale: (3,) mm per frame.
    """

    pos_center: list[float] = field(default_factory=lambda: [40.0, 40.0, 5.0])
    pos_scale: list[float] = field(default_factory=lambda: [20.0, 20.0, 5.0])
    vel_scale: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.2])

    @classmethod
    def fit(cls, pos: np.ndarray, mask: np.ndarray) -> "Normalization":
        """Means and standard deviations from padded trajectories pos (N, T, 3) mm at the
        surrogate's rate, ``mask`` (N, T) bool marking real frames."""
        p = pos[mask]
        step = np.diff(pos, axis=1)[mask[:, 1:] & mask[:, :-1]]
        return cls(
            pos_center=p.mean(axis=0).tolist(),
            pos_scale=np.maximum(p.std(axis=0), 1.0).tolist(),
            vel_scale=np.maximum(step.std(axis=0), 0.01).tolist(),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Normalization":
        return cls(**{k: [float(x) for x in v] for k, v in d.items()})


def surrogate_features(pos: torch.Tensor, quat: torch.Tensor, norm: Normalization) -> torch.Tensor:
    """Input features s_t (B, T, 11) from tip positions pos (B, T, 3) mm and quaternions
    quat (B, T, 4) xyzw at the surrogate's rate. Differentiable w.r.t. both."""
    c = pos.new_tensor(norm.pos_center)
    s = pos.new_tensor(norm.pos_scale)
    vs = pos.new_tensor(norm.vel_scale)
    pn = (pos - c) / s
    v = torch.cat([torch.zeros_like(pos[:, :1]), pos[:, 1:] - pos[:, :-1]], dim=1) / vs
    speed = torch.sqrt((v * v).sum(-1, keepdim=True) + 1e-12)
    with torch.no_grad():
        sign = torch.where(quat[:, :1, 3:4] < 0, -1.0, 1.0).to(quat.dtype)
    return torch.cat([pn, quat * sign, v, speed], dim=-1)


class ContactSurrogate(nn.Module):
    """S_psi: trajectories -> per-frame contact states.

    Args:
        config: architecture.
        norm: feature normalisation.
    """

    def __init__(self, config: SurrogateConfig = CONFIGS["small"], norm: Normalization | None = None) -> None:
        super().__init__()
        self.config = config
        self.norm = norm or Normalization()
        d = config.d_model
        self.embed = nn.Linear(N_FEATURES, d)
        self.blocks = nn.ModuleList(
            ResidualMambaBlock(d, d_state=config.d_state, d_conv=config.d_conv, expand=config.expand, chunk=config.chunk)
            for _ in range(config.n_blocks)
        )
        self.out_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, 1 + 2 + 1 + F_DIM)

    def forward(self, pos: torch.Tensor, quat: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predict contact states.

        Args:
            pos: (B, T, 3) tip positions, mm, at ``config.rate_hz``.
            quat: (B, T, 4) unit quaternions xyzw.

        Returns:
            dict with ``logit`` (B, T) contact logit, ``c`` (B, T) = sigmoid(logit),
            ``mu`` (B, T, 2) mm, ``sigma`` (B, T) mm > 0, ``F`` (B, T, 64).
        """
        x = self.embed(surrogate_features(pos, quat, self.norm))
        for blk in self.blocks:
            x = blk(x)
        # One split, not four slices: its backward concatenates the parts' gradients once instead of
        # filling a zero (B, T, 68) gradient per slice.
        logit, off, s, F = torch.split(self.head(self.out_norm(x)), [1, 2, 1, F_DIM], dim=-1)
        logit = logit.squeeze(-1)
        mu = pos[..., :2] + self.config.mu_scale_mm * off
        sigma = Fn.softplus(s.squeeze(-1))
        return {"logit": logit, "c": torch.sigmoid(logit), "mu": mu, "sigma": sigma, "F": F}

    @torch.no_grad()
    def predict_states(self, pos: np.ndarray, quat: np.ndarray) -> ContactStates:
        """One trajectory (T, 3) mm, (T, 4) xyzw at ``config.rate_hz`` -> ContactStates with c
        the predicted probability (mu, sigma, F predicted for every frame)."""
        out = self(torch.as_tensor(pos, dtype=torch.float32)[None], torch.as_tensor(quat, dtype=torch.float32)[None])
        return ContactStates(
            out["c"][0].double().numpy(), out["mu"][0].double().numpy(), out["sigma"][0].double().numpy(), out["F"][0].double().numpy()
        )


def surrogate_loss(
    out: dict[str, torch.Tensor],
    target: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    beta_F: float = 0.02,
    beta_mm: float = 0.1,
) -> dict[str, torch.Tensor]:
    """Eq. (4): BCE(c_hat, c) + c [S(F_hat, F) + S(mu_hat, mu) + S(sigma_hat, sigma)].

    Args:
        out: the model's output dict.
        target: (B, T, 68) packed teacher states [c, mu_x, mu_y, sigma, F_0..F_63].
        mask: (B, T) bool of real (not padded) frames; None = all.
        beta_F: Smooth L1 transition point for F (dimensionless; |F| <= 1, so the default
            torch value 1 would make the F term purely quadratic and tiny).
        beta_mm: Smooth L1 transition point for mu and sigma, mm.

    Returns:
        dict with ``loss`` and ``bce``, ``F``, ``mu``, ``sigma`` (scalars). BCE is the mean
        over real frames; each geometry term is the Smooth L1 summed over the quantity's
        components (64, 2, 1) and averaged over real contact frames.
    """
    if mask is None:
        mask = torch.ones(target.shape[:2], dtype=torch.bool, device=target.device)
    c = target[..., 0]
    m = mask.to(target.dtype)
    bce = (Fn.binary_cross_entropy_with_logits(out["logit"], c, reduction="none") * m).sum() / m.sum().clamp_min(1)
    on = (c > 0.5) & mask
    n_on = on.sum().clamp_min(1)

    def s(pred: torch.Tensor, tgt: torch.Tensor, beta: float) -> torch.Tensor:
        # Sum over components and contact frames, divided by the number of contact frames.
        return Fn.smooth_l1_loss(pred[on], tgt[on], reduction="sum", beta=beta) / n_on

    lF = s(out["F"], target[..., 4:], beta_F)
    lmu = s(out["mu"], target[..., 1:3], beta_mm)
    lsig = s(out["sigma"], target[..., 3], beta_mm)
    return {"loss": bce + lF + lmu + lsig, "bce": bce, "F": lF, "mu": lmu, "sigma": lsig}


def save_checkpoint(path: str | Path, model: ContactSurrogate, info: dict[str, Any] | None = None) -> Path:
    """Write ``model.safetensors`` and ``config.json`` under the folder ``path``.

    ``info`` (JSON-serialisable: data hash, brush parameters, training summary) is stored in
    config.json next to the model config and normalisation.
    """
    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {
        "version": CHECKPOINT_VERSION,
        "model": model.config.to_dict(),
        "normalization": model.norm.to_dict(),
        **(info or {}),
    }
    text = json.dumps(cfg, indent=2, sort_keys=True, ensure_ascii=False)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(path / "model.safetensors"), metadata={"config": json.dumps(cfg, sort_keys=True)})
    (path / "config.json").write_text(text + "\n", encoding="utf-8")
    return path


def load_checkpoint(path: str | Path) -> tuple[ContactSurrogate, dict[str, Any]]:
    """Load a checkpoint folder written by :func:`save_checkpoint`: (model in eval mode, config dict)."""
    from safetensors.torch import load_file

    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{path}: no config.json; a surrogate checkpoint folder holds config.json and model.safetensors")
    cfg = json.loads(cfg_file.read_text(encoding="utf-8"))
    if cfg.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{cfg_file}: checkpoint version {cfg.get('version')!r}, this callibench reads {CHECKPOINT_VERSION}")
    model = ContactSurrogate(SurrogateConfig.from_dict(cfg["model"]), Normalization.from_dict(cfg["normalization"]))
    model.load_state_dict(load_file(str(path / "model.safetensors")))
    model.eval()
    return model, cfg
