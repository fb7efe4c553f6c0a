"""The character cell and its pixel grid.

Conventions (DESIGN.md, fixed):

* The paper frame has its origin at the lower-left corner of the cell, x right,
  y up, in millimetres.
* Images are float32 arrays of shape (H, W) = (px, px) with 1 = ink, 0 = paper.
* Image rows run *down*: row 0 is the top of the cell (y = size_mm).
* Pixel (row j, column i) covers u in [i, i + 1), v in [j, j + 1) in continuous
  pixel coordinates; its centre is at (u, v) = (i + 0.5, j + 0.5).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["Canvas", "DEFAULT_CANVAS", "to_coverage", "from_coverage"]


@dataclass(frozen=True)
class Canvas:
    """A square character cell of ``size_mm`` millimetres drawn on ``px`` x ``px`` pixels."""

    size_mm: float = 80.0
    px: int = 256

    def __post_init__(self) -> None:
        if not (np.isfinite(self.size_mm) and self.size_mm > 0):
            raise ValueError(f"Canvas.size_mm must be a positive finite number of mm, got {self.size_mm!r}")
        if int(self.px) != self.px or self.px < 1:
            raise ValueError(f"Canvas.px must be a positive integer pixel count, got {self.px!r}")

    @property
    def mm_per_px(self) -> float:
        """Edge length of one pixel in mm."""
        return self.size_mm / self.px

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W)."""
        return (self.px, self.px)

    def mm_to_px(self, xy_mm: np.ndarray) -> np.ndarray:
        """Paper-frame points (..., 2) in mm -> continuous pixel coordinates (..., 2) as (u, v).

        u grows to the right with x; v grows downwards, so v = (size_mm - y) / mm_per_px.
        """
        xy = np.asarray(xy_mm, dtype=np.float64)
        if xy.shape[-1] != 2:
            raise ValueError(f"xy_mm must have a last axis of length 2 (x, y in mm), got shape {xy.shape}")
        s = self.px / self.size_mm
        return np.stack([xy[..., 0] * s, (self.size_mm - xy[..., 1]) * s], axis=-1)

    def px_to_mm(self, uv_px: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (..., 2) as (u, v) -> paper-frame points (..., 2) in mm."""
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.shape[-1] != 2:
            raise ValueError(f"uv_px must have a last axis of length 2 (u, v in px), got shape {uv.shape}")
        m = self.mm_per_px
        return np.stack([uv[..., 0] * m, self.size_mm - uv[..., 1] * m], axis=-1)

    def pixel_centers_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Paper-frame coordinates of every pixel centre: (X, Y), each (H, W) in mm."""
        c = (np.arange(self.px) + 0.5) * self.mm_per_px
        x = np.broadcast_to(c[None, :], self.shape)
        y = np.broadcast_to(self.size_mm - c[:, None], self.shape)
        return np.array(x), np.array(y)

    def blank(self) -> np.ndarray:
        """An empty (paper-only) image of this canvas, float32 (H, W)."""
        return np.zeros(self.shape, dtype=np.float32)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Canvas":
        return cls(size_mm=float(d["size_mm"]), px=int(d["px"]))


DEFAULT_CANVAS = Canvas()


def to_coverage(gray_u8: np.ndarray) -> np.ndarray:
    """An 8-bit scan (dark ink on light paper, 0 = black) -> coverage float32 in [0, 1], 1 = ink."""
    g = np.asarray(gray_u8)
    if g.dtype != np.uint8:
        raise ValueError(f"scan must be 8-bit grayscale (uint8), got dtype {g.dtype}")
    return (1.0 - g.astype(np.float32) / 255.0).astype(np.float32)


def from_coverage(image: np.ndarray) -> np.ndarray:
    """Coverage float in [0, 1] (1 = ink) -> an 8-bit scan with dark ink on light paper."""
    im = np.asarray(image, dtype=np.float64)
    if not np.all(np.isfinite(im)):
        raise ValueError("image has non-finite values; coverage must be finite in [0, 1]")
    return np.round((1.0 - np.clip(im, 0.0, 1.0)) * 255.0).astype(np.uint8)
