"""The paper's "Baseline": CalliMaster's f_theta trunk with 2-D centerline heads (no physics).

Network. The encoder, FPN, memories and the T = 384 query Transformer decoder are those of
:class:`callibench.baselines.callimaster.character.CharacterPredictor` (imported, not copied;
built from the same :class:`~callibench.baselines.callimaster.character.CharConfig`). Its
6-DoF / contact / phase / duration heads are removed; per temporal query t three heads give

* ``xy`` (B, T, 2): the point in the cell, as a fraction of the cell side (x right, y up, the
  paper frame of :class:`callibench.canvas.Canvas`): a linear head initialised at the centre, or
  with ``CharConfig.position = "anchored"`` the trunk's soft-argmax over the detail memory's token
  grid plus a small offset (:class:`~callibench.baselines.callimaster.character.SoftArgmaxAnchor`);
* ``width`` (B, T): the local full stroke width, mm, ``softplus`` of a linear head (>= 0);
* ``pen_logit`` (B, T): pen down (on a stroke) vs up (travelling between strokes).

Targets (:func:`path_targets`). The font character's strokes (hanzi-writer medians in writing
order, local widths from each stroke's own mask, :func:`callibench.data.fontdata.load_character`)
and the straight pen-up jumps between consecutive strokes form one path. Its T points are
shared out by arc length (strokes at least 2 points, each jump at least 1, so no stroke is lost
and consecutive strokes stay separated), evenly spaced along each piece; pen = 1 on strokes, 0 on
jumps; width = the stroke's interpolated width (0 on jumps, where it is not supervised).

Loss (:func:`baseline_loss`), S = Smooth L1 (beta 0.1) on positions in cm (cell fraction x
cell mm / 10) and widths in cm:
    L = S(xy^, xy) + 0.5 S(D xy^, D xy) + S_pen-down(w^, w) + 0.2 BCE(pen^, pen)
with D the first difference along t and the width term averaged over pen-down targets only.

Decoding (:func:`to_centerline`): runs of pen probability > 0.5 become strokes in order
(xy scaled by the canvas side, widths clipped at >= 0): a ``callibench.trajectory.Centerline``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from callibench.baselines.callimaster.character import CharacterPredictor, CharConfig, config_mismatch, state_mismatch
from callibench.trajectory import Centerline, arc_length, resample_polyline

__all__ = [
    "BaselinePredictor",
    "PathTargets",
    "path_targets",
    "baseline_loss",
    "to_centerline",
    "save_baseline",
    "load_baseline",
    "BaselineCheckpointError",
    "KIND",
    "VERSION",
]

KIND = "callibench-baseline"
VERSION = 1
_HEADS_REMOVED = ("u_head", "contact_head", "phase_head", "dur_head")


class BaselinePredictor(nn.Module):
    """X (B, C, P, P) -> ``xy`` (B, T, 2) cell fraction, ``width`` (B, T) mm, ``pen_logit`` (B, T)."""

    def __init__(self, config: CharConfig) -> None:
        super().__init__()
        self.config = config
        self.trunk = CharacterPredictor(config)
        for name in _HEADS_REMOVED:  # the 6-DoF heads have no use here; their weights are not stored
            delattr(self.trunk, name)
        d = config.d_model
        if config.position == "linear":
            self.xy_head = nn.Linear(d, 2)
        self.width_head = nn.Linear(d, 1)
        self.pen_head = nn.Linear(d, 1)
        if config.position == "linear":
            nn.init.normal_(self.xy_head.weight, std=0.01)
            nn.init.constant_(self.xy_head.bias, 0.5)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        c, tr = self.config, self.trunk
        if x.ndim != 4 or x.shape[1] != c.in_channels or x.shape[-1] != c.image_px or x.shape[-2] != c.image_px:
            raise ValueError(f"BaselinePredictor: input must be (B, {c.in_channels}, {c.image_px}, {c.image_px}), got {tuple(x.shape)}")
        _, h, detail = tr.query_states(x)
        xy = tr.anchor(h, detail) if c.position == "anchored" else self.xy_head(h)
        return {"xy": xy, "width": Fn.softplus(self.width_head(h)[..., 0]), "pen_logit": self.pen_head(h)[..., 0]}


@dataclass
class PathTargets:
    """Per-query targets of one character: ``xy`` (T, 2) cell fraction, ``width`` (T,) mm, ``pen`` (T,) {0, 1}."""

    xy: np.ndarray
    width: np.ndarray
    pen: np.ndarray


def _share(lengths: np.ndarray, minimum: np.ndarray, T: int) -> np.ndarray:
    """Integer counts summing to T, each >= its minimum, the rest proportional to length
    (largest remainders)."""
    free = T - int(minimum.sum())
    if free < 0:
        raise ValueError(f"path_targets: {len(lengths)} pieces need {int(minimum.sum())} points, more than T = {T}")
    total = float(lengths.sum())
    share = lengths / total * free if total > 0 else np.full(len(lengths), free / len(lengths))
    n = np.floor(share).astype(np.int64)
    rest = free - int(n.sum())
    n[np.argsort(-(share - n), kind="stable")[:rest]] += 1
    return n + minimum


def path_targets(centerline: Centerline, size_mm: float, T: int = 384) -> PathTargets:
    """The T-point targets of a character's strokes (module docstring).

    Args:
        centerline: strokes in writing order, mm in the paper frame of a ``size_mm`` cell.
        size_mm: the cell side, mm (positions are divided by it).
        T: number of temporal queries.

    Raises:
        ValueError: no strokes, or more pieces than T points can hold.
    """
    if len(centerline) == 0:
        raise ValueError("path_targets: the character has no strokes")
    pieces: list[tuple[np.ndarray, np.ndarray, bool]] = []
    for k, (s, w) in enumerate(centerline):
        if k:
            a = pieces[-1][0][-1]
            pieces.append((np.stack([a, s[0]]), np.zeros(2), False))
        pieces.append((s, w, True))
    lengths = np.array([arc_length(p)[-1] for p, _, _ in pieces])
    minimum = np.array([2 if down else 1 for _, _, down in pieces], np.int64)
    counts = _share(lengths, minimum, T)
    xy, wd, pen = [], [], []
    for (p, w, down), n in zip(pieces, counts):
        if down:
            rp, rw = resample_polyline(p, int(n), w)
        else:  # interior points of the jump, endpoints excluded (they are the strokes' ends)
            f = (np.arange(n) + 1.0) / (n + 1.0)
            rp, rw = p[0] + f[:, None] * (p[1] - p[0]), np.zeros(int(n))
        xy.append(rp)
        wd.append(rw)
        pen.append(np.full(int(n), 1.0 if down else 0.0))
    return PathTargets(np.concatenate(xy) / size_mm, np.concatenate(wd), np.concatenate(pen))


def baseline_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cell_mm: float = 80.0,
                  beta: float = 0.1) -> tuple[torch.Tensor, dict[str, float]]:
    """L of the module docstring for one batch (``xy`` (B, T, 2), ``width`` (B, T), ``pen`` (B, T)).

    Returns: (scalar loss, each term's value for the log)."""
    cm = cell_mm / 10.0
    S = lambda a, b: Fn.smooth_l1_loss(a, b, beta=beta)  # noqa: E731
    xh, x = out["xy"] * cm, batch["xy"] * cm
    t_xy = S(xh, x)
    t_d1 = S(xh[:, 1:] - xh[:, :-1], x[:, 1:] - x[:, :-1])
    down = batch["pen"] > 0.5
    t_w = (Fn.smooth_l1_loss(out["width"] / 10.0, batch["width"] / 10.0, beta=beta, reduction="none") * down).sum() / down.sum().clamp_min(1)
    t_pen = Fn.binary_cross_entropy_with_logits(out["pen_logit"], batch["pen"])
    loss = t_xy + 0.5 * t_d1 + t_w + 0.2 * t_pen
    return loss, {"xy": float(t_xy.detach()), "d1": float(t_d1.detach()), "width": float(t_w.detach()), "pen": float(t_pen.detach())}


def to_centerline(xy: np.ndarray, width: np.ndarray, pen_p: np.ndarray, size_mm: float, cell_mm: float = 80.0) -> Centerline:
    """Decode one prediction: ``xy`` (T, 2) cell fraction, ``width`` (T,) mm of the ``cell_mm`` training
    cell, ``pen_p`` (T,) in [0, 1] -> Centerline in mm of a ``size_mm`` cell (positions and widths scaled
    by ``size_mm / cell_mm``), one stroke per run of pen_p > 0.5, in order.

    Raises ValueError on non-finite values (nothing with NaN leaves)."""
    xy, width, pen_p = (np.asarray(a, np.float64) for a in (xy, width, pen_p))
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(width)) and np.all(np.isfinite(pen_p))):
        raise ValueError("baseline: the network produced non-finite values (NaN or inf); no prediction is returned")
    down = np.concatenate([[False], pen_p > 0.5, [False]])
    edges = np.flatnonzero(np.diff(down.astype(np.int8)))
    strokes, widths = [], []
    for a, b in zip(edges[::2], edges[1::2]):
        strokes.append(xy[a:b] * size_mm)
        widths.append(np.clip(width[a:b], 0.0, None) * size_mm / cell_mm)
    return Centerline(strokes, widths)


