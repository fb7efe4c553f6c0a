"""``ghtr``: G-HTR (Qin et al.), reimplemented as a graph network over the character's structure.

Per image:

1. :func:`.graph.build_graph`: the multi-scale character graph of the ink at coverage 0.5
   (skeleton junctions, ends and branch samples; branch nodes; contour samples).
2. :func:`.model.decode_greedy`: the trained encoder and pointer decoder emit an ordered
   sequence of skeleton nodes with a width and a pen-up flag per step, greedily, at most
   min(1024, 3 x skeleton nodes + 8) steps.
3. The sequence becomes a :class:`Centerline`: a stroke ends after a step flagged pen-up, and
   also where two consecutive nodes are more than ``inference.jump_penup_px`` (24 px) apart
   (a jump that long is not a brush path: we lift rather than draw a chord across the paper);
   repeated nodes collapse; widths are the predicted full widths in mm. Under ``/s`` the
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

from .graph import CharGraph, GraphConfig, build_graph

__all__ = ["GHTRMethod", "sequence_to_centerline", "CONFIG"]

HERE = Path(__file__).resolve().parent
CONFIG = json.loads((HERE / "config.json").read_text(encoding="utf-8"))


def sequence_to_centerline(graph: CharGraph, nodes: np.ndarray, widths_px: np.ndarray, penup: np.ndarray,
                           canvas: Canvas, jump_px: float = float(CONFIG["inference"]["jump_penup_px"])) -> Centerline:
    """A decoded visit sequence (nodes (T,), widths px (T,), pen-up flags (T,)) -> Centerline in mm."""
    strokes: list[tuple[list[np.ndarray], list[float]]] = []
    cur: tuple[list[np.ndarray], list[float]] = ([], [])
    last = None
    for n, w, up in zip(np.asarray(nodes).tolist(), np.asarray(widths_px).tolist(), np.asarray(penup).tolist()):
        p = graph.pos[int(n)]
        if cur[0] and last is not None and np.linalg.norm(p - graph.pos[last]) > jump_px:
            strokes.append(cur)
            cur = ([], [])
        if not (cur[0] and last == int(n)):
            cur[0].append(p)
            cur[1].append(max(float(w), 1.0))
        last = int(n)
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
        self.last_info = {"nodes": g.n_nodes, "skeleton_nodes": g.n_skel, "steps": int(len(nodes)), "capped": capped}
        return sequence_to_centerline(g, nodes, widths, pens, canvas)
