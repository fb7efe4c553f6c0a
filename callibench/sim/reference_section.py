"""The reference cross-section: a frame's contact particles -> its footprint contour, frozen
as :mod:`callibench.sim.section` and :func:`callibench.contact.canonicalize_contour` computed
it when issue 15 ([speed]) was filed (the code of commit b992ca9, before the issue's first
simulator commit f4f08b0), for ``simulate(..., engine="reference")`` only.

Why a frozen copy: the reference engine is the issue's starting point, what the benchmarks
(``benchmarks/evaluate.py``, ``benchmarks/sim.py``) time the fast engine against. While it
shared :mod:`~callibench.sim.section` with the fast engine, every section speed-up (the
compiled occupancy grid of session 5, for one) sped the reference up too, and the new / old
ratio no longer compared today's path with the issue's. So this module imports neither
:mod:`~callibench.sim.section`, :mod:`~callibench.sim.kernels` nor the contour layout of
:mod:`callibench.contact` (only its constant ``N_POINTS``): numpy and OpenCV only, frame by
frame. Do not optimise it. It gives the same bits as the fast engine's outline
(:func:`~callibench.sim.section.footprint_outline`) resampled by
:func:`~callibench.contact.canonicalize_contour` (``tests/test_sim_reference_section.py``).

Method (see :mod:`~callibench.sim.section`): mark the particles on a local occupancy grid of
cell ``grid_mm`` (coarser for footprints over 400 cells), dilate by the splat plus closing
radius and erode by the closing radius (OpenCV ellipse kernels), trace the outer boundary
with ``cv2.findContours``, keep the largest piece when it holds 95 % of the area, else the
convex hull of all pieces, and resample the outline to 128 points in the fixed layout of
:mod:`callibench.contact`.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from ..contact import N_POINTS
from .params import BrushParams

__all__ = ["footprint_contour", "canonicalize_contour"]

# A stray piece smaller than this share of the footprint area is dropped rather than
# bridged by a convex hull (a lone bristle touching beside the main contact).
_KEEP_LARGEST_SHARE = 0.95


@lru_cache(maxsize=64)
def _disc(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def footprint_contour(xy: np.ndarray, params: BrushParams) -> np.ndarray:
    """Contact particle positions (n, 2) mm, n >= 1 -> the footprint contour (128, 2) mm,
    counter-clockwise, equal arc length, starting at polar angle nearest 0 about its centroid."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0:
        raise ValueError(f"contact particles must have shape (n, 2) with n >= 1, got {xy.shape}")
    # Component-major copy: min/max along contiguous rows is several times faster than
    # along axis 0 of an (n, 2) array.
    c = np.ascontiguousarray(xy.T)  # (2, n)
    lo = c.min(axis=1)
    hi = c.max(axis=1)
    h = float(params.grid_mm)
    close_mm = max(params.close_radius_mm, 0.6 * params.segment_mm)
    # A coarser grid for very large footprints keeps the morphology cost bounded.
    h = max(h, float(np.max(hi - lo)) / 400.0)
    r_splat = max(1, int(round(params.splat_radius_mm / h)))
    r_close = int(round(close_mm / h))
    margin = r_splat + r_close + 2
    ij = ((c - lo[:, None]) * (1.0 / h)).astype(np.int64) + margin  # floor: offsets are >= 0
    W = int(np.floor((hi[0] - lo[0]) / h)) + 2 * margin + 2
    H = int(np.floor((hi[1] - lo[1]) / h)) + 2 * margin + 2
    occ = np.zeros((H, W), dtype=np.uint8)
    occ[ij[1], ij[0]] = 255
    # Splat then close = dilate by (splat + close) then erode by close: one pass fewer.
    occ = cv2.dilate(occ, _disc(r_splat + r_close))
    if r_close > 0:
        occ = cv2.erode(occ, _disc(r_close))
    found, _ = cv2.findContours(occ, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pieces = [c.reshape(-1, 2) for c in found if len(c) >= 1]
    areas = np.array([cv2.contourArea(c.reshape(-1, 1, 2)) for c in pieces])
    best = int(np.argmax(areas))
    if len(pieces) == 1 or areas[best] >= _KEEP_LARGEST_SHARE * areas.sum():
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
    return canonicalize_contour(mm, N_POINTS)


# ---------------------------------------------------------------------------- the contour layout
# callibench.contact's single-contour layout as of b992ca9 (unchanged there since; copied so
# that a later change to it cannot move the reference).


def _next(a: np.ndarray) -> np.ndarray:
    """a[(i + 1) % M] along axis -2 of (..., M, 2) (np.roll without its generic overhead)."""
    return np.concatenate([a[..., 1:, :], a[..., :1, :]], axis=-2)


def _signed_area(points: np.ndarray) -> np.ndarray:
    """Shoelace signed area (...,) in mm^2 of closed polygons (..., M, 2); > 0 when counter-clockwise."""
    p = np.asarray(points, dtype=np.float64)
    q = _next(p)
    return 0.5 * np.sum(p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1], axis=-1)