class BaselineCheckpointError(ValueError):
    """A baseline checkpoint that cannot be used here (another config or kind, weights that do not fit)."""


def save_baseline(path: str | Path, model: BaselinePredictor, info: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` + ``config.json`` (kind, version, model config, ``info``) atomically."""
    from safetensors.torch import save as st_save

    from callibench.atomic import atomic_write_bytes, atomic_write_text

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {"kind": KIND, "version": VERSION, "model": model.config.to_dict(), **info}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    atomic_write_bytes(path / "model.safetensors", st_save(state, metadata={"config": json.dumps(cfg["model"], sort_keys=True)}))
    atomic_write_text(path / "config.json", json.dumps(cfg, indent=1, sort_keys=True, ensure_ascii=False, default=str) + "\n")
    return path


def load_baseline(path: str | Path, expect: CharConfig | None = None) -> tuple[BaselinePredictor, dict[str, Any]]:
    """Load a folder written by :func:`save_baseline` (eval mode) and its config dict.

    Raises:
        FileNotFoundError: config.json or model.safetensors missing (names the training command).
        BaselineCheckpointError: another kind/version; ``expect`` given and the stored config differs
            (every differing field named with both values); weights that do not fit the config.
    """
    from safetensors.torch import load_file

    path = Path(path)
    f = path / "config.json"
    if not f.is_file() or not (path / "model.safetensors").is_file():
        raise FileNotFoundError(f"{path}: no trained baseline weights (config.json and model.safetensors); train them with "
                                "python -m callibench.baselines.baseline.train --config small (see baselines/baseline/README.md)")
    cfg = json.loads(f.read_text("utf-8"))
    if cfg.get("kind") != KIND or cfg.get("version") != VERSION:
        raise BaselineCheckpointError(f"{f}: fields kind/version are {cfg.get('kind')!r}/{cfg.get('version')!r}; "
                                      f"this code reads {KIND!r}/{VERSION}")
    conf = CharConfig.from_dict(cfg["model"])
    problem = config_mismatch(f, conf, expect)
    if problem:
        raise BaselineCheckpointError(problem)
    model = BaselinePredictor(conf)
    state = load_file(str(path / "model.safetensors"))
    problem = state_mismatch(path, model, state)
    if problem:
        raise BaselineCheckpointError(problem)
    model.load_state_dict(state)
    model.eval()
    return model, cfg
