"""The one rule that places every test-set character in the cell, for fonts and for any image.

Rule: take the ink's axis-aligned bounding box, scale uniformly so its longer side is
``FILL`` (85%) of the cell edge, and put the box's centre on the cell's centre.

The rule is one function of a bounding box (:func:`fit_scale_offset`); it is applied to
outlines in vector form (:func:`fit_contours_mm`, exact) and to raster images a user brings
(:func:`fit_image`, resampled).
"""

from __future__ import annotations

import cv2
import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas

__all__ = ["FILL", "fit_scale_offset", "fit_contours_mm", "fit_image", "ink_bbox_px"]

FILL = 0.85  # longer side of the ink's bounding box, as a fraction of the cell edge


def fit_scale_offset(
    bbox_min: np.ndarray, bbox_max: np.ndarray, cell_size: float, fill: float = FILL
) -> tuple[float, np.ndarray]:
    """Scale and offset of the fitting rule: p' = scale * p + offset maps a box with corners
    ``bbox_min``, ``bbox_max`` (2,) onto a box whose longer side is ``fill * cell_size`` and
    whose centre is the centre of the cell [0, cell_size]^2 (same units as ``cell_size``)."""
    lo = np.asarray(bbox_min, dtype=np.float64)
    hi = np.asarray(bbox_max, dtype=np.float64)
    side = float(np.max(hi - lo))
    if not side > 0:
        raise ValueError(f"cannot fit an empty ink bounding box {lo.tolist()}..{hi.tolist()}")
    scale = fill * cell_size / side
    offset = np.full(2, cell_size / 2.0) - scale * (lo + hi) / 2.0
    return scale, offset


def fit_contours_mm(
    contours: list[np.ndarray], canvas: Canvas = DEFAULT_CANVAS, fill: float = FILL, *, y_scale: float = 1.0
) -> tuple[list[np.ndarray], float, np.ndarray]:
    """Fit outline contours (any units, y up) into the cell by the rule; returns the contours
    in paper-frame mm with the scale and offset used. ``y_scale`` squashes (< 1) or stretches
    y before fitting (used by the clerical treatment's flattened proportions)."""
    pts = [np.asarray(c, dtype=np.float64) * np.array([1.0, y_scale]) for c in contours]
    allp = np.vstack(pts)
    scale, offset = fit_scale_offset(allp.min(axis=0), allp.max(axis=0), canvas.size_mm, fill)
    return [p * scale + offset for p in pts], scale, offset


def ink_bbox_px(image: np.ndarray, threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray] | None:
    """Bounding box of the pixels with coverage >= ``threshold`` in continuous pixel
    coordinates: (min (u, v), max (u, v)) using pixel edges; None when there is no ink."""
    ink = np.asarray(image) >= threshold
    rows = np.flatnonzero(ink.any(axis=1))
    cols = np.flatnonzero(ink.any(axis=0))
    if len(rows) == 0:
        return None
    return np.array([cols[0], rows[0]], float), np.array([cols[-1] + 1, rows[-1] + 1], float)


def fit_image(
    image: np.ndarray, canvas: Canvas = DEFAULT_CANVAS, fill: float = FILL, threshold: float = 0.5
) -> np.ndarray:
    """Fit any coverage image (h, w) float in [0, 1] (1 = ink) into a cell image (H, W) of
    ``canvas`` by the rule, measuring the ink bounding box at ``threshold``.

    Returns float32 (H, W) coverage. Raises ValueError for an image without ink.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must be a 2D coverage array (h, w), got shape {img.shape}")
    bb = ink_bbox_px(img, threshold)
    if bb is None:
        raise ValueError(f"image has no ink (no pixel with coverage >= {threshold}); nothing to fit")
    scale, offset = fit_scale_offset(bb[0], bb[1], float(canvas.px), fill)
    if scale < 1.0:
        # Low-pass before shrinking so thin strokes do not alias away.
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.5 / scale)
    # Continuous coordinates U map to cv2 sample index U - 0.5 on both sides.
    m = np.array([[scale, 0.0, offset[0] + 0.5 * scale - 0.5], [0.0, scale, offset[1] + 0.5 * scale - 0.5]])
    out = cv2.warpAffine(img, m, (canvas.px, canvas.px), flags=cv2.INTER_LINEAR, borderValue=0.0)
    return np.clip(out, 0.0, 1.0).astype(np.float32)
