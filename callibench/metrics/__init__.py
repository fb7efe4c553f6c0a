"""callibench.metrics: image and trajectory metrics and their registry.

Image metrics (coverage images, float H x W in [0, 1], 1 = ink):
:func:`iou`, :func:`cldice`, :func:`psnr`, :func:`enc` (encoder similarity); extras beyond
the paper: :func:`boundary_f`, :func:`width_profile_error`.
Trajectory metrics (Sec. IV-D of the paper): :func:`xyz_cosine`, :func:`rmse`,
:func:`frechet`, :func:`orientation_mae`.
Registry: :data:`METRICS`, :func:`get_metric`, :class:`MetricSpec`.
Accumulating over batches (numpy or torch, torchmetrics-style): :class:`ImageMetrics`.
Exact definitions: ``docs/metrics.md``.
"""

from .accumulate import ImageMetrics, MetricValue
from .alignment import DEFAULT_N_POINTS, PreparedPaths, kabsch, prepare_paths, resample_path
from .boundary import boundary_f
from .enc import ENC_VERSION, EncWeightsMissing, enc
from .frechet import discrete_frechet
from .image import DEFAULT_THRESHOLD, PSNR_CAP_DB, binarize, cldice, iou, psnr
from .registry import METRICS, MetricSpec, get_metric, metrics_of_kind, paper_metrics_of_kind
from .trajectory import frechet, orientation_mae, rmse, xyz_cosine
from .width_profile import width_profile_error

__all__ = [
    "DEFAULT_N_POINTS",
    "DEFAULT_THRESHOLD",
    "ENC_VERSION",
    "EncWeightsMissing",
    "ImageMetrics",
    "MetricValue",
    "PSNR_CAP_DB",
    "METRICS",
    "MetricSpec",
    "PreparedPaths",
    "binarize",
    "boundary_f",
    "cldice",
    "discrete_frechet",
    "enc",
    "frechet",
    "get_metric",
    "iou",
    "kabsch",
    "metrics_of_kind",
    "orientation_mae",
    "paper_metrics_of_kind",
    "prepare_paths",
    "psnr",
    "resample_path",
    "rmse",
    "width_profile_error",
    "xyz_cosine",
]
