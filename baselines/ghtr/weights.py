"""Weights files of ``ghtr``: one safetensors file with the model and graph configs in its metadata.

A file written under another config than the one asked for (a different network size, graph
settings or format) is refused with :class:`WeightsError`, which names the file and every field
that differs, so a stale or foreign checkpoint never loads with silently wrong shapes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save

from callibench.atomic import atomic_write_bytes

from .graph import GraphConfig
from .model import GHTRNet, ModelConfig

__all__ = ["WEIGHTS_FORMAT", "WeightsError", "save_weights", "load_weights"]

WEIGHTS_FORMAT = "callibench-ghtr 2"  # 2: visited-node mask, adjacency and free-neighbour pointer features


class WeightsError(ValueError):
    """A ghtr weights file is missing, unreadable or of another config."""


def save_weights(path: Path, model: GHTRNet, graph: GraphConfig, info: dict[str, Any]) -> None:
    """Write the model's parameters and configs (``info``: data, command, ... as JSON) atomically."""
    from dataclasses import asdict

    sd = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": WEIGHTS_FORMAT, "model": json.dumps(model.cfg.to_dict(), sort_keys=True),
            "graph": json.dumps(asdict(graph), sort_keys=True), "info": json.dumps(info, sort_keys=True, default=str)}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, save(sd, metadata=meta))


def load_weights(path: Path, expect_model: ModelConfig | None = None, expect_graph: GraphConfig | None = None
                 ) -> tuple[GHTRNet, GraphConfig, dict[str, Any]]:
    """(model in eval mode, graph config, info) of ``path``.

    Raises:
        WeightsError: no such file, not a ghtr weights file, or its model / graph config differs
            from ``expect_model`` / ``expect_graph`` (every differing field named).
    """
    from dataclasses import asdict

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no ghtr weights file; train one with `python -m callibench.baselines.ghtr.train`")
    try:
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
            sd = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors raises its own error types for a damaged header
        raise WeightsError(f"{path}: not a readable safetensors file ({e})") from e
    if meta.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(f"{path}: field 'format' is {meta.get('format')!r}, expected {WEIGHTS_FORMAT!r}; not a ghtr weights file")
    mc = ModelConfig.from_dict(json.loads(meta["model"]))
    gc = GraphConfig.from_dict(json.loads(meta["graph"]))
    diffs = []
    if expect_model is not None:
        diffs += [f"model.{k}: file {v!r}, expected {expect_model.to_dict()[k]!r}" for k, v in mc.to_dict().items()
                  if expect_model.to_dict()[k] != v]
    if expect_graph is not None:
        diffs += [f"graph.{k}: file {v!r}, expected {asdict(expect_graph)[k]!r}" for k, v in asdict(gc).items()
                  if asdict(expect_graph)[k] != v]
    if diffs:
        raise WeightsError(f"{path}: written under another config; " + "; ".join(diffs)
                           + ". Use the weights trained with this config.json or retrain.")
    model = GHTRNet(mc)
    try:
        model.load_state_dict(sd)
    except RuntimeError as e:
        raise WeightsError(f"{path}: parameters do not fit the model config {mc.name!r} ({e})") from e
    model.eval()
    return model, gc, json.loads(meta.get("info", "{}"))
