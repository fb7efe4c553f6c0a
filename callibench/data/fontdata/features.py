"""The whole-character predictor's input ``X = [I, S, D]`` (paper Sec. III-E2).

* ``I``: binarized ink, 1 where coverage >= ``threshold`` (default 0.5), else 0.
* ``S``: the skeleton of ``I`` from ``skimage.morphology.skeletonize`` (2-D thinning,
  8-connected, one pixel wide); it lies inside ``I`` by construction.
* ``D``: the interior Euclidean distance field: for an ink pixel, the distance in pixels from
  its centre to the centre of the nearest paper pixel (OpenCV ``distanceTransform``,
  ``DIST_L2`` with the exact mask), divided by ``D_NORM_FRACTION * H``; 0 on paper. The cell
  is taken to be surrounded by paper, so ink touching the image border is 1 px from paper
  there. With ``D_NORM_FRACTION = 1/16``, D = 1 is 16 px on a 256 px cell, 5 mm on the
  default 80 mm cell (a stroke is 3-10 mm wide, so D in the middle of a stroke is
  about 0.3-1). D is not clipped: it is >= 0, with no fixed upper bound.

All three channels are float32 and share the image's (H, W) grid.
"""

from __future__ import annotations

import cv2
import numpy as np
from skimage.morphology import skeletonize

__all__ = ["D_NORM_FRACTION", "FEATURE_CHANNELS", "image_features"]

D_NORM_FRACTION = 1.0 / 16.0  # D = distance_px / (D_NORM_FRACTION * H)
FEATURE_CHANNELS = ("ink", "skeleton", "distance")


def image_features(image: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """``X = [I, S, D]`` of one coverage image.

    Args:
        image: float (H, W) coverage in [0, 1], 1 = ink, finite.
        threshold: binarization threshold in (0, 1]; ink where coverage >= threshold.

    Returns:
        float32 (3, H, W): X[0] = I in {0, 1}, X[1] = S in {0, 1} (S <= I),
        X[2] = D >= 0 (0 wherever I = 0), in units of ``D_NORM_FRACTION * H`` pixels.

    Raises:
        ValueError: not a 2-D floating array, empty, non-finite or outside [0, 1], or a
            threshold outside (0, 1].
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"image must be a non-empty 2-D coverage array (H, W), got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"image must be floating coverage in [0, 1], got dtype {img.dtype}")
    if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
        raise ValueError("image must hold finite coverage values in [0, 1]")
    if not 0.0 < float(threshold) <= 1.0:
        raise ValueError(f"threshold must be in (0, 1], got {threshold!r}")
    H, W = img.shape
    ink = img >= np.asarray(threshold, dtype=img.dtype)
    skel = skeletonize(ink) if ink.any() else np.zeros_like(ink)
    padded = np.pad(ink.astype(np.uint8), 1)  # paper all round the cell
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    D = np.where(ink, dist, 0.0) / (D_NORM_FRACTION * H)
    return np.stack([ink.astype(np.float32), skel.astype(np.float32), D.astype(np.float32)])
