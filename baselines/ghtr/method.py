"""``ghtr``: G-HTR (Qin et al.), reimplemented as a graph network over the character's structure.

Per image:

1. :func:`.graph.build_graph`: the multi-scale character graph of the ink at coverage 0.5
   (skeleton junctions, ends and branch samples; branch nodes; contour samples).
2. :func:`.model.decode_greedy`: the trained encoder and pointer decoder emit an ordered
   sequence of skeleton nodes with a width and a pen-up flag per step, greedily; a visited node
   is masked, so each is drawn at most once, and decoding ends when every skeleton node is
   covered, when *stop* wins, or at min(1024, 3 x skeleton nodes + 8) steps.
3. The sequence becomes a :class:`Centerline` (:func:`sequence_to_centerline`): a stroke ends
   after a step flagged pen-up; consecutive nodes that are not skeleton neighbours are joined
   along the skeleton when a path of at most ``inference.jump_penup_px`` (24 px) exists (the
   brush passing through a junction another stroke drew), else the pen lifts (never a chord
   across the paper); repeated nodes collapse; widths are the predicted full widths in mm. Under ``/s`` the
   protocol turns these widths into tip heights by the named calibration.

An image without ink (or with only specks under ``graph.min_area_px``) raises
:class:`.graph.GraphError`; a weights file of another config raises :class:`.weights.WeightsError`
in :meth:`GHTRMethod.setup`; the evaluation records either as the sample's failure.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from callibench.canvas import Canvas
from callibench.methods import Method
from callibench.trajectory import Centerline

from .graph import CharGraph, GraphConfig, build_graph, skeleton_adjacency

__all__ = ["GHTRMethod", "sequence_to_centerline", "skeleton_routes", "CONFIG"]

HERE = Path(__file__).resolve().parent
CONFIG = json.loads((HERE / "config.json").read_text(encoding="utf-8"))


def skeleton_routes(graph: CharGraph, pairs: list[tuple[int, int]], limit_px: float) -> dict[tuple[int, int], list[int]]:
    """{(a, b): the skeleton nodes strictly between a and b} for each pair of skeleton nodes
    joined by a path along skeleton edges of at most ``limit_px`` (shortest such path,
    Euclidean edge lengths, ``scipy.sparse.csgraph.dijkstra``); pairs without one are absent."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    if not pairs:
        return {}
    A = skeleton_adjacency(graph)
    r, c = np.nonzero(A)
    P = graph.pos[: graph.n_skel]
    M = csr_matrix((np.linalg.norm(P[r] - P[c], axis=1) + 1e-9, (r, c)), shape=A.shape)
    src = sorted({a for a, _ in pairs})
    dist, pred = dijkstra(M, indices=src, limit=limit_px, return_predecessors=True)
    row = {a: i for i, a in enumerate(src)}
    out = {}
    for a, b in pairs:
        i = row[a]
        if not np.isfinite(dist[i, b]):
            continue
        path, k = [], int(pred[i, b])
        while k >= 0 and k != a:
            path.append(k)
            k = int(pred[i, k])
        out[(a, b)] = path[::-1]
    return out


