"""The metric registry that evaluation and leaderboard code read.

Each metric is one :class:`MetricSpec`. A result row records every metric's value
under ``spec.name`` and its ``spec.version``; a change to a definition, a default
parameter or an implementation that moves any value bumps the version. Adding a
metric is one more entry in ``_SPECS``.

Metrics flagged ``extra`` go beyond the paper (boundary-F, width-profile error): every
evaluation scores them and the leaderboard's "All metrics" table shows them, but the
paper-layout tables (I-IV) leave them out (:func:`paper_metrics_of_kind`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Literal

from . import image, trajectory
from .boundary import boundary_f
from .enc import ENC_VERSION, enc
from .width_profile import width_profile_error

__all__ = ["MetricSpec", "METRICS", "get_metric", "metrics_of_kind", "paper_metrics_of_kind"]

Kind = Literal["image", "trajectory"]


@dataclass(frozen=True)
class MetricSpec:
    """A metric's identity and how to read its values.

    Attributes:
        name: registry key and result-row column, e.g. ``"cldice"``.
        fn: ``fn(pred, ref) -> float`` (or ``float | None`` when ``optional``), a pure function.
        unit: ``""`` for dimensionless, else ``"dB"``, ``"mm"``, ``"deg"``.
        higher_is_better: direction of improvement.
        range: (lowest, highest) value the function can return; ``math.inf`` for unbounded.
        version: definition version; recorded with every value.
        kind: ``"image"`` (coverage images) or ``"trajectory"`` (paths).
        description: one line for tables and ``--help``.
        optional: True when ``fn`` may return ``None`` (not applicable; a dash in tables).
        extra: True for a metric beyond the paper: scored and listed in "All metrics", never
            a column of the paper-layout tables.
        takes_canvas: True when ``fn`` accepts ``canvas=`` (a Canvas) to convert pixels to mm;
            callers that know the sample's canvas pass it.
    """

    name: str
    fn: Callable[..., Any]
    unit: str
    higher_is_better: bool
    range: tuple[float, float]
    version: str
    kind: Kind
    description: str
    optional: bool = False
    extra: bool = False
    takes_canvas: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.range
        if not lo < hi:
            raise ValueError(f"MetricSpec {self.name!r}: range must be (low, high) with low < high, got {self.range}")
        if self.kind not in ("image", "trajectory"):
            raise ValueError(f"MetricSpec {self.name!r}: kind must be 'image' or 'trajectory', got {self.kind!r}")

    @property
    def best(self) -> float:
        """The best value the metric can take (may be ``math.inf`` in principle)."""
        return self.range[1] if self.higher_is_better else self.range[0]

    def __call__(self, pred: Any, ref: Any, **kwargs: Any) -> float | None:
        return self.fn(pred, ref, **kwargs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (no function; infinite bounds as ``None``)."""
        return {
            "name": self.name,
            "unit": self.unit,
            "higher_is_better": self.higher_is_better,
            "range": [None if math.isinf(v) else v for v in self.range],
            "version": self.version,
            "kind": self.kind,
            "description": self.description,
            "optional": self.optional,
            "extra": self.extra,
        }


_SPECS: tuple[MetricSpec, ...] = (
    MetricSpec("iou", image.iou, "", True, (0.0, 1.0), "1", "image",
               "IoU of ink regions (coverage >= 0.5); its split mean is mIoU"),
    MetricSpec("cldice", image.cldice, "", True, (0.0, 1.0), "1", "image",
               "hard clDice of ink regions (coverage >= 0.5), skimage skeletons"),
    MetricSpec("psnr", image.psnr, "dB", True, (0.0, image.PSNR_CAP_DB), "1", "image",
               "PSNR of coverage images, data range 1, capped at 100 dB"),
    MetricSpec("enc", enc, "", True, (-1.0, 1.0), ENC_VERSION, "image",
               "cosine similarity of the project's self-supervised ViT embeddings (docs/metrics.md, Enc)"),
    MetricSpec("xyz_cosine", trajectory.xyz_cosine, "", True, (-1.0, 1.0), "1", "trajectory",
               "cosine of xy-centred 256-point arc-length-resampled paths"),
    MetricSpec("rmse", trajectory.rmse, "mm", False, (0.0, math.inf), "1", "trajectory",
               "position RMSE after 3-D Kabsch alignment, 256 points"),
    MetricSpec("frechet", trajectory.frechet, "mm", False, (0.0, math.inf), "1", "trajectory",
               "discrete Frechet distance after 3-D Kabsch alignment, 256 points"),
    MetricSpec("orientation_mae", trajectory.orientation_mae, "deg", False, (0.0, 180.0), "1", "trajectory",
               "mean geodesic orientation error after the alignment's rotation", optional=True),
    MetricSpec("boundary_f", boundary_f, "", True, (0.0, 1.0), "1", "image",
               "extra: boundary F-score of ink regions (coverage >= 0.5) at a 2 px tolerance (DAVIS)", extra=True),
    MetricSpec("width_profile", width_profile_error, "mm", False, (0.0, math.inf), "1", "image",
               "extra: mean |local stroke width difference| along the reference skeleton (2 x EDT)",
               extra=True, takes_canvas=True),
)

#: Every registered metric by name, in table order.
METRICS: dict[str, MetricSpec] = {s.name: s for s in _SPECS}


def get_metric(name: str) -> MetricSpec:
    """The :class:`MetricSpec` registered as ``name``.

    Raises:
        ValueError: unknown name; the message suggests the closest registered names.
    """
    try:
        return METRICS[name]
    except (KeyError, TypeError):
        pass
    from ..errors import suggest

    raise ValueError(f"unknown metric {name!r}{suggest(name, METRICS)} (registered: {', '.join(METRICS)})")


def metrics_of_kind(kind: Kind, *, extras: bool = True) -> list[MetricSpec]:
    """Registered metrics of one kind (``"image"`` or ``"trajectory"``), in table order.

    ``extras=False`` leaves out the metrics flagged ``extra`` (beyond the paper)."""
    if kind not in ("image", "trajectory"):
        raise ValueError(f"kind must be 'image' or 'trajectory', got {kind!r}")
    return [s for s in METRICS.values() if s.kind == kind and (extras or not s.extra)]


def paper_metrics_of_kind(kind: Kind) -> list[str]:
    """Names of the paper's metrics of one kind (no extras), in table order: the columns of
    the paper-layout tables."""
    return [s.name for s in metrics_of_kind(kind, extras=False)]
