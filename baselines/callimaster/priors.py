"""The physical priors of Stage V (paper eq. 11) and the skeleton length they compare with.

L_real = L_img + lambda_z Omega_z + lambda_l Omega_len + lambda_r Omega_revisit
         + lambda_b Omega_break + lambda_v Omega_vel.

All priors are torch functions, differentiable in their trajectory arguments, batch-first,
returning the mean over the batch of a per-sample penalty (a scalar tensor). Positions are in
mm in the paper frame (z up, the paper at z = 0, z < 0 pressing into it); ``contact_p`` is a
per-point contact probability in [0, 1] (the frozen surrogate's gate, or the contact head).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["skeleton_length_mm"]

_SQRT2 = math.sqrt(2.0)


def skeleton_length_mm(image: np.ndarray, size_mm: float = 80.0, threshold: float = 0.5) -> float:
    """Length of the skeleton of a character image, mm.

    The skeleton is ``S`` of :func:`callibench.data.fontdata.features.image_features` (the
    whole-character input's skeleton channel). Its length counts each link between 8-connected
    skeleton pixels once: 1 px for a horizontal or vertical neighbour, sqrt(2) px for a diagonal
    one unless the two pixels are already joined through a common orthogonal neighbour (a corner
    of three pixels is then 2 px, not 2 + sqrt 2). A straight run of n pixels is n - 1 px long.

    Args:
        image: (H, W) coverage in [0, 1] of the whole cell (H = W).
        size_mm: cell side, mm (80 mm for the default canvas).
        threshold: binarisation threshold of the ink.
    """
    from callibench.data.fontdata.features import image_features

    S = image_features(np.asarray(image, np.float32), threshold)[1] > 0.5
    h = S[:, :-1] & S[:, 1:]
    v = S[:-1, :] & S[1:, :]
    d1 = S[:-1, :-1] & S[1:, 1:] & ~(S[:-1, 1:] | S[1:, :-1])  # down-right, not bridged orthogonally
    d2 = S[:-1, 1:] & S[1:, :-1] & ~(S[:-1, :-1] | S[1:, 1:])  # down-left
    px = float(h.sum() + v.sum()) + _SQRT2 * float(d1.sum() + d2.sum())
    return px * size_mm / S.shape[0]
