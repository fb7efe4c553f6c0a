"""CalliMaster's whole-character predictor f_theta (paper Sec. III-E.2, eq. 10).

Input. ``X = [I, S, D]`` (:func:`callibench.data.fontdata.features.image_features`) of the
character image area-resized to ``image_px`` (3 channels; ``inputs="i"`` keeps the ink channel
only, the "w/o multi-input" ablation of Table V).

Encoder. ConvNeXt V2-style (Woo et al. 2023): a 4 x 4 stride-4 patchify stem with LayerNorm,
then stages of blocks ``x + pw2(GRN(GELU(pw1(LN(dw7x7(x))))))`` (depthwise 7 x 7 convolution,
LayerNorm over channels, pointwise MLP with ratio 4 and global response normalisation
GRN(x) = gamma * (x * N(x)) + beta + x, N(x) = ||x||_spatial / mean_c ||x||_spatial), a
LayerNorm + 2 x 2 stride-2 convolution between stages.

FPN (Lin et al. 2017). Lateral 1 x 1 convolutions to ``d_model`` and a top-down pathway
(nearest upsampling + add, 3 x 3 smoothing). The coarsest level is the *structural memory*
(global stroke relationships); level ``detail_level`` (a finer one) is the *detail memory*
(local shape). Both are flattened to tokens with fixed 2-D sine position codes and a learned
per-memory embedding, and concatenated: every decoder layer cross-attends to both.

Decoder. ``nn.TransformerDecoder`` (pre-norm) with T = 384 learned temporal queries (plus a
fixed 1-D sine code of t). Heads per query: ``u`` (9 = x, y, z and the 6-D rotation, in
normalised units, see :class:`UNorm`), a contact logit, 4 writing-phase logits
(``PHASES`` of pseudo.py: air, press, write, lift); one head on the pooled structural memory
predicts the normalised log duration.

Position head (``CharConfig.position``). ``"linear"`` (the default, every checkpoint before
session 5): x, y come out of the linear ``u`` head like the other channels. ``"anchored"``: a
spatially anchored soft-argmax (:class:`SoftArgmaxAnchor`): each query's attention over the
detail memory's token grid (its own query/key projections) gives an expected grid position, plus
a learned offset of at most ``anchor_offset_cells`` grid cells (tanh); the xy channels of ``u``
are that position, in mm of the 80 mm cell, normalised like the targets. Positions then land
where a query attends, i.e. on the image's features, rather than having to be regressed from
the query's content.

Decoding. ``u * std + mean`` -> xyz mm; the 6-D part -> rotation matrices by Gram–Schmidt
(:func:`rot6d_to_matrix_torch`, the torch twin of :func:`callibench.geometry.rot6d_to_matrix`,
columns b1, b2, b3); contact probability sigmoid(logit); duration exp(log-duration) s.
``output="centerline"`` (the "w/o 6-DoF" ablation) predicts the 3 position channels only;
its rotation is the identity (brush upright).

Loss (eq. 10), :func:`sup_loss`, S = Smooth L1 (beta 0.1 in normalised units):
    L_sup = S(u^, u) + S(u^_xyz, u_xyz) + S(u^_rho, u_rho) + 0.5 S(D u^, D u) + 0.25 S(D2 u^, D2 u)
            + 0.1 L_contact + 0.1 L_seg  [+ w_dur S(log d^, log d)]
with D / D2 first / second differences along t, L_contact the binary cross-entropy of the
contact logits, L_seg the cross-entropy of the phase logits; the duration term (weight 0.1) is
an addition (eq. 10 has no time base).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

__all__ = [
    "T_POINTS",
    "N_U",
    "N_PHASES",
    "CharConfig",
    "POSITION_HEADS",
    "SoftArgmaxAnchor",
    "UNorm",
    "GRN",
    "ConvNeXtBlock",
    "ConvNeXtEncoder",
    "FPN",
    "CharacterPredictor",
    "rot6d_to_matrix_torch",
    "sup_loss",
    "prepare_input",
    "save_character",
    "load_character",
    "CharCheckpointError",
    "count_parameters",
]

T_POINTS = 384
N_U = 9
N_PHASES = 4
CHECKPOINT_VERSION = 1
POSITION_HEADS = ("linear", "anchored")
CELL_MM = 80.0  # side of the cell the action frame is in (DEFAULT_CANVAS), mm


@dataclass(frozen=True)
class CharConfig:
    """Architecture of f_theta (named configs in ``config.json``, section ``"character"``).

    Attributes:
        name: config name ("small", "paper", ...), recorded with the weights.
        image_px: side of the square input, px (the image is area-resized to it).
        inputs: "isd" (X = [I, S, D], 3 channels) or "i" (ink only; Table V "w/o mi").
        output: "6dof" (u = xyz + 6-D rotation) or "centerline" (xyz only; Table V "w/o 6-DoF").
        widths: channels of the encoder stages (the stem gives widths[0] at image_px / 4).
        depths: ConvNeXt blocks per stage.
        d_model: width of the FPN, the memories and the decoder.
        detail_level: FPN level used as the detail memory (0 = finest, stride 4).
        n_heads, n_layers, dim_ff, dropout: the Transformer decoder.
        T: temporal queries (384 in the paper; kept in every config).
        position: the x, y head (module docstring): "linear" (u head, the default) or
            "anchored" (soft-argmax over the detail memory's token grid + a small offset).
        anchor_offset_cells: the anchored head's largest offset, in detail-grid cells.
    """

    name: str = "small"
    image_px: int = 128
    inputs: str = "isd"
    output: str = "6dof"
    widths: tuple[int, ...] = (16, 32, 64, 128)
    depths: tuple[int, ...] = (1, 1, 1, 1)
    d_model: int = 64
    detail_level: int = 1
    n_heads: int = 4
    n_layers: int = 2
    dim_ff: int = 128
    dropout: float = 0.0
    T: int = T_POINTS
    position: str = "linear"
    anchor_offset_cells: float = 1.0

    def __post_init__(self) -> None:
        if self.inputs not in ("isd", "i"):
            raise ValueError(f"CharConfig.inputs must be 'isd' or 'i', got {self.inputs!r}")
        if self.output not in ("6dof", "centerline"):
            raise ValueError(f"CharConfig.output must be '6dof' or 'centerline', got {self.output!r}")
        if len(self.widths) != len(self.depths) or not self.widths:
            raise ValueError(f"CharConfig: widths {self.widths} and depths {self.depths} need the same non-zero length")
        if not 0 <= self.detail_level < len(self.widths) - 1:
            raise ValueError(f"CharConfig.detail_level must be in [0, {len(self.widths) - 2}], got {self.detail_level}")
        stride = 4 * 2 ** (len(self.widths) - 1)
        if self.image_px % stride:
            raise ValueError(f"CharConfig.image_px {self.image_px} must be divisible by {stride} (stem 4, then /2 per stage)")
        if self.position not in POSITION_HEADS:
            raise ValueError(f"CharConfig.position must be one of {POSITION_HEADS}, got {self.position!r}")
        if not self.anchor_offset_cells >= 0:
            raise ValueError(f"CharConfig.anchor_offset_cells must be >= 0, got {self.anchor_offset_cells}")
        if self.d_model % self.n_heads:
            raise ValueError(f"CharConfig.d_model {self.d_model} must be divisible by n_heads {self.n_heads}")

    @property
    def in_channels(self) -> int:
        return 3 if self.inputs == "isd" else 1

    @property
    def u_channels(self) -> int:
        return N_U if self.output == "6dof" else 3

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["widths"], d["depths"] = list(self.widths), list(self.depths)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CharConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"CharConfig: unknown fields {unknown} (known: {sorted(known)})")
        d = dict(d)
        for k in ("widths", "depths"):
            if k in d:
                d[k] = tuple(int(w) for w in d[k])
        return cls(**d)


@dataclass
class UNorm:
    """Per-channel normalisation of actions, fitted on the training set: u_n = (u - mean) / std.

    Attributes:
        mean, std: (9,) lists, [x, y, z] mm then the 6-D rotation; std floored (1 mm, 0.02).
        log_dur_mean, log_dur_std: mean and std of log(duration / s).
    """

    mean: list[float] = field(default_factory=lambda: [40.0, 40.0, 5.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    std: list[float] = field(default_factory=lambda: [15.0, 15.0, 5.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
    log_dur_mean: float = 1.0
    log_dur_std: float = 0.5

    @classmethod
    def fit(cls, u: np.ndarray, durations: np.ndarray) -> "UNorm":
        """From training actions u (N, T, 9) and durations (N,) s."""
        c = np.asarray(u, np.float64).reshape(-1, N_U)
        floor = np.array([1.0, 1.0, 1.0] + [0.02] * 6)
        ld = np.log(np.asarray(durations, np.float64))
        return cls(c.mean(0).tolist(), np.maximum(c.std(0), floor).tolist(), float(ld.mean()), float(max(ld.std(), 0.05)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "UNorm":
        return cls(**d)

    def normalize(self, u: np.ndarray) -> np.ndarray:
        return ((np.asarray(u, np.float64) - np.asarray(self.mean)) / np.asarray(self.std)).astype(np.float32)

    def normalize_log_dur(self, durations: np.ndarray) -> np.ndarray:
        return ((np.log(np.asarray(durations, np.float64)) - self.log_dur_mean) / self.log_dur_std).astype(np.float32)


# --------------------------------------------------------------------------- encoder


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channel axis of (B, C, H, W)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class GRN(nn.Module):
    """Global response normalisation (ConvNeXt V2, eq. 1-3) on channels-last (B, H, W, C):
    G = ||x||_2 over (H, W) per channel; N = G / (mean_C G + eps); out = gamma (x N) + beta + x."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(1, 1, 1, dim))
        self.beta = nn.Parameter(torch.zeros(1, 1, 1, dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = torch.norm(x, p=2, dim=(1, 2), keepdim=True)
        n = g / (g.mean(dim=-1, keepdim=True) + self.eps)
        return self.gamma * (x * n) + self.beta + x


class ConvNeXtBlock(nn.Module):
    """ConvNeXt V2 block: dw 7x7 -> LN -> Linear(4C) -> GELU -> GRN -> Linear(C), residual."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dw = nn.Conv2d(dim, dim, 7, padding=3, groups=dim)
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.pw1 = nn.Linear(dim, 4 * dim)
        self.grn = GRN(4 * dim)
        self.pw2 = nn.Linear(4 * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.dw(x).permute(0, 2, 3, 1)
        h = self.pw2(self.grn(Fn.gelu(self.pw1(self.norm(h)))))
        return x + h.permute(0, 3, 1, 2)


class ConvNeXtEncoder(nn.Module):
    """Stem (4x4/4 + LN) and stages of :class:`ConvNeXtBlock` with LN + 2x2/2 downsampling between.

    ``forward(x, keep=None)`` returns the list of stage outputs, finest first, (B, widths[i],
    P / 4 / 2^i, P / 4 / 2^i). ``keep`` (B, 1, h, w) of {0, 1} at any grid dividing the stem
    grid is the MAE visibility mask: masked positions are zeroed after the stem and after every
    block (the dense form of ConvNeXt V2's sparse-convolution FCMAE), so no information leaks
    from masked patches through the 7x7 convolutions.
    """

    def __init__(self, in_ch: int, widths: tuple[int, ...], depths: tuple[int, ...]) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(in_ch, widths[0], 4, 4), LayerNorm2d(widths[0], eps=1e-6))
        self.down = nn.ModuleList(
            nn.Sequential(LayerNorm2d(widths[i - 1], eps=1e-6), nn.Conv2d(widths[i - 1], widths[i], 2, 2))
            for i in range(1, len(widths))
        )
        self.stages = nn.ModuleList(nn.ModuleList(ConvNeXtBlock(w) for _ in range(d)) for w, d in zip(widths, depths))

    @staticmethod
    def _mask(h: torch.Tensor, keep: torch.Tensor | None) -> torch.Tensor:
        if keep is None:
            return h
        k = keep if keep.shape[-1] == h.shape[-1] else Fn.interpolate(keep, size=h.shape[-2:], mode="nearest")
        return h * k

    def forward(self, x: torch.Tensor, keep: torch.Tensor | None = None) -> list[torch.Tensor]:
        feats = []
        h = self._mask(self.stem(x), keep)
        for i, blocks in enumerate(self.stages):
            if i > 0:
                h = self._mask(self.down[i - 1](h), keep)
            for b in blocks:
                h = self._mask(b(h), keep)
            feats.append(h)
        return feats


class FPN(nn.Module):
    """Feature pyramid: lateral 1x1 to ``d``, top-down nearest upsampling + add, 3x3 smoothing."""

    def __init__(self, widths: tuple[int, ...], d: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(w, d, 1) for w in widths)
        self.smooth = nn.ModuleList(nn.Conv2d(d, d, 3, padding=1) for _ in widths)

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        lat = [lc(f) for lc, f in zip(self.lateral, feats)]
        out = [lat[-1]]
        for i in range(len(lat) - 2, -1, -1):
            out.insert(0, lat[i] + Fn.interpolate(out[0], size=lat[i].shape[-2:], mode="nearest"))
        return [s(o) for s, o in zip(self.smooth, out)]


def _sine_2d(h: int, w: int, d: int) -> torch.Tensor:
    """Fixed 2-D sine position code (h*w, d): half the channels for y, half for x."""
    q = d // 4
    freq = 1.0 / (10000 ** (torch.arange(q, dtype=torch.float32) / q))
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    ay, ax = ys.reshape(-1, 1) * freq, xs.reshape(-1, 1) * freq
    pe = torch.cat([ay.sin(), ay.cos(), ax.sin(), ax.cos()], dim=1)
    return Fn.pad(pe, (0, d - pe.shape[1]))


def _sine_1d(n: int, d: int) -> torch.Tensor:
    half = d // 2
    freq = 1.0 / (10000 ** (torch.arange(half, dtype=torch.float32) / half))
    a = torch.arange(n, dtype=torch.float32)[:, None] * freq
    return Fn.pad(torch.cat([a.sin(), a.cos()], dim=1), (0, d - 2 * half))


def rot6d_to_matrix_torch(r6: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Gram–Schmidt (Zhou et al. 2019), the torch twin of :func:`callibench.geometry.rot6d_to_matrix`:
    r6 (..., 6) = [a1, a2] -> (..., 3, 3) with columns b1 = a1/|a1|, b2 = unit(a2 - (b1.a2) b1), b3 = b1 x b2."""
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2p = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2p / a2p.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


class SoftArgmaxAnchor(nn.Module):
    """Spatially anchored positions: query states h (B, T, d) attend over the detail tokens
    (B, side*side, d, row-major from the image's top-left) with their own projections; the
    attention-weighted mean of the token centres plus ``offset_cells`` x tanh(linear(h)) grid cells
    is the position, a cell fraction (B, T, 2) with x right and y up (the paper frame): the token
    of row r, column c has centre ((c + 0.5) / side, 1 - (r + 0.5) / side)."""

    def __init__(self, d: int, side: int, offset_cells: float = 1.0) -> None:
        super().__init__()
        self.side, self.offset_cells = side, float(offset_cells)
        self.q, self.k = nn.Linear(d, d), nn.Linear(d, d)
        self.offset = nn.Linear(d, 2)
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)
        r, c = torch.meshgrid(torch.arange(side, dtype=torch.float32), torch.arange(side, dtype=torch.float32), indexing="ij")
        grid = torch.stack([(c.reshape(-1) + 0.5) / side, 1.0 - (r.reshape(-1) + 0.5) / side], dim=-1)
        self.register_buffer("grid", grid, persistent=False)

    def forward(self, h: torch.Tensor, detail: torch.Tensor) -> torch.Tensor:
        if detail.shape[1] != self.side**2:
            raise ValueError(f"SoftArgmaxAnchor: {detail.shape[1]} detail tokens, expected {self.side}^2")
        att = torch.softmax(self.q(h) @ self.k(detail).transpose(1, 2) / math.sqrt(h.shape[-1]), dim=-1)
        return att @ self.grid + torch.tanh(self.offset(h)) * (self.offset_cells / self.side)


class CharacterPredictor(nn.Module):
    """f_theta: X (B, C, P, P) -> per-point actions, contact, phase and duration (module docstring)."""

    def __init__(self, config: CharConfig = CharConfig(), norm: UNorm | None = None) -> None:
        super().__init__()
        self.config = c = config
        self.norm = norm or UNorm()
        self.encoder = ConvNeXtEncoder(c.in_channels, c.widths, c.depths)
        self.fpn = FPN(c.widths, c.d_model)
        s0 = c.image_px // 4
        sides = [s0 // 2**i for i in range(len(c.widths))]
        self.register_buffer("pe_detail", _sine_2d(sides[c.detail_level], sides[c.detail_level], c.d_model), persistent=False)
        self.register_buffer("pe_struct", _sine_2d(sides[-1], sides[-1], c.d_model), persistent=False)
        self.register_buffer("pe_time", _sine_1d(c.T, c.d_model), persistent=False)
        self.mem_emb = nn.Parameter(torch.randn(2, c.d_model) * 0.02)  # 0 = structural, 1 = detail
        self.mem_norm = nn.LayerNorm(c.d_model)
        self.queries = nn.Parameter(torch.randn(1, c.T, c.d_model) * 0.02)
        layer = nn.TransformerDecoderLayer(c.d_model, c.n_heads, c.dim_ff, c.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, c.n_layers)
        self.out_norm = nn.LayerNorm(c.d_model)
        self.u_head = nn.Linear(c.d_model, c.u_channels)
        self.contact_head = nn.Linear(c.d_model, 1)
        self.phase_head = nn.Linear(c.d_model, N_PHASES)
        self.dur_head = nn.Sequential(nn.LayerNorm(c.d_model), nn.Linear(c.d_model, 1))
        nn.init.normal_(self.u_head.weight, std=0.01)
        nn.init.zeros_(self.u_head.bias)
        if c.position == "anchored":
            self.anchor = SoftArgmaxAnchor(c.d_model, sides[c.detail_level], c.anchor_offset_cells)

    def memories(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(structural tokens (B, n_s, d), detail tokens (B, n_d, d)), position-coded."""
        p = self.fpn(self.encoder(x))
        st = p[-1].flatten(2).transpose(1, 2) + self.pe_struct + self.mem_emb[0]
        dt = p[self.config.detail_level].flatten(2).transpose(1, 2) + self.pe_detail + self.mem_emb[1]
        return st, dt

    def query_states(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The decoder's output per query: (structural tokens (B, n_s, d), h (B, T, d), the
        normalised detail tokens (B, n_d, d) that the anchored position head attends over)."""
        st, dt = self.memories(x)
        mem = self.mem_norm(torch.cat([st, dt], dim=1))
        q = (self.queries + self.pe_time).expand(x.shape[0], -1, -1)
        return st, self.out_norm(self.decoder(q, mem)), mem[:, st.shape[1]:]

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Args: x (B, C, P, P) from :func:`prepare_input`.

        Returns: ``u`` (B, T, 9) normalised actions (output "centerline": (B, T, 3)),
        ``contact_logit`` (B, T), ``phase_logit`` (B, T, 4), ``log_duration`` (B,) normalised.
        """
        c = self.config
        if x.ndim != 4 or x.shape[1] != c.in_channels or x.shape[-1] != c.image_px or x.shape[-2] != c.image_px:
            raise ValueError(f"CharacterPredictor: input must be (B, {c.in_channels}, {c.image_px}, {c.image_px}), got {tuple(x.shape)}")
        st, h, detail = self.query_states(x)
        u = self.u_head(h)
        if c.position == "anchored":
            xy = self.anchor(h, detail) * CELL_MM
            mean, std = u.new_tensor(self.norm.mean[:2]), u.new_tensor(self.norm.std[:2])
            u = torch.cat([(xy - mean) / std, u[..., 2:]], dim=-1)
        return {"u": u, "contact_logit": self.contact_head(h)[..., 0], "phase_logit": self.phase_head(h),
                "log_duration": self.dur_head(st.mean(dim=1))[:, 0]}

    def decode(self, out: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> xyz_mm (B, T, 3), R (B, T, 3, 3), contact_p (B, T), duration_s (B,)."""
        u = out["u"]
        k = u.shape[-1]
        mean, std = u.new_tensor(self.norm.mean[:k]), u.new_tensor(self.norm.std[:k])
        ud = u * std + mean
        xyz = ud[..., :3]
        if k == N_U:
            R = rot6d_to_matrix_torch(ud[..., 3:9])
        else:
            R = torch.eye(3, dtype=u.dtype, device=u.device).expand(*u.shape[:-1], 3, 3)
        dur = torch.exp(out["log_duration"] * self.norm.log_dur_std + self.norm.log_dur_mean)
        return xyz, R, torch.sigmoid(out["contact_logit"]), dur


def prepare_input(image: np.ndarray, config: CharConfig) -> np.ndarray:
    """One coverage image (H, W) in [0, 1] (1 = ink) -> X (C, P, P) float32: area-resized to
    ``config.image_px`` (OpenCV INTER_AREA), then ``image_features`` ([I, S, D], or I alone)."""
    import cv2

    from callibench.data.fontdata.features import image_features

    img = np.asarray(image, np.float32)
    P = config.image_px
    if img.shape != (P, P):
        img = np.clip(cv2.resize(img, (P, P), interpolation=cv2.INTER_AREA), 0.0, 1.0)
    X = image_features(img)
    return X if config.inputs == "isd" else X[:1]


# --------------------------------------------------------------------------- loss


def sup_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], *, beta: float = 0.1,
             w_dur: float = 0.1) -> tuple[torch.Tensor, dict[str, float]]:
    """L_sup of eq. 10 (module docstring) of one batch.

    Args:
        out: :meth:`CharacterPredictor.forward` outputs.
        batch: ``u_n`` (B, T, 9) normalised target actions, ``contact`` (B, T) in {0, 1},
            ``phase`` (B, T) int64 in [0, 4), ``log_dur_n`` (B,) normalised log duration.

    Returns: (loss, terms): the scalar loss and each term's value (floats) for the log.
    """
    uh = out["u"]
    k = uh.shape[-1]
    u = batch["u_n"][..., :k]
    S = lambda a, b: Fn.smooth_l1_loss(a, b, beta=beta)  # noqa: E731
    t_u = S(uh, u)
    t_xyz = S(uh[..., :3], u[..., :3])
    t_rho = S(uh[..., 3:], u[..., 3:]) if k > 3 else uh.new_zeros(())
    d1h, d1 = uh[:, 1:] - uh[:, :-1], u[:, 1:] - u[:, :-1]
    t_d1 = S(d1h, d1)
    t_d2 = S(d1h[:, 1:] - d1h[:, :-1], d1[:, 1:] - d1[:, :-1])
    t_contact = Fn.binary_cross_entropy_with_logits(out["contact_logit"], batch["contact"].to(uh.dtype))
    t_seg = Fn.cross_entropy(out["phase_logit"].reshape(-1, N_PHASES), batch["phase"].reshape(-1).long())
    t_dur = S(out["log_duration"], batch["log_dur_n"])
    loss = t_u + t_xyz + t_rho + 0.5 * t_d1 + 0.25 * t_d2 + 0.1 * t_contact + 0.1 * t_seg + w_dur * t_dur
    terms = {"u": t_u, "xyz": t_xyz, "rho": t_rho, "d1": t_d1, "d2": t_d2, "contact": t_contact, "seg": t_seg, "dur": t_dur}
    return loss, {k2: float(v.detach()) for k2, v in terms.items()}


# --------------------------------------------------------------------------- checkpoints


class CharCheckpointError(ValueError):
    """A character checkpoint that cannot be used here (another config, wrong weights, bad file)."""


def save_character(path: str | Path, model: CharacterPredictor, info: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` + ``config.json`` (model config, normalisation, ``info``), atomically."""
    from safetensors.torch import save as st_save

    from callibench.atomic import atomic_write_bytes, atomic_write_text

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {"version": CHECKPOINT_VERSION, "kind": "callimaster-character", "model": model.config.to_dict(),
           "normalization": model.norm.to_dict(), **info}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    atomic_write_bytes(path / "model.safetensors", st_save(state, metadata={"config": json.dumps(cfg["model"], sort_keys=True)}))
    atomic_write_text(path / "config.json", json.dumps(cfg, indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    return path


def config_mismatch(f: Path, conf: CharConfig, expect: CharConfig | None) -> str | None:
    """Why a checkpoint's config (read from ``f``) is not ``expect``, naming the differing fields; None if it is."""
    if expect is None or conf == expect:
        return None
    a, b = conf.to_dict(), expect.to_dict()
    diff = "; ".join(f"{k}: checkpoint {a[k]!r}, expected {b[k]!r}" for k in a if a[k] != b[k])
    return (f"{f}: the checkpoint was trained under another config; differing fields: {diff}. "
            "Use weights of this config or select the config the weights were trained with.")


def state_mismatch(path: Path, model: nn.Module, state: dict[str, torch.Tensor]) -> str | None:
    """Why the weights ``state`` (from ``path``) do not fit ``model`` (missing, unexpected, other shapes); None if they do."""
    own = model.state_dict()
    bad = [k for k, v in state.items() if k in own and own[k].shape != v.shape]
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    if missing or unexpected or bad:
        return (f"{path}: weights do not match the stored config (missing {missing[:5]}, "
                f"unexpected {unexpected[:5]}, shapes differ {bad[:5]})")
    return None


def load_character(path: str | Path, expect: CharConfig | None = None) -> tuple[CharacterPredictor, dict[str, Any]]:
    """Load a folder written by :func:`save_character` (model in eval mode, its config dict).

    Raises:
        FileNotFoundError: no config.json / model.safetensors there.
        CharCheckpointError: another checkpoint kind or version; ``expect`` given and the stored
            model config differs (the message names every differing field with both values);
            weights that do not match the stored config.
    """
    from safetensors.torch import load_file

    path = Path(path)
    f = path / "config.json"
    if not f.is_file() or not (path / "model.safetensors").is_file():
        raise FileNotFoundError(f"{path}: a character checkpoint folder holds config.json and model.safetensors; one is missing")
    cfg = json.loads(f.read_text("utf-8"))
    if cfg.get("kind") != "callimaster-character" or cfg.get("version") != CHECKPOINT_VERSION:
        raise CharCheckpointError(f"{f}: fields kind/version are {cfg.get('kind')!r}/{cfg.get('version')!r}; "
                                  f"this code reads 'callimaster-character'/{CHECKPOINT_VERSION}")
    conf = CharConfig.from_dict(cfg["model"])
    problem = config_mismatch(f, conf, expect)
    if problem:
        raise CharCheckpointError(problem)
    model = CharacterPredictor(conf, UNorm.from_dict(cfg["normalization"]))
    state = load_file(str(path / "model.safetensors"))
    problem = state_mismatch(path, model, state)
    if problem:
        raise CharCheckpointError(problem)
    model.load_state_dict(state)
    model.eval()
    return model, cfg


def count_parameters(model: nn.Module) -> int:
    """Number of parameters of ``model``."""
    return int(sum(p.numel() for p in model.parameters()))
