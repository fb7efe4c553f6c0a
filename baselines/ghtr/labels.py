"""Labels for ``ghtr``: the writing order of a character's medians mapped onto its graph.

Two mappings of the same medians:

* :func:`visit_labels` (the order *metrics*' ground truth): every point of every median (in
  writing order) is mapped to its nearest scale-0 skeleton node; runs of the same node collapse
  to one step. A node may appear in several strokes (a junction two strokes pass through) and
  skeleton nodes no median point is nearest to do not appear at all.
* :func:`coverage_labels` (the decoder's *training targets*): every skeleton node appears exactly
  once. Each node is given to the stroke whose median polyline passes closest to it, at the arc
  length of its projection onto that polyline (the first and last segments extended, so skeleton
  beyond a median's ends keeps its place before the start / after the end); nodes are ordered by
  (stroke, arc length). The sequence visits no node twice (so the decoder's visited-node mask
  never contradicts a target and no revisit rule is needed) and ends when every skeleton node is
  covered (the decoder's stopping rule).

A step carries the node, the true full width there (px), the pen-up flag (1 on the last step of a
stroke: the pen lifts after it) and the index of the true stroke it came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .graph import CharGraph

__all__ = ["VisitLabels", "visit_labels", "coverage_labels", "stroke_times"]


@dataclass
class VisitLabels:
    """An ordered visit sequence over a graph's skeleton nodes.

    Attributes:
        nodes: (T,) int skeleton node indices (< graph.n_skel).
        widths: (T,) float full width at each step, px.
        penup: (T,) float 1.0 where the pen lifts after the step.
        stroke: (T,) int index of the true stroke of each step.
    """

    nodes: np.ndarray
    widths: np.ndarray
    penup: np.ndarray
    stroke: np.ndarray

    def __len__(self) -> int:
        return len(self.nodes)


def visit_labels(graph: CharGraph, strokes_px: list[np.ndarray], widths_px: list[np.ndarray]) -> VisitLabels:
    """Map medians (each (N, 2) pixel (u, v), in writing order) and widths ((N,) px) onto ``graph``.

    Raises ValueError when a stroke and its widths disagree in length or no stroke is given.
    """
    strokes = _check_strokes(strokes_px, widths_px, "visit_labels")
    tree = cKDTree(graph.pos[: graph.n_skel])
    nodes, widths, penup, sid = [], [], [], []
    for k, (s, w) in enumerate(strokes):
        _, idx = tree.query(s)
        start = len(nodes)
        run_w: list[float] = []
        for i, wi in zip(idx, w):
            if len(nodes) > start and nodes[-1] == int(i):
                run_w.append(float(wi))
                widths[-1] = float(np.mean(run_w))
                continue
            nodes.append(int(i))
            widths.append(float(wi))
            penup.append(0.0)
            sid.append(k)
            run_w = [float(wi)]
        penup[-1] = 1.0
    return VisitLabels(np.asarray(nodes, np.int64), np.asarray(widths), np.asarray(penup), np.asarray(sid, np.int64))


def _check_strokes(strokes_px: list[np.ndarray], widths_px: list[np.ndarray], who: str) -> list[tuple[np.ndarray, np.ndarray]]:
    if not strokes_px:
        raise ValueError(f"{who}: no strokes given")
    if len(strokes_px) != len(widths_px):
        raise ValueError(f"{who}: {len(strokes_px)} strokes but {len(widths_px)} width arrays")
    out = []
    for k, (s, w) in enumerate(zip(strokes_px, widths_px)):
        s, w = np.asarray(s, float), np.asarray(w, float)
        if s.ndim != 2 or s.shape[1] != 2 or w.shape != (len(s),) or len(s) == 0:
            raise ValueError(f"{who}: stroke {k} must be (N, 2) px with (N,) widths, got {s.shape} and {w.shape}")
        out.append((s, w))
    return out


def _project(points: np.ndarray, poly: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project points (P, 2) onto a polyline (N, 2) px with widths (N,): (distance (P,), arc length
    (P,) px with the first / last segment extended past the ends, width (P,) px interpolated)."""
    if len(poly) == 1:
        d = np.linalg.norm(points - poly[0], axis=1)
        return d, np.zeros(len(points)), np.full(len(points), float(w[0]))
    a, b = poly[:-1], poly[1:]  # (S, 2)
    ab = b - a
    L = np.linalg.norm(ab, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(L)])
    t = np.einsum("psk,sk->ps", points[:, None] - a[None], ab) / np.maximum(L * L, 1e-12)  # (P, S)
    tc = np.clip(t, 0.0, 1.0)
    d = np.linalg.norm(points[:, None] - (a[None] + tc[..., None] * ab[None]), axis=-1)
    s = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    ts = tc[rows, s]
    raw = t[rows, s]
    ts_arc = np.where((s == 0) & (raw < 0), raw, np.where((s == len(L) - 1) & (raw > 1), raw, ts))
    arc = cum[s] + ts_arc * L[s]
    width = w[s] + ts * (w[s + 1] - w[s])
    return d[rows, s], arc, width


def coverage_labels(graph: CharGraph, strokes_px: list[np.ndarray], widths_px: list[np.ndarray]) -> VisitLabels:
    """Every skeleton node of ``graph`` once, in the writing order of the medians (each (N, 2)
    pixel (u, v), in writing order, with (N,) full widths px); see the module docstring.

    Ties in (stroke, arc length) keep the node index order. Strokes no node is closest to get no
    step. Raises ValueError when a stroke and its widths disagree in length or no stroke is given.
    """
    strokes = _check_strokes(strokes_px, widths_px, "coverage_labels")
    P = graph.pos[: graph.n_skel].astype(float)
    proj = [_project(P, s, w) for s, w in strokes]
    dist = np.stack([p[0] for p in proj])  # (S, P)
    k = np.argmin(dist, axis=0)
    cols = np.arange(len(P))
    arc = np.stack([p[1] for p in proj])[k, cols]
    width = np.stack([p[2] for p in proj])[k, cols]
    order = np.lexsort((cols, arc, k))
    ks = k[order]
    pen = np.zeros(len(order))
    pen[np.nonzero(np.diff(ks) != 0)[0]] = 1.0
    pen[-1] = 1.0
    return VisitLabels(order.astype(np.int64), width[order], pen, ks.astype(np.int64))


def stroke_times(true: VisitLabels, visited: np.ndarray, n_strokes: int) -> np.ndarray:
    """When a visit sequence reaches each true stroke: (S,) the mean first-visit step of the
    stroke's nodes that ``visited`` (T',) reaches (len(visited) for a stroke never reached)."""
    first: dict[int, int] = {}
    for t, n in enumerate(np.asarray(visited).tolist()):
        first.setdefault(int(n), t)
    out = np.full(n_strokes, float(len(visited)))
    for k in range(n_strokes):
        ts = [first[int(n)] for n in np.unique(true.nodes[true.stroke == k]) if int(n) in first]
        if ts:
            out[k] = float(np.mean(ts))
    return out
