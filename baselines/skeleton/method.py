"""``skeleton``: a geometric centerline method in the manner of Yao et al. (2004).

1. Binarise the ink at coverage 0.5 (the metrics' threshold) and skeletonise it
   (``skimage.morphology.skeletonize``, one pixel wide, 8-connected).
2. Local full width at every skeleton pixel from the Euclidean distance transform of the
   ink: ``w = 2 * dt - 1`` px. The distance transform measures to the nearest *paper pixel
   centre*, half a pixel beyond the ink edge, hence the ``- 1``; a band of w pixels gets w.
3. The skeleton graph is broken into strokes at its junctions (degree >= 3) and ends
   (degree 1); closed loops without either become one stroke each. Two-pixel pieces
   between neighbouring junction pixels are dropped.
4. Writing-order heuristic: each stroke runs top-to-bottom when it is more vertical than
   horizontal, else left-to-right; strokes are sorted by their start, in rows of 8% of the
   cell top to bottom and left to right within a row.

Output: a :class:`Centerline` in paper-frame mm.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import ndimage
from skimage.morphology import skeletonize

from callibench.canvas import Canvas
from callibench.methods import Method
from callibench.trajectory import Centerline

__all__ = ["SkeletonMethod", "skeleton_centerline", "trace_skeleton"]

CONFIG = json.loads((Path(__file__).with_name("config.json")).read_text(encoding="utf-8"))
THRESHOLD = float(CONFIG["threshold"])  # coverage at which a pixel counts as ink (same as the image metrics)
ROW_BAND = float(CONFIG["row_band"])  # height of one writing row for the stroke order, fraction of the cell
_OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]

Pixel = tuple[int, int]


def trace_skeleton(skel: np.ndarray) -> list[list[Pixel]]:
    """Break a one-pixel-wide skeleton (H, W) bool into pixel paths of (row, col).

    Paths run between graph nodes (pixels of degree != 2); loops without nodes are traced
    from their top-left pixel; isolated pixels are one-pixel paths.
    """
    pix = set(zip(*np.nonzero(skel)))
    pix = {(int(r), int(c)) for r, c in pix}

    def nbrs(p: Pixel) -> list[Pixel]:
        return [(p[0] + dr, p[1] + dc) for dr, dc in _OFFSETS if (p[0] + dr, p[1] + dc) in pix]

    def edge(a: Pixel, b: Pixel) -> tuple[Pixel, Pixel]:
        return (a, b) if a <= b else (b, a)

    nodes = {p for p in pix if len(nbrs(p)) != 2}
    seen: set[tuple[Pixel, Pixel]] = set()
    covered: set[Pixel] = set()
    paths: list[list[Pixel]] = []

    def walk(start: Pixel, first: Pixel) -> list[Pixel]:
        path = [start, first]
        seen.add(edge(start, first))
        prev, cur = start, first
        while cur not in nodes and cur != start:
            nxt = [q for q in nbrs(cur) if q != prev and edge(cur, q) not in seen]
            if not nxt:
                break
            q = nxt[0]
            seen.add(edge(cur, q))
            path.append(q)
            prev, cur = cur, q
        return path

    for n in sorted(nodes):
        nb = nbrs(n)
        if not nb:
            paths.append([n])
        for m in nb:
            if edge(n, m) not in seen:
                paths.append(walk(n, m))
        covered.update(p for path in paths for p in path)
    for p in sorted(pix - covered):  # loops: every pixel has degree 2
        if p in covered:
            continue
        nb = nbrs(p)
        path = walk(p, nb[0])
        covered.update(path)
        paths.append(path)
    return paths


def _orient(uv: np.ndarray) -> bool:
    """True when a stroke's points (N, 2) in pixel (u, v) must be reversed to start top/left."""
    du, dv = uv[-1] - uv[0]
    return bool(dv < 0) if abs(dv) > abs(du) else bool(du < 0)


def _smooth(uv: np.ndarray) -> np.ndarray:
    """Three-point moving average of interior points; softens the skeleton's pixel staircase."""
    if len(uv) < 3:
        return uv
    out = uv.copy()
    out[1:-1] = (uv[:-2] + uv[1:-1] + uv[2:]) / 3.0
    return out


def skeleton_centerline(image: np.ndarray, canvas: Canvas, threshold: float = THRESHOLD) -> Centerline:
    """The skeleton method on a coverage image (H, W) of ``canvas`` -> Centerline in mm.

    An image without ink gives an empty Centerline (the harness records that as a failure).
    """
    ink = np.asarray(image) >= threshold
    if not ink.any():
        return Centerline([], [])
    skel = skeletonize(ink)
    dt = ndimage.distance_transform_edt(ink)
    paths = trace_skeleton(skel)
    # Drop two-pixel links between adjacent junction pixels unless they are all there is.
    long = [p for p in paths if len(p) >= 3]
    paths = long or paths
    strokes: list[tuple[np.ndarray, np.ndarray]] = []
    for path in paths:
        rc = np.asarray(path, dtype=np.int64)
        uv = np.column_stack([rc[:, 1] + 0.5, rc[:, 0] + 0.5])
        w_px = np.maximum(2.0 * dt[rc[:, 0], rc[:, 1]] - 1.0, 1.0)
        if _orient(uv):
            uv, w_px = uv[::-1], w_px[::-1]
        strokes.append((_smooth(uv), w_px))
    band = ROW_BAND * canvas.px
    strokes.sort(key=lambda s: (int(s[0][0, 1] // band), float(s[0][0, 0]), float(s[0][0, 1])))
    return Centerline(
        [canvas.px_to_mm(uv) for uv, _ in strokes],
        [w * canvas.mm_per_px for _, w in strokes],
    )


class SkeletonMethod(Method):
    """Skeleton + distance-transform widths + junction splitting + top-left writing order."""

    name = CONFIG["name"]
    version = CONFIG["version"]
    output = "centerline"
    uses_reference = False

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Centerline:
        """Centerline (strokes in mm, full widths in mm) of ``image`` float32 (H, W) coverage."""
        return skeleton_centerline(image, canvas)