def sequence_to_centerline(graph: CharGraph, nodes: np.ndarray, widths_px: np.ndarray, penup: np.ndarray,
                           canvas: Canvas, jump_px: float = float(CONFIG["inference"]["jump_penup_px"]),
                           route: bool = bool(CONFIG["inference"].get("route_on_skeleton", False))) -> Centerline:
    """A decoded visit sequence (nodes (T,), widths px (T,), pen-up flags (T,)) -> Centerline in mm.

    A stroke ends after a step flagged pen-up. Between two consecutive nodes of a stroke:
    with ``route`` (version 2), skeleton neighbours are joined along the skeleton pixels
    between them (:meth:`CharGraph.hop_points`), others along the shortest skeleton path if it
    is at most ``jump_px`` long (its inner nodes and pixels inserted; typically the pen passing
    through a junction another stroke drew), and the pen lifts otherwise (never a chord across
    the paper); inserted points get widths interpolated between the two nodes' predicted
    widths. Without ``route`` (version 1), the pen lifts where two consecutive nodes are more
    than ``jump_px`` apart. Repeated nodes collapse.
    """
    nodes = np.asarray(nodes).astype(np.int64)
    routes: dict[tuple[int, int], list[int]] = {}
    A = skeleton_adjacency(graph) if route else None
    if route and len(nodes) > 1:
        pu = np.asarray(penup, bool)
        pairs = [(int(a), int(b)) for a, b, up in zip(nodes[:-1], nodes[1:], pu[:-1]) if not up and a != b and not A[a, b]]
        routes = skeleton_routes(graph, pairs, jump_px)
    strokes: list[tuple[list[np.ndarray], list[float]]] = []
    cur: tuple[list[np.ndarray], list[float]] = ([], [])
    last, last_w = None, 0.0
    for n, w, up in zip(nodes.tolist(), np.asarray(widths_px).tolist(), np.asarray(penup).tolist()):
        p = graph.pos[int(n)]
        w = max(float(w), 1.0)
        if cur[0] and last is not None and last != int(n):
            if route:
                inner = [] if A[last, int(n)] else routes.get((last, int(n)))
                if inner is None:
                    strokes.append(cur)
                    cur = ([], [])
                else:
                    hops = [last, *inner, int(n)]
                    pts = []
                    for k, (u, v) in enumerate(zip(hops[:-1], hops[1:])):
                        if k:
                            pts.append(graph.pos[u])
                        pts.extend(graph.hop_points(u, v))  # the skeleton pixels between two nodes
                    for k, q in enumerate(pts):
                        f = (k + 1) / (len(pts) + 1)
                        cur[0].append(np.asarray(q, float))
                        cur[1].append((1 - f) * last_w + f * w)
            elif np.linalg.norm(p - graph.pos[last]) > jump_px:
                strokes.append(cur)
                cur = ([], [])
        if not (cur[0] and last == int(n)):
            cur[0].append(p)
            cur[1].append(w)
        last, last_w = int(n), w
        if up:
            strokes.append(cur)
            cur, last = ([], []), None
    if cur[0]:
        strokes.append(cur)
    return Centerline([canvas.px_to_mm(np.asarray(ps)) for ps, _ in strokes],
                      [np.asarray(ws) * canvas.mm_per_px for _, ws in strokes])


class GHTRMethod(Method):
    """Character graph + message-passing encoder + pointer decoder (ordered nodes, widths, pen-ups)."""

    name = CONFIG["name"]
    version = CONFIG["version"]
    output = "centerline"
    uses_reference = False

    def __init__(self, weights: str | Path | None = None) -> None:
        self.weights_path = Path(weights) if weights is not None else HERE / CONFIG["weights"]
        self.net = None
        self.gcfg = GraphConfig.from_dict(CONFIG["graph"])
        self.device = "cpu"
        self.last_info: dict = {}

    def setup(self, device: str = "cpu") -> None:
        """Load the weights; refused (WeightsError) when they were written under another config."""
        from .model import ModelConfig
        from .weights import load_weights

        if self.net is None:
            expect = ModelConfig.from_dict(CONFIG["configs"][CONFIG["config"]]["model"])
            self.net, _, _ = load_weights(self.weights_path, expect, self.gcfg)
            self.net.to(device)
            self.device = device

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Centerline:
        """Centerline (strokes in the decoded order, mm; full widths in mm) of ``image`` (H, W) coverage."""
        from .model import decode_greedy

        g = build_graph(image, self.gcfg)
        if self.net is None:
            self.setup(self.device)
        nodes, widths, pens, capped = decode_greedy(self.net, g, self.device)
        self.last_info = {"nodes": g.n_nodes, "skeleton_nodes": g.n_skel, "steps": int(len(nodes)), "capped": capped,
                          "covered": len(np.unique(nodes)) / g.n_skel}
        return sequence_to_centerline(g, nodes, widths, pens, canvas)
