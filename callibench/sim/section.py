"""Contact cross-section: the xy positions of a frame's contact particles -> one closed
outer contour -> 128 points in the fixed layout of :mod:`callibench.contact`.

The particles are marked on a local occupancy grid (cell ``grid_mm``), each grown to a
disc of ``splat_radius_mm`` (the paper area a bristle wets), then morphologically closed
so that neighbouring bristles join into one footprint, and the outer boundary is traced
with ``cv2.findContours``. If the closed footprint still falls apart, the largest piece
is kept when it holds nearly all the area; otherwise the convex hull of all pieces is the
contour, so the result is always one closed curve.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from ..contact import N_POINTS, canonicalize_contour, canonicalize_contours
from . import kernels
from .params import BrushParams

__all__ = ["footprint_contour", "footprint_outline", "footprint_contours"]

# A stray piece smaller than this share of the footprint area is dropped rather than
# bridged by a convex hull (a lone bristle touching beside the main contact).
_KEEP_LARGEST_SHARE = 0.95


@lru_cache(maxsize=64)
def _disc(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def footprint_contour(xy: np.ndarray, params: BrushParams) -> np.ndarray:
    """Contact particle positions (n, 2) mm, n >= 1 -> the footprint contour (128, 2) mm,
    counter-clockwise, equal arc length, starting at polar angle nearest 0 about its centroid."""
    return canonicalize_contour(footprint_outline(xy, params), N_POINTS)


def footprint_contours(xys: list[np.ndarray], params: BrushParams) -> np.ndarray:
    """:func:`footprint_contour` of many frames (a list of (n_i, 2) mm arrays, each n_i >= 1)
    -> (len, 128, 2) mm: each frame's outline is traced on its own (:func:`footprint_outline`;
    frames hold thousands of particles, so batching the grid placement only moves memory) and
    the canonical layout of all outlines is computed at once (:func:`canonicalize_contours`,
    or its compiled equivalent :func:`canonical_layout`: the same bits); equal to the
    frame-by-frame contours to float rounding (~1e-12 mm)."""
    if not kernels.AVAILABLE:
        return canonicalize_contours([footprint_outline(xy, params) for xy in xys], N_POINTS)
    pts, m = _outlines(xys, params)
    return canonical_layout(pts, m, N_POINTS)


def _outlines(xys: list[np.ndarray], params: BrushParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`footprint_outline` of many frames, concatenated: (pts (N, 2) mm, m (len,) the
    points of each frame's outline), the same values. With numba, a frame on the default grid
    whose closed footprint is one piece of >= 3 traced points takes one compiled call
    (:func:`~callibench.sim.kernels.footprint_grid`) and the trace; the cell -> mm conversion
    runs over all such frames at once (the same float64 expression per point). Other frames
    (wide footprints, several pieces, one or two cells) go through :func:`footprint_outline`."""
    h = float(params.grid_mm)
    r_splat, r_close, margin, _, _ = _layout_f(0.0, 0.0, 0.0, 0.0, h, params)
    a_dil, a_ero = _row_spans(r_splat + r_close), _row_spans(r_close)
    if a_dil is None or a_ero is None:
        outl = [footprint_outline(xy, params) for xy in xys]
        return np.concatenate(outl) if outl else np.zeros((0, 2)), np.array([len(o) for o in outl], dtype=np.int64)
    lo = np.empty((len(xys), 2))
    traced: list[np.ndarray] = []  # the raw cells (k, 1, 2) int32 of the one-piece frames
    fast = np.zeros(len(xys), dtype=bool)
    other: dict[int, np.ndarray] = {}
    find, ext, simple = cv2.findContours, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    for i, xy in enumerate(xys):
        xy = np.asarray(xy)
        if xy.ndim == 2 and xy.shape[1] == 2 and len(xy):
            occ = kernels.footprint_grid(xy.T, h, margin, a_dil, a_ero, lo[i])
            if occ.shape[0]:
                found, _ = find(occ, ext, simple)
                if len(found) == 1 and len(found[0]) >= 3:
                    traced.append(found[0])
                    fast[i] = True
                    continue
        other[i] = footprint_outline(xy, params)  # raises on a bad shape, as frame by frame
    m = np.zeros(len(xys), dtype=np.int64)
    if traced:
        cells = np.concatenate(traced).reshape(-1, 2)
        m[fast] = [len(c) for c in traced]
        # Grid cell (i, j) has its centre at lo + (i - margin + 0.5) h (:func:`_outline`).
        mm = np.repeat(lo[fast], m[fast], axis=0) + (cells.astype(np.float64) - margin + 0.5) * h
    else:
        mm = np.zeros((0, 2))
    if not other:
        return mm, m
    for i, o in other.items():
        m[i] = len(o)
    parts = np.split(mm, np.cumsum(m[fast])[:-1]) if traced else []
    it = iter(parts)
    return np.concatenate([next(it) if fast[i] else other[i] for i in range(len(xys))]), m


