"""Geometric perturbations of coverage images used to train and to check the Enc encoder.

These are the "wrong" versions of a character that Enc must score below a correct render:
the same character shifted in the cell and the same character thinned by erosion. Training
uses them as explicit negatives (they are augmentations of training characters, never test
data); ``scripts/check_enc_ranking.py`` uses them on the test characters.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["shift_image", "erode_image"]


def shift_image(image: np.ndarray, dx_frac: float, dy_frac: float) -> np.ndarray:
    """Translate a coverage image by (dx_frac * W, dy_frac * H) pixels (x right, y down).

    Args:
        image: float (H, W) coverage in [0, 1].
        dx_frac, dy_frac: shift as fractions of the image width and height (0.1 = 10% of the cell).

    Returns:
        float32 (H, W): bilinear resampling; what leaves the cell is lost, paper (0) comes in.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), got {img.shape}")
    H, W = img.shape
    M = np.array([[1.0, 0.0, dx_frac * W], [0.0, 1.0, dy_frac * H]], dtype=np.float64)
    out = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def erode_image(image: np.ndarray, radius_px: int) -> np.ndarray:
    """Thin a coverage image: grey-level erosion (a minimum filter) with a disc of ``radius_px``.

    Args:
        image: float (H, W) coverage in [0, 1].
        radius_px: disc radius in pixels of this image (>= 1); each stroke edge moves in by
            about this much, so strokes lose about 2 * radius_px of width.

    Returns:
        float32 (H, W) coverage in [0, 1].
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), got {img.shape}")
    r = int(radius_px)
    if r < 1:
        raise ValueError(f"radius_px must be a positive integer, got {radius_px!r}")
    kern = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.erode(img, kern, borderType=cv2.BORDER_CONSTANT, borderValue=0.0).astype(np.float32)
