"""Ink deposition on the Canvas: each frame's footprint polygon is rasterised with
anti-aliasing (area coverage a_t in [0, 1] per pixel) and accumulated by saturating
coverage, eq. (5) with the gate g_t = c_t in {0, 1}, each frame weighted by its exposure
e_t = dt_t / dt_ref (the time the frame stands for, in frames of the reference rate
:data:`INK_REFERENCE_RATE_HZ`):

    I(pi) = 1 - prod_t (1 - a_t(pi)) ** e_t.

Why the exposure: eq. (5) as printed deposits once per frame, so the same motion sampled at
twice the rate darkens every partly covered edge pixel twice as often and the ink at the 0.5
threshold grows (measured on a 1 mm-deep straight stroke: +20 % area from 120 to 240 Hz,
against +2 % for the footprints themselves). Weighting by time makes the deposit a time
integral: at the reference rate e_t = 1 and the formula is eq. (5) exactly; at other rates or
with the /s protocol's substeps (uneven dt) the same motion leaves the same ink.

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

__all__ = ["INK_REFERENCE_RATE_HZ", "InkAccumulator", "frame_exposure", "polygon_coverage"]

#: Frame rate (Hz) at which one frame deposits eq. (5)'s full a_t; the rate of CalliTraj-synth
#: logs and of the contact surrogate, so their ink is eq. (5) as printed.
INK_REFERENCE_RATE_HZ = 120.0
# Exposures within this of 1 are taken as exactly 1 (float noise in regular timestamps).
_EXPOSURE_SNAP = 1e-6


def frame_exposure(t: np.ndarray, reference_rate_hz: float = INK_REFERENCE_RATE_HZ) -> np.ndarray:
    """Exposure e_t = dt_t * reference_rate of each frame of timestamps ``t`` (T,) s.

    dt_t is the interval since the previous frame (the first frame takes the first
    interval). Values within 1e-6 of 1 are set to exactly 1. Returns float64 (T,) >= 0;
    a single frame gets exposure 1.

    Raises:
        ValueError: when ``t`` is not 1-D, not finite or decreases.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError(f"timestamps must be a finite 1-D array in s, got shape {t.shape}")
    if t.size < 2:
        return np.ones(t.size)
    dt = np.diff(t)
    if np.any(dt < 0):
        raise ValueError(f"timestamps decrease at frame {int(np.argmax(dt < 0)) + 1}; sort the trajectory by time")
    e = np.concatenate([dt[:1], dt]) * float(reference_rate_hz)
    e[np.abs(e - 1.0) < _EXPOSURE_SNAP] = 1.0
    return e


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

    def add(self, poly_mm: np.ndarray, gate: float = 1.0, exposure: float = 1.0) -> None:
        """Deposit one footprint polygon (M, 2) in mm, gated by ``gate`` in [0, 1], for
        ``exposure`` >= 0 frames of the reference rate (see :func:`frame_exposure`)."""
        if not exposure >= 0.0:
            raise ValueError(f"exposure must be >= 0, got {exposure}")
        cov = polygon_coverage(poly_mm, self.canvas, self.supersample)
        if cov is None:
            return
        r0, c0, alpha = cov
        h, w = alpha.shape
        keep = np.float32(1.0) - np.float32(gate) * alpha
        if exposure != 1.0:
            keep = np.power(keep, np.float32(exposure), dtype=np.float32)
        self._paper[r0 : r0 + h, c0 : c0 + w] *= keep

    def image(self) -> np.ndarray:
        """Ink coverage float32 (H, W) in [0, 1], 1 = ink."""
        return np.clip(np.float32(1.0) - self._paper, 0.0, 1.0).astype(np.float32)