def _resample_closed(points: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """Resample a closed polygon (M, 2) to ``n`` points at equal arc length, starting at point 0
    (closed implicitly; zero perimeter -> ``n`` copies of point 0)."""
    p = np.asarray(points, dtype=np.float64)
    closed = np.concatenate([p, p[:1]], axis=0)
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0.0:
        return np.repeat(p[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0])
    s_k, c_k = s[keep], closed[keep]
    target = np.arange(n) * (total / n)
    return np.stack([np.interp(target, s_k, c_k[:, 0]), np.interp(target, s_k, c_k[:, 1])], axis=-1)


def _ray_start_index(p: np.ndarray, centre: np.ndarray) -> tuple[int, float]:
    """Where the ray from ``centre`` along +x first leaves the closed polygon ``p`` (M, 2):
    (edge index i, fraction f along edge i -> i+1); else the vertex of smallest |polar angle|."""
    d = p - centre
    q = _next(d)
    crosses = (d[:, 1] < 0) & (q[:, 1] >= 0) | (d[:, 1] >= 0) & (q[:, 1] < 0)
    dy = q[:, 1] - d[:, 1]
    f = np.where(crosses, -d[:, 1] / np.where(dy == 0, 1.0, dy), 0.0)
    xc = d[:, 0] + f * (q[:, 0] - d[:, 0])
    ok = crosses & (xc > 0)
    if np.any(ok):
        # The farthest crossing is on the outer boundary for any shape.
        i = int(np.flatnonzero(ok)[np.argmax(xc[ok])])
        return i, float(f[i])
    ang = np.abs(np.arctan2(d[:, 1], d[:, 0]))
    return int(np.argmin(ang)), 0.0


def canonicalize_contour(points: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """A closed contour (M, 2) mm, any orientation and start -> the fixed layout (n, 2):
    counter-clockwise, equal arc length, starting where the ray from the perimeter centroid
    along +x leaves the polygon, then rolled so that point 0 is the sample of smallest
    |polar angle| about the mean of the n points."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise ValueError(f"contour must have shape (M, 2) in mm with M >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("contour has non-finite points")
    if _signed_area(p) < 0:
        p = p[::-1]
    # Perimeter centroid: the limit of the mean of equal-arc-length samples.
    q = _next(p)
    seg = np.linalg.norm(q - p, axis=-1)
    total = seg.sum()
    centre = ((p + q) * 0.5 * seg[:, None]).sum(axis=0) / total if total > 0 else p.mean(axis=0)
    i, f = _ray_start_index(p, centre)
    start = p[i] + f * (q[i] - p[i])
    rolled = np.concatenate([start[None], p[i + 1 :], p[: i + 1]], axis=0)
    out = _resample_closed(rolled, n)
    d = out - out.mean(axis=0)
    if np.any(np.abs(d) > 0):
        k = int(np.argmin(np.abs(np.arctan2(d[:, 1], d[:, 0]))))
        if k:
            out = np.concatenate([out[k:], out[:k]], axis=0)
    return out
