"""A small Vision Transformer for the Enc metric, written directly in torch.

Architecture (ViT, Dosovitskiy et al. 2021, pre-norm blocks): the (1, S, S) coverage image
is cut into non-overlapping P x P patches by a stride-P convolution (patch embedding), a
learned CLS token is prepended, learned position embeddings are added, ``depth`` pre-norm
transformer blocks follow (x + MHSA(LN(x)), then x + MLP(LN(x))), a final LayerNorm, and a
two-layer projection head on the CLS token gives the embedding (``embed_dim`` values). Enc is
the cosine similarity of two embeddings.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ViTConfig", "ViT"]


@dataclass(frozen=True)
class ViTConfig:
    """Shape of the encoder.

    Attributes:
        image_px: input edge S in pixels (images are resized to S x S before the encoder).
        patch_px: patch edge P in pixels; S must be a multiple of P.
        dim: token width.
        depth: number of transformer blocks.
        heads: attention heads (dim must be a multiple of heads).
        mlp_ratio: hidden width of each block's MLP as a multiple of dim.
        embed_dim: length of the output embedding (projection head output).
    """

    image_px: int = 64
    patch_px: int = 8
    dim: int = 192
    depth: int = 6
    heads: int = 3
    mlp_ratio: float = 2.0
    embed_dim: int = 128

    def __post_init__(self) -> None:
        if self.image_px % self.patch_px:
            raise ValueError(f"image_px {self.image_px} must be a multiple of patch_px {self.patch_px}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} must be a multiple of heads {self.heads}")

    @property
    def n_patches(self) -> int:
        """Number of patch tokens, (S / P)^2."""
        return (self.image_px // self.patch_px) ** 2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ViTConfig":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


class _Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, heads, N, C / heads)
        return self.proj(y.transpose(1, 2).reshape(B, N, C))


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        hidden = int(round(dim * mlp_ratio))
        self.norm1 = nn.LayerNorm(dim)
        self.attn = _Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ViT(nn.Module):
    """The Enc encoder: (B, 1, S, S) images in [-1, 1] -> (B, embed_dim) embeddings."""

    def __init__(self, config: ViTConfig = ViTConfig()) -> None:
        super().__init__()
        self.config = config
        c = config
        self.patch = nn.Conv2d(1, c.dim, kernel_size=c.patch_px, stride=c.patch_px)
        self.cls = nn.Parameter(torch.zeros(1, 1, c.dim))
        self.pos = nn.Parameter(torch.zeros(1, 1 + c.n_patches, c.dim))
        self.blocks = nn.ModuleList(_Block(c.dim, c.heads, c.mlp_ratio) for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.dim)
        self.head = nn.Sequential(nn.Linear(c.dim, c.dim), nn.GELU(), nn.Linear(c.dim, c.embed_dim))
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.cls, std=0.02)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Embeddings (B, embed_dim) of images (B, 1, S, S), unnormalised."""
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[2] != self.config.image_px or x.shape[3] != self.config.image_px:
            s = self.config.image_px
            raise ValueError(f"ViT input must have shape (B, 1, {s}, {s}), got {tuple(x.shape)}")
        t = self.patch(x).flatten(2).transpose(1, 2)  # (B, N, dim)
        t = torch.cat([self.cls.expand(x.shape[0], -1, -1), t], dim=1) + self.pos
        for blk in self.blocks:
            t = blk(t)
        return self.head(self.norm(t[:, 0]))