def footprint_outline(xy: np.ndarray, params: BrushParams) -> np.ndarray:
    """Contact particle positions (n, 2) mm, n >= 1 -> the footprint's traced outer boundary
    (m, 2) mm, m >= 3, in the tracer's own orientation and start (not yet resampled)."""
    xy = np.asarray(xy)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0:
        raise ValueError(f"contact particles must have shape (n, 2) with n >= 1, got {xy.shape}")
    if kernels.AVAILABLE:
        # Compiled: the bounding box, then the grid marked, dilated and eroded in one call
        # (:func:`~callibench.sim.kernels.closed_grid`, the same cells as the OpenCV calls of
        # :func:`_trace`), with the layout's arithmetic on Python floats (the same float64
        # operations as on numpy scalars, without their overhead).
        c = xy.T  # (2, n), contiguous for the simulator's contact particles
        lo0, lo1, hi0, hi1 = kernels.bounds(c)  # exact: min/max commute with the float64 cast
        h = max(float(params.grid_mm), max(hi0 - lo0, hi1 - lo1) / 400.0)
        r_splat, r_close, margin, W, H = _layout_f(lo0, lo1, hi0, hi1, h, params)
        a_dil, a_ero = _row_spans(r_splat + r_close), _row_spans(r_close)
        if a_dil is not None and a_ero is not None:
            occ = kernels.closed_grid(c, lo0, lo1, 1.0 / h, margin, H, W, a_dil, a_ero)
            return _outline(occ, np.array([lo0, lo1]), h, margin, params)
        occ = np.zeros((H, W), dtype=np.uint8)
        kernels.mark_cells(c, lo0, lo1, 1.0 / h, margin, occ)
        return _trace(occ, np.array([lo0, lo1]), h, r_splat, r_close, margin, params)
    xy = xy.astype(np.float64, copy=False)
    # Component-major copy: min/max along contiguous rows is several times faster than
    # along axis 0 of an (n, 2) array.
    c = np.ascontiguousarray(xy.T)  # (2, n)
    lo = c.min(axis=1)
    hi = c.max(axis=1)
    h = max(float(params.grid_mm), float(np.max(hi - lo)) / 400.0)
    u = c - lo[:, None]
    u *= 1.0 / h
    ij0 = u.astype(np.intp)
    r_splat, r_close, margin, W, H = _layout(lo, hi, h, params)
    occ = np.zeros((H, W), dtype=np.uint8)
    flat = ij0[1] * W
    flat += ij0[0]
    flat += margin * (W + 1)  # cell (row ij0[1] + margin, column ij0[0] + margin)
    occ.ravel()[flat] = 255
    return _trace(occ, lo, h, r_splat, r_close, margin, params)


