"""A torchmetrics-style accumulator of the image metrics, for training and validation loops.

    acc = ImageMetrics(["iou", "cldice", "psnr"])
    for pred, target in loader:          # (B, H, W) or (B, 1, H, W), numpy or torch, in [0, 1]
        acc.update(pred, target)
    acc.compute()["iou"]                 # MetricValue(mean, low, high, n): mIoU with its 95% interval
    acc.reset()

Each sample is scored by the registered metric function itself (:data:`callibench.metrics.METRICS`),
so a value equals what ``callibench evaluate`` writes for the same images; the interval is the
leaderboard's percentile bootstrap of the mean (:func:`callibench.stats.bootstrap_ci`, same
``n_boot`` and ``seed`` defaults), so ``compute()`` of a split equals its leaderboard cell.
Torch tensors are detached and copied to the CPU (torch is not imported for numpy inputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from ..stats import bootstrap_ci
from .registry import MetricSpec, get_metric, metrics_of_kind

__all__ = ["MetricValue", "ImageMetrics"]


@dataclass(frozen=True)
class MetricValue:
    """Mean over the accumulated samples, its bootstrap interval at ``level`` and the number of
    samples with a value (``n = 0``: NaN mean and interval: the metric never applied)."""

    mean: float
    low: float
    high: float
    n: int


def _as_batch(x: Any, name: str) -> np.ndarray:
    """(B, H, W) float array of a (H, W), (B, H, W) or (B, 1, H, W) numpy array or torch tensor."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # a torch tensor, without importing torch
        x = x.detach().cpu()
        if str(getattr(x, "dtype", "")) == "torch.bfloat16":  # numpy has no bfloat16
            x = x.float()
        x = x.numpy()
    a = np.asarray(x)
    if a.ndim == 4 and a.shape[1] == 1:
        a = a[:, 0]
    elif a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise ValueError(f"{name}: expected a coverage image (H, W) or a batch (B, H, W) / (B, 1, H, W), "
                         f"got shape {tuple(a.shape)}")
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{name}: coverage images must be floating point in [0, 1], got dtype {a.dtype}")
    return a


class ImageMetrics:
    """Accumulates image metrics over batches: ``update(pred, target)``, ``compute()``, ``reset()``.

    Args:
        metrics: registered image-metric names (default: every image metric of the registry,
            extras included; ``"enc"`` needs the encoder weights, see docs/metrics.md).
        canvas: the :class:`~callibench.canvas.Canvas` of the images, passed to metrics that
            convert pixels to mm (``width_profile``); default: each metric's own default.
        n_boot, seed, level: the bootstrap of :meth:`compute` (defaults: the leaderboard's).
    """

    def __init__(self, metrics: Iterable[str] | None = None, *, canvas: Any = None, n_boot: int = 2000,
                 seed: int = 0, level: float = 0.95) -> None:
        specs: Sequence[MetricSpec] = (metrics_of_kind("image") if metrics is None
                                       else [get_metric(m) for m in metrics])
        bad = [s.name for s in specs if s.kind != "image"]
        if bad:
            raise ValueError(f"ImageMetrics takes image metrics only; {', '.join(bad)} score trajectories")
        if not specs:
            raise ValueError("ImageMetrics: give at least one metric")
        self.specs = list(specs)
        self.canvas = canvas
        self.n_boot, self.seed, self.level = int(n_boot), int(seed), float(level)
        self.reset()

    def reset(self) -> None:
        """Forget every accumulated sample."""
        self._values: dict[str, list[float]] = {s.name: [] for s in self.specs}
        self._n = 0

    def __len__(self) -> int:
        """Samples accumulated so far."""
        return self._n

    @property
    def values(self) -> dict[str, list[float]]:
        """Per metric, the per-sample values so far (samples where an optional metric did not apply
        are left out), in update order."""
        return {k: list(v) for k, v in self._values.items()}

    def update(self, pred: Any, target: Any) -> None:
        """Score a batch: ``pred`` and ``target`` are coverage images in [0, 1] (1 = ink), each
        (H, W), (B, H, W) or (B, 1, H, W), numpy or torch, of equal shape.

        Raises ValueError for shapes that differ or are not images; the metric functions raise
        for values outside [0, 1] or non-finite pixels (nothing of that batch is kept)."""
        p, t = _as_batch(pred, "pred"), _as_batch(target, "target")
        if p.shape != t.shape:
            raise ValueError(f"pred and target differ in shape: {tuple(p.shape)} vs {tuple(t.shape)}")
        batch: dict[str, list[float]] = {s.name: [] for s in self.specs}
        for pi, ti in zip(p, t):
            for s in self.specs:
                kw = {"canvas": self.canvas} if s.takes_canvas and self.canvas is not None else {}
                v = s(pi, ti, **kw)
                if v is not None:
                    batch[s.name].append(float(v))
        for name, vals in batch.items():  # only a batch scored in full is kept
            self._values[name] += vals
        self._n += len(p)

    def compute(self) -> dict[str, MetricValue]:
        """Per metric, the mean over the accumulated samples with its bootstrap interval and n.

        Raises ValueError before the first :meth:`update`."""
        if self._n == 0:
            raise ValueError("ImageMetrics.compute: no samples yet; call update(pred, target) first")
        out = {}
        for name, vals in self._values.items():
            if vals:
                m, lo, hi = bootstrap_ci(vals, n_boot=self.n_boot, seed=self.seed, level=self.level)
                out[name] = MetricValue(m, lo, hi, len(vals))
            else:
                out[name] = MetricValue(math.nan, math.nan, math.nan, 0)
        return out
