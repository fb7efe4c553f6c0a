"""Ink deposition on the Canvas: each frame's footprint polygon is rasterised with
anti-aliasing (area coverage a_t in [0, 1] per pixel) and accumulated by saturating
coverage, eq. (5) with the gate g_t = c_t in {0, 1}:

    I(pi) = 1 - prod_t (1 - a_t(pi)).

Coverage is computed exactly enough and deterministically: the polygon is filled by
``cv2.fillPoly`` on a ``supersample`` x finer grid of the pixels it touches, with
sub-cell fixed-point vertices, and averaged back to canvas pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..canvas import Canvas

__all__ = ["InkAccumulator", "polygon_coverage"]

_SHIFT = 8  # fixed-point fractional bits of cv2.fillPoly vertices


def polygon_coverage(poly_mm: np.ndarray, canvas: Canvas, supersample: int = 4) -> tuple[int, int, np.ndarray] | None:
    """Area coverage of a closed polygon (M, 2) in mm on the canvas.

    Returns (row0, col0, alpha) where alpha is float32 (h, w) in [0, 1] covering canvas rows
    row0..row0+h-1 and columns col0..col0+w-1, or None when the polygon misses the canvas.
    """
    uv = canvas.mm_to_px(np.asarray(poly_mm, dtype=np.float64))
    if not np.all(np.isfinite(uv)):
        raise ValueError("footprint polygon has non-finite vertices")
    n = canvas.px
    c0 = max(int(np.floor(uv[:, 0].min())), 0)
    c1 = min(int(np.ceil(uv[:, 0].max())), n)
    r0 = max(int(np.floor(uv[:, 1].min())), 0)
    r1 = min(int(np.ceil(uv[:, 1].max())), n)
    if c1 <= c0 or r1 <= r0:
        return None
    S = int(supersample)
    h, w = r1 - r0, c1 - c0
    fine = np.zeros((h * S, w * S), dtype=np.uint8)
    # cv2 puts integer vertex p at the centre of fine cell p, i.e. at continuous p + 0.5.
    pts = (uv - np.array([c0, r0], dtype=np.float64)) * S - 0.5
    fixed = np.round(pts * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(fine, [fixed], 255, lineType=cv2.LINE_8, shift=_SHIFT)
    alpha = fine.reshape(h, S, w, S).mean(axis=(1, 3), dtype=np.float32) / np.float32(255.0)
    return r0, c0, alpha


class InkAccumulator:
    """Saturating-coverage ink image of one trajectory (eq. 5).

    Keeps the product of (1 - a_t) so that adding a frame costs only its footprint's box.
    """

    def __init__(self, canvas: Canvas, supersample: int = 4) -> None:
        self.canvas = canvas
        self.supersample = int(supersample)
        self._paper = np.ones(canvas.shape, dtype=np.float32)  # prod_t (1 - a_t)

    def add(self, poly_mm: np.ndarray, gate: float = 1.0) -> None:
        """Deposit one footprint polygon (M, 2) in mm, gated by ``gate`` in [0, 1]."""
        cov = polygon_coverage(poly_mm, self.canvas, self.supersample)
        if cov is None:
            return
        r0, c0, alpha = cov
        h, w = alpha.shape
        self._paper[r0 : r0 + h, c0 : c0 + w] *= np.float32(1.0) - np.float32(gate) * alpha

    def image(self) -> np.ndarray:
        """Ink coverage float32 (H, W) in [0, 1], 1 = ink."""
        return np.clip(np.float32(1.0) - self._paper, 0.0, 1.0).astype(np.float32)