def canonical_layout(pts: np.ndarray, m: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """C closed contours concatenated in pts (N, 2) mm, contour c the next m[c] >= 1 rows ->
    the fixed layout (C, n, 2) mm: :func:`callibench.contact.canonicalize_contours` of the
    contours, the same bits; with numba its steps 1-5 run contour by contour in compiled code
    (:func:`~callibench.sim.kernels.canon_prepare`, :func:`~callibench.sim.kernels.canon_resample`,
    :func:`~callibench.sim.kernels.roll_to_polar_start`) and only the polar angles stay in numpy
    (its ``arctan2``, on a few candidate points per contour)."""
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    m = np.asarray(m, dtype=np.int64)
    if not kernels.AVAILABLE:
        return canonicalize_contours(np.split(pts, np.cumsum(m)[:-1]), n)
    if len(m) == 0:
        return np.zeros((0, n, 2))
    if m.min() < 1 or pts.ndim != 2 or pts.shape[1] != 2 or len(pts) != m.sum():
        raise ValueError(f"contours must be (N, 2) mm with N = sum(m), m >= 1; got {pts.shape}, sum(m) = {m.sum()}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("contour has non-finite points")
    start = np.cumsum(m) - m
    P, centre, i_ray, f0 = kernels.canon_prepare(pts, start, m)
    i0 = i_ray.copy()
    for c in np.flatnonzero(i_ray < 0):  # no crossing (a strongly concave shape): smallest |polar angle|
        s, mc = int(start[c]), int(m[c])
        d = P[s : s + mc] - centre[c]
        i0[c] = int(np.argmin(np.abs(np.arctan2(d[:, 1], d[:, 0]))))
    return kernels.roll_to_polar_start(kernels.canon_resample(P, start, m, i0, f0, n))


def _layout(lo: np.ndarray, hi: np.ndarray, h: float, params: BrushParams) -> tuple[int, int, int, int, int]:
    """Grid of cell h mm over the bounds lo..hi (2,) mm -> (splat radius, closing radius,
    margin, width, height) in cells; the particles' cells start at (margin, margin)."""
    close_mm = max(params.close_radius_mm, 0.6 * params.segment_mm)
    r_splat = max(1, int(round(params.splat_radius_mm / h)))
    r_close = int(round(close_mm / h))
    margin = r_splat + r_close + 2
    W = int(np.floor((hi[0] - lo[0]) / h)) + 2 * margin + 2
    H = int(np.floor((hi[1] - lo[1]) / h)) + 2 * margin + 2
    return r_splat, r_close, margin, W, H


def _layout_f(lo0: float, lo1: float, hi0: float, hi1: float, h: float,
              params: BrushParams) -> tuple[int, int, int, int, int]:
    """:func:`_layout` on Python floats (the bounds lo = (lo0, lo1), hi = (hi0, hi1) mm)."""
    close_mm = max(params.close_radius_mm, 0.6 * params.segment_mm)
    r_splat = max(1, int(round(params.splat_radius_mm / h)))
    r_close = int(round(close_mm / h))
    margin = r_splat + r_close + 2
    W = int(math.floor((hi0 - lo0) / h)) + 2 * margin + 2
    H = int(math.floor((hi1 - lo1) / h)) + 2 * margin + 2
    return r_splat, r_close, margin, W, H


@lru_cache(maxsize=64)
def _row_spans(radius_px: int) -> np.ndarray | None:
    """The disc of :func:`_disc` row by row: (2 r + 1,) int32 half-widths a (row k spans
    columns r - a .. r + a), (0,) for r = 0 (no kernel); None when the kernel is not of that
    symmetric form with every row set (then the OpenCV calls are used)."""
    if radius_px <= 0:
        return np.zeros(0, dtype=np.int32)
    k = _disc(radius_px) != 0
    a = np.full(len(k), -1, dtype=np.int32)
    for i, row in enumerate(k):
        cols = np.flatnonzero(row)
        if len(cols):
            a[i] = radius_px - cols[0]
    rebuilt = np.abs(np.arange(len(k)) - radius_px)[None, :] <= a[:, None]
    if not np.array_equal(rebuilt, k) or not np.array_equal(a, a[::-1]) or a.min() < 0:
        return None
    a.setflags(write=False)
    return a


def _trace(occ: np.ndarray, lo: np.ndarray, h: float, r_splat: int, r_close: int, margin: int,
           params: BrushParams) -> np.ndarray:
    """Occupancy grid (H, W) uint8 of cell h mm (255 where a particle falls, its cells offset
    by ``margin``) -> the traced outline (m, 2) mm, m >= 3."""
    # Splat then close = dilate by (splat + close) then erode by close: one pass fewer.
    occ = cv2.dilate(occ, _disc(r_splat + r_close))
    if r_close > 0:
        occ = cv2.erode(occ, _disc(r_close))
    return _outline(occ, lo, h, margin, params)


def _outline(occ: np.ndarray, lo: np.ndarray, h: float, margin: int, params: BrushParams) -> np.ndarray:
    """Closed footprint grid (H, W) uint8 of cell h mm (cells offset by ``margin``) -> the
    traced outline (m, 2) mm, m >= 3."""
    found, _ = cv2.findContours(occ, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pieces = [c.reshape(-1, 2) for c in found if len(c) >= 1]
    if len(pieces) == 1:  # the usual case: no areas to compare
        pts = pieces[0]
    else:
        areas = np.array([cv2.contourArea(c.reshape(-1, 1, 2)) for c in pieces])
        best = int(np.argmax(areas))
        if areas[best] >= _KEEP_LARGEST_SHARE * areas.sum():
            pts = pieces[best]
        else:
            pts = cv2.convexHull(np.concatenate(pieces).reshape(-1, 1, 2)).reshape(-1, 2)
    # Grid cell (i, j) has its centre at lo + (i - margin + 0.5) h.
    mm = lo + (pts.astype(np.float64) - margin + 0.5) * h
    if len(mm) < 3:
        # A footprint of one or two cells: use the splat disc around its centre.
        c = mm.mean(axis=0)
        a = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
        mm = c + params.splat_radius_mm * np.stack([np.cos(a), np.sin(a)], axis=-1)
    return mm
