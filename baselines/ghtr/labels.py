"""Training labels for ``ghtr``: the writing order of a character's medians mapped onto its graph.

Every point of every median (in writing order) is mapped to its nearest scale-0 skeleton node;
runs of the same node collapse to one step. A step carries the node, the mean true width of
the median points that mapped to it (px), the pen-up flag (1 on the last step of a stroke: the
pen lifts after it) and the index of the true stroke it came from (for the order metrics).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .graph import CharGraph

__all__ = ["VisitLabels", "visit_labels", "stroke_times"]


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
    if not strokes_px:
        raise ValueError("visit_labels: no strokes given")
    tree = cKDTree(graph.pos[: graph.n_skel])
    nodes, widths, penup, sid = [], [], [], []
    for k, (s, w) in enumerate(zip(strokes_px, widths_px)):
        s, w = np.asarray(s, float), np.asarray(w, float)
        if s.ndim != 2 or s.shape[1] != 2 or w.shape != (len(s),) or len(s) == 0:
            raise ValueError(f"visit_labels: stroke {k} must be (N, 2) px with (N,) widths, got {s.shape} and {w.shape}")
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
