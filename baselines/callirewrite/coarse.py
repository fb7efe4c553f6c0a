"""Coarse stroke sequence of CalliRewrite, substituted: ordered quadratic Bezier strokes along the
ink's skeleton.

The original extracts the coarse sequence with a learned vector-sketching model (virtual
sketching) trained without stroke labels. That model needs TensorFlow 1 and its own weights,
so here a geometric substitute gives the same *kind* of output (ordered strokes, each a chain of
quadratic Bezier segments, pen up between strokes):

1. Binarise at coverage ``threshold`` (0.5, the metrics' threshold); 8-connected components.
2. ``skimage.morphology.skeletonize`` and graph tracing into paths between ends and junctions
   (:func:`callibench.baselines.skeleton.method.trace_skeleton`, our own tracer, not skan);
   spurs (a free end joined to a junction, shorter than ``spur_px`` + the ink radius at the
   junction) are pruned; one-pixel pieces between neighbouring junction pixels are dropped.
3. Hooks: where a *free* stroke end (skeleton degree 1) lies more than ``hook_min_px`` (1.5 px)
   inside the contour, the stroke is extended straight along its end tangent until it leaves
   the ink, at most ``hook_max_px`` (10 px). The learned model draws such entry and exit hooks
   because a brush enters and leaves a stroke at its tip; the skeleton stops short of it.
4. Each path is cut into pieces of about ``segment_px`` (12 px) of arc length and each piece is
   fitted by one quadratic Bezier with its ends fixed (least squares for the middle control
   point, chord-length parameters).
5. Order and direction: an open stroke runs top-to-bottom when it is more vertical than
   horizontal, else left-to-right; components are taken top-to-bottom / left-to-right (rows of
   ``row_band`` of the cell by their top pixel, then their left pixel), and within a component
   the strokes are sorted the same way by their start point. A closed loop starts at its
   top-left pixel.

Coordinates are continuous pixel coordinates (u, v), pixel centres at +0.5 (DESIGN.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from skimage.morphology import skeletonize

from callibench.baselines.skeleton.method import trace_skeleton
from callibench.canvas import Canvas
from callibench.trajectory import Centerline

__all__ = [
    "CONFIG",
    "CoarseError",
    "CoarseStroke",
    "coarse_strokes",
    "coarse_centerline",
    "fit_quadratic",
    "sample_beziers",
    "radius_field",
    "sample_field",
]

CONFIG = json.loads(Path(__file__).with_name("config.json").read_text(encoding="utf-8"))
_8 = np.ones((3, 3), dtype=bool)
_OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


class CoarseError(ValueError):
    """The image has nothing CalliRewrite can trace (no ink, or only isolated dots)."""


@dataclass
class CoarseStroke:
    """One coarse stroke.

    Attributes:
        beziers: (K, 3, 2) quadratic Bezier control points in px (u, v), in writing direction.
        points: (N, 2) the Beziers sampled about every ``step_px`` px (N >= 1; N == 1 for a dot).
        component: index of the connected component (in writing order) the stroke belongs to.
        closed: True for a loop (first and last point coincide).
        hooks: (entry, exit) hook lengths added at the two ends, px (0 where none).
    """

    beziers: np.ndarray
    points: np.ndarray
    component: int
    closed: bool
    hooks: tuple[float, float]

    @property
    def is_dot(self) -> bool:
        """A stroke of one point (an isolated dot of ink)."""
        return len(self.points) == 1


def radius_field(ink: np.ndarray) -> np.ndarray:
    """Distance from each pixel centre to the ink's contour, px, (H, W) float64; 0 off the ink.

    The Euclidean distance transform measures to the nearest paper pixel *centre*, half a pixel
    beyond the contour, hence the ``- 0.5``.
    """
    dt = ndimage.distance_transform_edt(ink)
    return np.where(ink, np.maximum(dt - 0.5, 0.0), 0.0)


def sample_field(field: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear sample of ``field`` (H, W) at continuous pixel points ``uv`` (N, 2) -> (N,)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    # map_coordinates indexes (row, col) at pixel centres, so shift by the half pixel.
    coords = np.vstack([uv[:, 1] - 0.5, uv[:, 0] - 0.5])
    return ndimage.map_coordinates(field, coords, order=1, mode="constant", cval=0.0)


def fit_quadratic(pts: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Least-squares quadratic Bezier (3, 2) through ``pts`` (N, 2) with both ends fixed.

    Chord-length parameters first, then ``iterations`` rounds of re-parameterisation (each
    point takes the parameter of its nearest curve point on a 65-sample grid) and refitting.
    """
    p0, p2 = pts[0], pts[-1]
    if len(pts) <= 2:
        return np.stack([p0, 0.5 * (p0 + p2), p2])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    if s[-1] <= 0:
        return np.stack([p0, p0, p2])
    t = (s / s[-1])[:, None]
    grid = np.linspace(0.0, 1.0, 65)[:, None]
    for it in range(iterations + 1):
        b1 = 2 * t * (1 - t)
        rest = pts - (1 - t) ** 2 * p0 - t**2 * p2
        p1 = (b1 * rest).sum(0) / max(float((b1**2).sum()), 1e-12)
        if it == iterations:
            break
        curve = (1 - grid) ** 2 * p0 + 2 * grid * (1 - grid) * p1 + grid**2 * p2
        near = np.linalg.norm(pts[:, None] - curve[None], axis=2).argmin(axis=1)
        t = grid[near]
        t[0], t[-1] = 0.0, 1.0
    return np.stack([p0, p1, p2])


