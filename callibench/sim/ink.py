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
    (M, 2) given as continuous (u, v) cell coordinates; float32 0/1, even-odd rule.

    Each edge crosses the row centres r + 0.5 in [min(v), max(v)) (half-open, so a vertex on
    a row counts once), found per edge instead of testing every edge on every row; a cell is
    inside when an odd number of its row's crossings u_c satisfy u_c <= j + 0.5, i.e. a +1
    mark at column ceil(u_c - 0.5) and the parity of the running sum.
    """
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.concatenate([x0[1:], x0[:1]]), np.concatenate([y0[1:], y0[:1]])
    # Rows r with min(y) <= r + 0.5 < max(y): r in [ceil(min - 0.5), ceil(max - 0.5)).
    r_lo = np.clip(np.ceil(np.minimum(y0, y1) - 0.5), 0, H).astype(np.int64)
    r_hi = np.clip(np.ceil(np.maximum(y0, y1) - 0.5), 0, H).astype(np.int64)
    n = np.maximum(r_hi - r_lo, 0)
    total = int(n.sum())
    if total == 0:
        return np.zeros((H, W), dtype=np.float32)
    edge = np.repeat(np.arange(len(n)), n)
    first = np.cumsum(n) - n  # index of each edge's first crossing
    row = r_lo[edge] + (np.arange(total) - first[edge])
    yc = row + 0.5
    ya, xa = y0[edge], x0[edge]
    xc = xa + (yc - ya) * ((x1[edge] - xa) / (y1[edge] - ya))
    col = np.clip(np.ceil(xc - 0.5), 0, W).astype(np.int64)
    marks = np.bincount(row * (W + 1) + col, minlength=H * (W + 1)).reshape(H, W + 1)
    return (np.cumsum(marks[:, :W], axis=1) & 1).astype(np.float32)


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


def _counts_many(uv: np.ndarray, n_px: int, supersample: int) -> list[tuple[int, int, np.ndarray | None]]:
    """Per polygon of N polygons (N, M, 2) in continuous pixel coordinates (u, v) of a canvas of
    n_px x n_px pixels (``Canvas.mm_to_px``): (row0, col0, counts) with counts float64 (h, w)
    the number of the pixel's S x S sample points inside (0..S^2, exact integers; alpha =
    counts / S^2), or (0, 0, None) where the polygon misses the canvas.

    The same crossings, columns and parities as :func:`_scanline_fill` per polygon (the same
    float64 expressions element by element): on each fine row the crossings' columns c_1 <=
    c_2 <= ... (an even number) bound the inside cells [c_1, c_2), [c_3, c_4), ... (even-odd
    rule), so a pixel's count is sum_m s_m clamp(c_m - j S, 0, S) over its S fine rows, with s_m
    = -1, +1, -1, ... in sorted order. Each term is a step of two second differences on the
    pixel row (at c_m // S and the column after it), so the counts of every polygon are one
    weighted bincount and one running sum over the pixels (rows of w + 2, which the sum leaves
    at 0: each fine row's signs cancel), instead of a parity over every fine cell.
    """
    S = int(supersample)
    c0 = np.maximum(np.floor(uv[..., 0].min(axis=1)).astype(np.int64), 0)
    c1 = np.minimum(np.ceil(uv[..., 0].max(axis=1)).astype(np.int64), n_px)
    r0 = np.maximum(np.floor(uv[..., 1].min(axis=1)).astype(np.int64), 0)
    r1 = np.minimum(np.ceil(uv[..., 1].max(axis=1)).astype(np.int64), n_px)
    hit = (c1 > c0) & (r1 > r0)
    out: list[tuple[int, int, np.ndarray | None]] = [(0, 0, None)] * len(uv)
    idx = np.flatnonzero(hit)
    if idx.size == 0:
        return out
    h, w = (r1 - r0)[idx], (c1 - c0)[idx]
    Hf = h * S  # fine rows of each polygon
    Wp = w + 2  # pixel row width: the box, the spill column at w and the column after it
    size = h * Wp
    base = np.cumsum(size) - size  # each polygon's first pixel in the flat count array
    rbase = np.cumsum(Hf) - Hf  # each polygon's first fine row in the global fine-row index
    q = (uv[idx] - np.stack([c0[idx], r0[idx]], axis=-1)[:, None, :].astype(np.float64)) * S  # (n, M, 2)
    x0, y0 = q[..., 0], q[..., 1]
    x1, y1 = np.concatenate([x0[:, 1:], x0[:, :1]], axis=1), np.concatenate([y0[:, 1:], y0[:, :1]], axis=1)
    Hcol = Hf[:, None]
    r_lo = np.clip(np.ceil(np.minimum(y0, y1) - 0.5), 0, Hcol).astype(np.int64).ravel()
    r_hi = np.clip(np.ceil(np.maximum(y0, y1) - 0.5), 0, Hcol).astype(np.int64).ravel()
    cnt = np.maximum(r_hi - r_lo, 0)
    total = int(cnt.sum())
    M = uv.shape[1]
    counts = np.zeros(int(size.sum()))
    if total:
        edge = np.repeat(np.arange(cnt.size), cnt)
        first = np.cumsum(cnt) - cnt
        row = r_lo[edge] + (np.arange(total) - first[edge])
        poly = edge // M
        yc = row + 0.5
        ya, xa = y0.ravel()[edge], x0.ravel()[edge]
        xc = xa + (yc - ya) * ((x1.ravel()[edge] - xa) / (y1.ravel()[edge] - ya))
        col = np.clip(np.ceil(xc - 0.5), 0, (w * S)[poly]).astype(np.int64)
        # Sort the crossings by (global fine row, column): each row's crossings are then
        # consecutive and, all rows holding an even number, start at an even position.
        span = int((w * S).max()) + 1
        key = np.sort((rbase[poly] + row) * span + col)
        grow, col = np.divmod(key, span)
        poly = np.searchsorted(rbase, grow, side="right") - 1
        prow = (grow - rbase[poly]) // S
        qc, rem = np.divmod(col, S)
        sgn = np.where(np.arange(total) % 2 == 0, -1.0, 1.0)
        at = base[poly] + prow * Wp[poly] + qc
        counts = np.bincount(np.concatenate([at, at + 1]), weights=np.concatenate([sgn * (rem - S), -sgn * rem]),
                             minlength=int(size.sum()))
        counts = np.cumsum(counts)
    for j, i in enumerate(idx):
        hj, wj = int(h[j]), int(w[j])
        out[i] = (int(r0[i]), int(c0[i]), counts[base[j] : base[j] + size[j]].reshape(hj, wj + 2)[:, :wj])
    return out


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

    def add_many(self, polys_mm: np.ndarray, exposures: np.ndarray | None = None, max_cells: int = 1 << 16) -> None:
        """Deposit N footprint polygons (N, M, 2) in mm, gate 1, with ``exposures`` (N,) >= 0
        (default 1): the same image, bit for bit, as N calls of :meth:`add` in order.

        The sample counts of a chunk of polygons (about ``max_cells`` pixels of their boxes)
        come from one pass over all their edges' crossings (:func:`_counts_many`); a pixel's
        factor (1 - count / S^2) ** e_t takes one of S^2 + 1 values per exposure, computed with
        :meth:`add`'s float32 expressions and looked up, so only that look-up and the product
        stay per polygon.
        """
        polys = np.asarray(polys_mm, dtype=np.float64)
        if polys.ndim != 3 or polys.shape[-1] != 2:
            raise ValueError(f"polygons must have shape (N, M, 2) in mm, got {polys.shape}")
        N = len(polys)
        e = np.ones(N) if exposures is None else np.asarray(exposures, dtype=np.float64)
        if e.shape != (N,) or not np.all(e >= 0.0):
            raise ValueError(f"exposures must be (N,) = ({N},) values >= 0, got shape {e.shape}")
        S2 = self.supersample**2
        # add()'s keep = 1 - gate * alpha with alpha = count / S^2 (float32), then ** exposure.
        keep1 = np.float32(1.0) - np.float32(1.0) * (np.arange(S2 + 1, dtype=np.float32) / np.float32(S2))
        luts: dict[float, np.ndarray] = {1.0: keep1}
        uv = self.canvas.mm_to_px(polys) if N else np.zeros((0, 1, 2))
        if not np.all(np.isfinite(uv)):
            raise ValueError("footprint polygon has non-finite vertices")
        span = (np.ceil(uv.max(axis=1)) - np.floor(uv.min(axis=1)) + 1).clip(1, self.canvas.px + 1) if N else np.zeros((0, 2))
        cells = span[:, 1] * (span[:, 0] + 2)  # pixels of each box's count rows (w + 2 wide)
        a = 0
        while a < N:
            b = a + 1 + int(np.searchsorted(np.cumsum(cells[a + 1 :]), max_cells - cells[a], side="right"))
            b = min(b, N)
            for (r0, c0, count), ex in zip(_counts_many(uv[a:b], self.canvas.px, self.supersample), e[a:b]):
                if count is None:
                    continue
                lut = luts.get(float(ex))
                if lut is None:
                    lut = luts[float(ex)] = np.power(keep1, np.float32(ex), dtype=np.float32)
                h, w = count.shape
                self._paper[r0 : r0 + h, c0 : c0 + w] *= lut[count.astype(np.intp)]
            a = b

    def image(self) -> np.ndarray:
        """Ink coverage float32 (H, W) in [0, 1], 1 = ink."""
        return np.clip(np.float32(1.0) - self._paper, 0.0, 1.0).astype(np.float32)
