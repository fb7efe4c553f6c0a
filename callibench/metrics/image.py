"""Image metrics on coverage images (DESIGN.md: float H x W in [0, 1], 1 = ink).

Each function compares one prediction with one reference. All return a Python
``float`` that is finite (never NaN, never infinite), so it can be written to JSON.
The mean of :func:`iou` over a split is the paper's mIoU.
"""

from __future__ import annotations

import numpy as np
from skimage.morphology import skeletonize

from ._validate import check_image, check_image_pair, check_positive, check_threshold

__all__ = ["DEFAULT_THRESHOLD", "PSNR_CAP_DB", "binarize", "iou", "cldice", "psnr"]

#: Default binarization threshold: a pixel is ink where its coverage is >= 0.5.
DEFAULT_THRESHOLD = 0.5
#: PSNR reported for identical images (and the ceiling for nearly identical ones), dB.
PSNR_CAP_DB = 100.0


def _ink(image: np.ndarray, threshold: float) -> np.ndarray:
    """``image >= threshold`` with the threshold first rounded to the precision of the
    image's own dtype, so that a float32 pixel stored as 0.7 is ink at threshold 0.7."""
    return image >= image.dtype.type(threshold)


def binarize(image: np.ndarray, threshold: float = DEFAULT_THRESHOLD, *, name: str = "image") -> np.ndarray:
    """Ink mask of a coverage image.

    Args:
        image: (H, W) floating coverage in [0, 1], 1 = ink.
        threshold: in (0, 1]; a pixel is ink where ``image >= threshold``, the threshold
            taken at the image's own floating precision (float32(0.7) for a float32 image).
        name: argument name used in error messages.

    Returns:
        (H, W) bool, True = ink.
    """
    t = check_threshold(threshold)
    return _ink(check_image(name, image), t)


def iou(pred: np.ndarray, ref: np.ndarray, *, threshold: float = DEFAULT_THRESHOLD) -> float:
    """Intersection over union of the ink regions of two coverage images.

    Both images are binarized with ``coverage >= threshold`` (see :func:`binarize`); then
    IoU = |P ∩ R| / |P ∪ R| counted in pixels.

    Args:
        pred: (H, W) floating coverage in [0, 1], 1 = ink (the prediction).
        ref: (H, W) same shape as ``pred`` (the reference).
        threshold: binarization threshold in (0, 1], default 0.5.

    Returns:
        IoU, dimensionless, in [0, 1]; higher is better, 1 for identical masks.
        Both masks empty -> 1.0 (nothing to find, nothing found); exactly one empty -> 0.0.

    Raises:
        ValueError: non-float dtype, NaN/inf, values outside [0, 1], not 2-D, shapes differ,
            threshold outside (0, 1].
    """
    t = check_threshold(threshold)
    p, r = check_image_pair(pred, ref)
    pm, rm = _ink(p, t), _ink(r, t)
    union = int(np.count_nonzero(pm | rm))
    if union == 0:
        return 1.0
    return float(np.count_nonzero(pm & rm) / union)


def cldice(pred: np.ndarray, ref: np.ndarray, *, threshold: float = DEFAULT_THRESHOLD) -> float:
    """Hard centerline Dice (clDice, Shit et al., CVPR 2021) of the ink regions.

    With V_P, V_R the binarized masks (``coverage >= threshold``) and S_P, S_R their
    skeletons (:func:`skimage.morphology.skeletonize`, 8-connected thinning):

        Tprec = |S_P ∩ V_R| / |S_P|     (how much of the predicted skeleton lies in the reference ink)
        Tsens = |S_R ∩ V_P| / |S_R|     (how much of the reference skeleton is covered by predicted ink)
        clDice = 2 Tprec Tsens / (Tprec + Tsens),   0 when Tprec + Tsens = 0.

    Args:
        pred: (H, W) floating coverage in [0, 1], 1 = ink (the prediction).
        ref: (H, W) same shape as ``pred`` (the reference).
        threshold: binarization threshold in (0, 1], default 0.5.

    Returns:
        clDice, dimensionless, in [0, 1]; higher is better, 1 for identical masks.
        Both masks empty -> 1.0; exactly one empty -> 0.0. A non-empty mask always has a
        non-empty skeleton (thinning keeps at least one pixel per connected component),
        so the ratios are always defined.

    Raises:
        ValueError: as :func:`iou`.
    """
    t = check_threshold(threshold)
    p, r = check_image_pair(pred, ref)
    vp, vr = _ink(p, t), _ink(r, t)
    p_empty, r_empty = not vp.any(), not vr.any()
    if p_empty and r_empty:
        return 1.0
    if p_empty or r_empty:
        return 0.0
    sp = skeletonize(vp)
    sr = skeletonize(vr)
    tprec = np.count_nonzero(sp & vr) / np.count_nonzero(sp)
    tsens = np.count_nonzero(sr & vp) / np.count_nonzero(sr)
    if tprec + tsens == 0.0:
        return 0.0
    return float(2.0 * tprec * tsens / (tprec + tsens))


def psnr(pred: np.ndarray, ref: np.ndarray, *, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio of two coverage images, in dB.

    PSNR = 10 log10(data_range² / MSE), MSE = mean over pixels of (pred - ref)², computed
    in float64. The value is capped at :data:`PSNR_CAP_DB` = 100 dB: identical images
    (MSE = 0) give exactly 100.0 instead of +inf, so every value is finite JSON. With the
    default ``data_range`` = 1 and images in [0, 1], MSE <= 1, so PSNR is in [0, 100].

    Args:
        pred: (H, W) floating coverage in [0, 1] (the prediction).
        ref: (H, W) same shape as ``pred`` (the reference).
        data_range: the peak value span in coverage units, > 0; default 1.0 (the full
            coverage range). Matches ``data_range`` of
            :func:`skimage.metrics.peak_signal_noise_ratio`.

    Returns:
        PSNR in dB, higher is better; range [20 log10(data_range), 100].

    Raises:
        ValueError: as :func:`iou`, or ``data_range`` not a positive finite number.
    """
    dr = check_positive("data_range", data_range)
    p, r = check_image_pair(pred, ref)
    d = p.astype(np.float64) - r.astype(np.float64)
    mse = float(np.mean(np.square(d)))
    if mse == 0.0:
        return PSNR_CAP_DB
    return float(min(PSNR_CAP_DB, 10.0 * np.log10(dr * dr / mse)))
