"""Stroke-width profile error of two coverage images, in mm.

An extra metric beyond the paper (docs/metrics.md, "Extras"). A brush's press shows as the
width of its stroke; IoU mixes a width error with every other error, clDice ignores width
by construction. This metric compares only the width, along the reference's centerline.
"""

from __future__ import annotations

import numpy as np
from skimage.morphology import skeletonize

from ..canvas import DEFAULT_CANVAS, Canvas
from ._validate import check_image_pair, check_threshold
from .boundary import edt
from .image import DEFAULT_THRESHOLD, _ink

__all__ = ["local_width_px", "width_profile_error"]


def local_width_px(mask: np.ndarray) -> np.ndarray:
    """Local stroke width of a bool ink mask, pixels: 2 x the Euclidean distance transform.

    At an ink pixel the value is twice the distance from its centre to the centre of the
    nearest paper pixel (pixels outside the image count as paper); at a paper pixel it is 0.
    On the centerline of a digital disc of radius r this is 2 r (to within 1/r); on the
    centerline of a straight bar k pixels wide it is k + 1 (the nearest paper pixel centres
    lie half a pixel beyond each edge). The offset is the same for prediction and reference,
    so it cancels in :func:`width_profile_error` wherever both have ink.

    Args: mask (H, W) bool. Returns (H, W) float64 px.
    """
    m = np.asarray(mask, dtype=bool)
    # A one-pixel paper frame makes the image edge count as paper (edt sees no border otherwise).
    padded = np.pad(m, 1, constant_values=False)
    return 2.0 * edt(padded)[1:-1, 1:-1]


def width_profile_error(pred: np.ndarray, ref: np.ndarray, *, canvas: Canvas | None = None,
                        threshold: float = DEFAULT_THRESHOLD) -> float:
    """Mean absolute difference of local stroke width along the reference skeleton, mm.

    With P, R the ink masks (``coverage >= threshold``), w_P, w_R their :func:`local_width_px`
    maps and S_R the reference skeleton (:func:`skimage.morphology.skeletonize`, as clDice):

        error = mm_per_px x mean over pixels s in S_R of |w_P(s) - w_R(s)|

    A skeleton pixel where the prediction has no ink scores its full reference width; extra
    predicted ink away from the reference skeleton is not seen (IoU and boundary-F see it).

    Args:
        pred: (H, W) floating coverage in [0, 1], 1 = ink (the prediction).
        ref: (H, W) same shape (the reference).
        canvas: the cell the images show; its ``mm_per_px`` converts pixels to mm. None: an
            ``80 mm`` cell (:data:`~callibench.canvas.DEFAULT_CANVAS`'s size) spanning the
            image width, i.e. 0.3125 mm/px at 256 px. A canvas whose ``px`` differs from the
            image width is refused.
        threshold: binarization threshold in (0, 1], default 0.5.

    Returns:
        error in mm, >= 0, lower is better; 0 for identical masks. Both masks empty -> 0.0.
        Reference empty, prediction not: the mean of the prediction's width along its own
        skeleton (ink where there should be none). A non-empty mask always has a skeleton
        pixel, so the mean is always defined.

    Raises:
        ValueError: image checks as :func:`~callibench.metrics.iou`; threshold outside (0, 1];
            a canvas whose pixel count differs from the image width.
    """
    t = check_threshold(threshold)
    p, r = check_image_pair(pred, ref)
    if canvas is None:
        mm_per_px = DEFAULT_CANVAS.size_mm / p.shape[1]
    else:
        if canvas.px != p.shape[1]:
            raise ValueError(f"canvas has {canvas.px} px but the images are {p.shape[1]} px wide; "
                             "pass the canvas the images were drawn on")
        mm_per_px = canvas.mm_per_px
    pm, rm = _ink(p, t), _ink(r, t)
    if not rm.any():
        if not pm.any():
            return 0.0
        sp = skeletonize(pm)
        return float(mm_per_px * local_width_px(pm)[sp].mean())
    sr = skeletonize(rm)
    diff = np.abs(local_width_px(pm)[sr] - local_width_px(rm)[sr])
    return float(mm_per_px * diff.mean())