def sample_beziers(beziers: np.ndarray, step_px: float = 1.0) -> np.ndarray:
    """Points along a chain of quadratic Beziers (K, 3, 2), about ``step_px`` apart -> (N, 2)."""
    out = [beziers[0, 0][None]]
    for p0, p1, p2 in beziers:
        n = max(1, int(np.ceil((np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1)) / step_px)))
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append((1 - t) ** 2 * p0 + 2 * t * (1 - t) * p1 + t**2 * p2)
    return np.concatenate(out)


def _degree(skel: np.ndarray) -> np.ndarray:
    k = np.ones((3, 3))
    k[1, 1] = 0
    return np.where(skel, ndimage.convolve(skel.astype(int), k.astype(int), mode="constant"), 0)


def _hook(uv: np.ndarray, ink: np.ndarray, rad: np.ndarray, min_px: float, max_px: float) -> np.ndarray | None:
    """Hook point beyond the end ``uv[-1]`` of a path, or None where the end is near the contour."""
    end = uv[-1]
    if float(sample_field(rad, end)[0]) <= min_px or len(uv) < 2:
        return None
    back = uv[max(0, len(uv) - 6)]
    d = end - back
    n = float(np.hypot(*d))
    if n == 0:
        return None
    d = d / n
    H, W = ink.shape
    length = 0.0
    while length + 0.5 <= max_px:
        q = end + (length + 0.5) * d
        r, c = int(np.floor(q[1])), int(np.floor(q[0]))
        if not (0 <= r < H and 0 <= c < W and ink[r, c]):
            break
        length += 0.5
    return end + length * d if length > 0 else None


def _orient(uv: np.ndarray) -> bool:
    du, dv = uv[-1] - uv[0]
    return bool(dv < 0) if abs(dv) > abs(du) else bool(du < 0)


