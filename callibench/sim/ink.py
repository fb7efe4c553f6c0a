"""Ink deposition on the Canvas: each frame's footprint polygon is rasterised with
anti-aliasing (area coverage a_t in [0, 1] per pixel) and accumulated by saturating
coverage, eq. (5) with the gate g_t = c_t in {0, 1}:

    I(pi) = 1 - prod_t (1 - a_t(pi)).

Coverage is the share of a ``supersample`` x ``supersample`` grid of sample points in each
pixel that fall inside the polygon (even-odd rule), found by a vectorised scanline fill
over the polygon's bounding box. Testing sample centres keeps the area unbiased
(``cv2.fillPoly`` also fills every cell its edges cross, about half a cell too much all
round); a scanline costs rows x edges instead of the cells x edges of a point-in-polygon
test. Deterministic.
"""

from __future__ import annotations

import numpy as np

from ..canvas import Canvas

__all__ = ["InkAccumulator", "polygon_coverage"]


def _scanline_fill(pts: np.ndarray, H: int, W: int) -> np.ndarray:
    """Cells (H, W) whose centres (i + 0.5, j + 0.5) lie inside the closed polygon ``pts``
    (M, 2) given as continuous (u, v) cell coordinates; float32 0/1, even-odd rule."""
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    yc = np.arange(H, dtype=np.float64)[:, None] + 0.5  # (H, 1) row centres
    # Half-open rule [min, max) so a vertex on a row counts once.
    crosses = (np.minimum(y0, y1) <= yc) & (yc < np.maximum(y0, y1))  # (H, M)
    dy = np.where(y1 != y0, y1 - y0, 1.0)
    xc = np.where(crosses, x0 + (yc - y0) * ((x1 - x0) / dy), np.inf)
    xc.sort(axis=1)
    n_max = int(crosses.sum(axis=1).max()) if H else 0
    if n_max < 2:
        return np.zeros((H, W), dtype=np.float32)
    xa, xb = xc[:, 0 : n_max - 1 : 2], xc[:, 1:n_max:2]  # (H, n_max // 2) spans
    ok = np.isfinite(xb)
    # Cell i is inside when xa <= i + 0.5 < xb: +1 at the first cell, -1 after the last.
    start = np.clip(np.ceil(xa[ok] - 0.5), 0, W).astype(np.int64)
    stop = np.clip(np.ceil(xb[ok] - 0.5), 0, W).astype(np.int64)
    base = np.nonzero(ok)[0] * (W + 1)
    n = H * (W + 1)
    marks = np.bincount(base + start, minlength=n) - np.bincount(base + stop, minlength=n)
    out = marks.reshape(H, W + 1)
    return np.cumsum(out[:, :W], axis=1).astype(np.float32)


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
    fine = _scanline_fill((uv - np.array([c0, r0], dtype=np.float64)) * S, h * S, w * S)
    alpha = fine.reshape(h, S, w, S).mean(axis=(1, 3), dtype=np.float32)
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
