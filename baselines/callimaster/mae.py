"""Masked-autoencoder pretraining of f_theta's encoder on [I, S, D] (paper Sec. III-E.2, following He et al.
2022 and ConvNeXt V2's FCMAE).

Masking. The input X (B, C, P, P) is divided into ``patch_px`` x ``patch_px`` patches; a fraction
``mask_ratio`` of them (rounded, at least one, at most all but one) is masked per image, drawn from
``numpy.random.default_rng([seed, epoch, index])`` so a resumed run sees the same masks. Masked
patches are zeroed in the input and the encoder zeroes them again after its stem and after every
block at every level whose grid is at least as fine as the patch grid
(:class:`~.character.ConvNeXtEncoder` ``keep``), the dense equivalent of FCMAE's sparse
convolutions; coarser levels need no mask (their inputs already hold nothing from masked patches).

Decoder (light, discarded after pretraining). The encoder level at the patch stride, with the
coarser levels upsampled and concatenated, -> 1 x 1 convolution to ``decoder_dim`` -> a learned mask
token at masked positions -> one ConvNeXt V2 block -> 1 x 1 convolution to C x patch_px^2 values
per patch -> pixel shuffle back to (B, C, P, P).

Loss. Mean squared error over the masked pixels of every channel of X (I and S in {0, 1}, D >= 0 in
units of P / 16 px), the mean of the per-channel means, so each of [I, S, D] weighs the same.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from .character import CharConfig, ConvNeXtBlock, ConvNeXtEncoder

__all__ = ["MAEConfig", "MAEModel", "patch_keep_mask", "mae_loss", "MAEData"]


@dataclass(frozen=True)
class MAEConfig:
    """MAE settings: ``mask_ratio`` of patches masked, ``patch_px`` patch side (px of the input,
    a stride of the encoder: 4 x 2^k), ``decoder_dim`` channels of the light decoder."""

    mask_ratio: float = 0.6
    patch_px: int = 16
    decoder_dim: int = 64

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def patch_keep_mask(n: int, grid: int, ratio: float, seeds: list[list[int]]) -> np.ndarray:
    """Visibility masks (n, 1, grid, grid) float32, 1 = visible: exactly round(ratio * grid^2) patches
    (clipped to [1, grid^2 - 1]) masked per image, chosen by ``numpy.random.default_rng(seeds[i])``."""
    total = grid * grid
    k = int(min(max(round(ratio * total), 1), total - 1))
    out = np.ones((n, total), np.float32)
    for i in range(n):
        out[i, np.random.default_rng(seeds[i]).permutation(total)[:k]] = 0.0
    return out.reshape(n, 1, grid, grid)


class MAEModel(nn.Module):
    """The encoder of :class:`~.character.CharacterPredictor` (same class, same parameter names under
    ``encoder.``) with a light reconstruction decoder; see the module docstring."""

    def __init__(self, char: CharConfig, mae: MAEConfig = MAEConfig()) -> None:
        super().__init__()
        self.char, self.mae = char, mae
        self.encoder = ConvNeXtEncoder(char.in_channels, char.widths, char.depths)
        strides = [4 * 2**i for i in range(len(char.widths))]
        if mae.patch_px not in strides:
            raise ValueError(f"MAEConfig.patch_px {mae.patch_px} must be one of the encoder strides {strides}")
        if char.image_px % mae.patch_px:
            raise ValueError(f"image_px {char.image_px} is not a multiple of patch_px {mae.patch_px}")
        self.level = strides.index(mae.patch_px)
        self.grid = char.image_px // mae.patch_px
        cin = sum(char.widths[self.level:])
        self.proj = nn.Conv2d(cin, mae.decoder_dim, 1)
        self.mask_token = nn.Parameter(torch.zeros(1, mae.decoder_dim, 1, 1))
        self.block = ConvNeXtBlock(mae.decoder_dim)
        self.pred = nn.Conv2d(mae.decoder_dim, char.in_channels * mae.patch_px**2, 1)

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """x (B, C, P, P), keep (B, 1, g, g) -> reconstruction (B, C, P, P)."""
        up = Fn.interpolate(keep, size=x.shape[-2:], mode="nearest")
        # Masked inside the encoder at the levels at least as fine as the patch grid.
        feats = self._encode_masked(x * up, keep)
        g = feats[self.level].shape[-2:]
        h = torch.cat([feats[self.level]] + [Fn.interpolate(f, size=g, mode="nearest") for f in feats[self.level + 1:]], 1)
        h = self.proj(h)
        h = h * keep + self.mask_token * (1 - keep)
        h = self.pred(self.block(h))
        return Fn.pixel_shuffle(h, self.mae.patch_px)

    def _encode_masked(self, x: torch.Tensor, keep: torch.Tensor) -> list[torch.Tensor]:
        enc = self.encoder
        feats = []
        h = enc._mask(enc.stem(x), keep)
        for i, blocks in enumerate(enc.stages):
            k = keep if i <= self.level else None
            if i > 0:
                h = enc._mask(enc.down[i - 1](h), k)
            for b in blocks:
                h = enc._mask(b(h), k)
            feats.append(h)
        return feats


def mae_loss(model: nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """MSE over masked pixels, mean over the channels of X; terms per channel for the log."""
    x, keep = batch["x"], batch["keep"]
    rec = model(x, keep)
    m = 1.0 - Fn.interpolate(keep, size=x.shape[-2:], mode="nearest")  # (B, 1, P, P), 1 = masked
    per = (((rec - x) ** 2) * m).sum(dim=(0, 2, 3)) / m.sum().clamp_min(1.0)  # (C,)
    out = {"loss": per.mean()}
    names = ("I", "S", "D")[: x.shape[1]]
    out.update({f"mse_{n}": per[i].detach() for i, n in enumerate(names)})
    return out


class MAEData:
    """:class:`callibench.training.IndexedData` over inputs X (N, C, P, P) (float16/32), with the
    masks drawn from (seed, epoch, index)."""

    def __init__(self, x: np.ndarray, grid: int, ratio: float, seed: int = 0) -> None:
        self.x, self.grid, self.ratio, self.seed = x, grid, ratio, seed

    def __len__(self) -> int:
        return len(self.x)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        idx = np.asarray(indices, np.int64)
        keep = patch_keep_mask(len(idx), self.grid, self.ratio, [[self.seed, epoch, int(i)] for i in idx])
        return {"x": torch.from_numpy(np.ascontiguousarray(self.x[idx], dtype=np.float32)), "keep": torch.from_numpy(keep)}
