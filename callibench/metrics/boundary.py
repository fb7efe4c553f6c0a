"""Boundary F-score of two coverage images (the DAVIS contour measure, Perazzi et al., CVPR 2016).

An extra metric beyond the paper (docs/metrics.md, "Extras"): IoU and clDice count pixels
and centerlines, so a stroke drawn 1-2 px too wide or with ragged edges loses little; the
boundary F-score asks whether the outline of the ink lies where the reference's does.
"""

from __future__ import annotations

import cv2
import numpy as np

from ._validate import check_image_pair, check_positive, check_threshold
from .image import DEFAULT_THRESHOLD, _ink

__all__ = ["DEFAULT_TOLERANCE_PX", "edt", "boundary_map", "boundary_precision_recall", "boundary_f"]

#: Matching tolerance of :func:`boundary_f`, pixels (2 px = 0.625 mm on the 80 mm, 256 px cell).
DEFAULT_TOLERANCE_PX = 2.0

# 4-neighbourhood: a pixel is on the boundary when one of its edge neighbours is paper.
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def boundary_map(mask: np.ndarray) -> np.ndarray:
    """Inner boundary of a bool mask: ink pixels with at least one 4-neighbour that is paper.

    Pixels outside the image count as paper, so ink touching the image edge has a boundary
    there. Args: mask (H, W) bool. Returns (H, W) bool.
    """
    m = np.ascontiguousarray(mask, dtype=bool)
    # OpenCV's erosion, several times faster than scipy's binary_erosion on 256 x 256 masks.
    eroded = cv2.erode(m.view(np.uint8), _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return m & ~eroded.view(bool)


def edt(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance transform of a bool mask: for each True pixel the distance (px)
    to the nearest False pixel of the image, 0 on False pixels; float64 (H, W), equal bit for
    bit to :func:`scipy.ndimage.distance_transform_edt`.

    OpenCV's exact transform (``DIST_MASK_PRECISE``) is several times faster than scipy's but
    returns float32; every distance is the root of an integer (a squared pixel offset below
    2^24, so float32 rounding is far below 0.5), so squaring and rounding recovers the integer
    and the float64 root is exact. Pixels outside the image are not False (as in scipy)."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    d = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    return np.sqrt(np.rint(d * d))


def _matched(boundary: np.ndarray, other: np.ndarray, tol: float) -> int:
    """How many True pixels of ``boundary`` lie within Euclidean distance ``tol`` (px) of a True
    pixel of ``other`` (both non-empty): the distance transform (:func:`edt`) of ``other``'s complement is the
    distance to its nearest pixel, the same test as a dilation by a disc of radius ``tol``."""
    return int(np.count_nonzero(boundary & (edt(~other) <= tol)))


def boundary_precision_recall(pred: np.ndarray, ref: np.ndarray, *, tolerance_px: float = DEFAULT_TOLERANCE_PX,
                              threshold: float = DEFAULT_THRESHOLD) -> tuple[float, float]:
    """(precision, recall) of the prediction's ink boundary against the reference's.

    Precision: the fraction of the prediction's boundary pixels (:func:`boundary_map` of
    ``pred >= threshold``) within ``tolerance_px`` of a reference boundary pixel; recall: the
    fraction of the reference's boundary pixels within ``tolerance_px`` of a predicted one.
    Empty boundaries (no ink): both empty -> (1, 1); only the prediction empty -> (1, 0)
    (nothing wrong drawn, nothing found); only the reference empty -> (0, 1).

    Args / Raises: as :func:`boundary_f`.
    """
    tol = check_positive("tolerance_px", tolerance_px)
    t = check_threshold(threshold)
    p, r = check_image_pair(pred, ref)
    bp, br = boundary_map(_ink(p, t)), boundary_map(_ink(r, t))
    n_p, n_r = int(np.count_nonzero(bp)), int(np.count_nonzero(br))
    if n_p == 0 or n_r == 0:
        return (1.0 if n_p == 0 else 0.0), (1.0 if n_r == 0 else 0.0)
    return _matched(bp, br, tol) / n_p, _matched(br, bp, tol) / n_r


def boundary_f(pred: np.ndarray, ref: np.ndarray, *, tolerance_px: float = DEFAULT_TOLERANCE_PX,
               threshold: float = DEFAULT_THRESHOLD) -> float:
    """Boundary F-score: F = 2 P R / (P + R) of :func:`boundary_precision_recall`, 0 when P + R = 0.

    Args:
        pred: (H, W) floating coverage in [0, 1], 1 = ink (the prediction).
        ref: (H, W) same shape (the reference).
        tolerance_px: matching radius in pixels, > 0 (Euclidean: a boundary pixel is matched
            when a boundary pixel of the other image lies at distance <= tolerance_px), default 2.
        threshold: binarization threshold in (0, 1], default 0.5 (as :func:`~callibench.metrics.iou`).

    Returns:
        F, dimensionless, in [0, 1]; higher is better; 1 for identical masks. Both masks empty
        -> 1.0; exactly one empty -> 0.0 (P = 1, R = 0 or P = 0, R = 1).

    Raises:
        ValueError: image checks as :func:`~callibench.metrics.iou`; tolerance not a positive
            finite number; threshold outside (0, 1].
    """
    prec, rec = boundary_precision_recall(pred, ref, tolerance_px=tolerance_px, threshold=threshold)
    if prec + rec == 0.0:
        return 0.0
    return float(2.0 * prec * rec / (prec + rec))