def coarse_strokes(
    image: np.ndarray,
    *,
    threshold: float = float(CONFIG["threshold"]),
    segment_px: float = float(CONFIG["segment_px"]),
    hook_min_px: float = float(CONFIG["hook_min_px"]),
    hook_max_px: float = float(CONFIG["hook_max_px"]),
    spur_px: float = float(CONFIG["spur_px"]),
    row_band: float = float(CONFIG["row_band"]),
    step_px: float = 1.0,
    spur_radius: bool = bool(CONFIG["spur_radius"]),
) -> list[CoarseStroke]:
    """Ordered coarse strokes of a coverage image (H, W) in [0, 1] (1 = ink).

    ``spur_radius``: a spur must also be shorter than the ink radius at its junction to be
    pruned (True, as the committed policy was trained; False prunes by ``spur_px`` alone).
    Raises :class:`CoarseError` when there is no ink at ``threshold`` or when the skeleton is
    only isolated dots (nothing to roll a policy along). Dots beside real strokes are kept as
    one-point strokes.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise CoarseError(f"image must be a (H, W) coverage array, got shape {img.shape}")
    ink = img >= threshold
    if not ink.any():
        raise CoarseError(f"image has no ink at coverage >= {threshold} (max {float(img.max()):.3f}); nothing to trace")
    labels, n_comp = ndimage.label(ink, structure=_8)
    skel = skeletonize(ink)
    rad = radius_field(ink)
    deg = _degree(skel)
    paths = trace_skeleton(skel)

    def free(p: tuple[int, int]) -> bool:
        return int(deg[p]) == 1

    def junction(p: tuple[int, int]) -> bool:
        return int(deg[p]) >= 3

    kept = []
    for path in paths:
        a, b = path[0], path[-1]
        if len(path) == 2 and junction(a) and junction(b):
            continue  # link between neighbouring junction pixels
        if len(path) > 1 and (free(a) != free(b)) and (junction(a) or junction(b)):
            j = a if junction(a) else b
            if len(path) < spur_px + (rad[j] if spur_radius else 0.0):
                continue  # spur: a short twig the thinning leaves at a corner
        kept.append(path)
    if not any(len(p) > 1 for p in kept):
        raise CoarseError(
            f"image has only isolated dots of ink ({int(ink.sum())} px at coverage >= {threshold}); "
            "CalliRewrite needs at least one stroke to roll its policy along"
        )

    strokes: list[tuple[int, CoarseStroke]] = []
    for path in kept:
        rc = np.asarray(path, dtype=np.float64)
        uv = np.column_stack([rc[:, 1] + 0.5, rc[:, 0] + 0.5])
        comp = int(labels[path[0]])
        closed = len(path) > 2 and max(abs(path[0][0] - path[-1][0]), abs(path[0][1] - path[-1][1])) <= 1 and not (
            free(path[0]) or free(path[-1]) or junction(path[0]) or junction(path[-1])
        )
        if len(uv) == 1:
            bz = np.stack([uv[0], uv[0], uv[0]])[None]
            strokes.append((comp, CoarseStroke(bz, uv.copy(), comp, False, (0.0, 0.0))))
            continue
        if closed:
            uv = np.vstack([uv, uv[:1]])
        elif _orient(uv):
            uv, path = uv[::-1], path[::-1]
        hooks = [0.0, 0.0]
        head, tail = None, None
        if not closed:
            if free(path[0]):
                head = _hook(uv[::-1], ink, rad, hook_min_px, hook_max_px)
            if free(path[-1]):
                tail = _hook(uv, ink, rad, hook_min_px, hook_max_px)
        # Cut the path into pieces of ~segment_px arc length, one quadratic Bezier each.
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
        n_seg = max(1, int(round(s[-1] / segment_px)))
        cuts = np.searchsorted(s, np.linspace(0, s[-1], n_seg + 1)[1:-1])
        idx = np.unique(np.concatenate([[0], cuts, [len(uv) - 1]]))
        bz = [fit_quadratic(uv[i : j + 1]) for i, j in zip(idx[:-1], idx[1:]) if j > i]
        if head is not None:
            hooks[0] = float(np.linalg.norm(head - uv[0]))
            bz.insert(0, np.stack([head, 0.5 * (head + uv[0]), uv[0]]))
        if tail is not None:
            hooks[1] = float(np.linalg.norm(tail - uv[-1]))
            bz.append(np.stack([uv[-1], 0.5 * (uv[-1] + tail), tail]))
        beziers = np.stack(bz)
        strokes.append((comp, CoarseStroke(beziers, sample_beziers(beziers, step_px), comp, closed, (hooks[0], hooks[1]))))

    band = max(row_band * ink.shape[0], 1.0)
    comp_key = {}
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is not None:
            comp_key[k] = (int(sl[0].start // band), sl[1].start, sl[0].start)
    order = sorted(comp_key, key=comp_key.get)
    rank = {c: i for i, c in enumerate(order)}
    strokes.sort(key=lambda cs: (rank[cs[0]], int(cs[1].points[0, 1] // band), float(cs[1].points[0, 0])))
    out = []
    for comp, st in strokes:
        st.component = rank[comp]
        out.append(st)
    return out


def coarse_centerline(image: np.ndarray, canvas: Canvas, strokes: list[CoarseStroke] | None = None) -> Centerline:
    """The coarse path alone as a Centerline (mm), widths 2 r with r the distance to the contour.

    This is what the refinement starts from (the policy's zero action); comparing it with the
    refined output measures what the RL step adds.
    """
    ink = np.asarray(image) >= float(CONFIG["threshold"])
    strokes = coarse_strokes(image) if strokes is None else strokes
    rad = radius_field(ink)
    xs, ws = [], []
    for st in strokes:
        r = np.maximum(sample_field(rad, st.points), 0.5)  # a one-pixel floor keeps thin ink visible
        xs.append(canvas.px_to_mm(st.points))
        ws.append(2.0 * r * canvas.mm_per_px)
    return Centerline(xs, ws)
