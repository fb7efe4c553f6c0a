"""Discrete Fréchet distance (Eiter & Mannila, 1994), vectorised over anti-diagonals."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

__all__ = ["discrete_frechet"]


def discrete_frechet(a: np.ndarray, b: np.ndarray) -> float:
    """Discrete Fréchet distance between two polylines.

    The coupling distance c(i, j) obeys
    c(0, 0) = d(0, 0) and
    c(i, j) = max(d(i, j), min(c(i-1, j), c(i, j-1), c(i-1, j-1))),
    with d(i, j) = |a_i - b_j| (Euclidean) and c = +inf outside the grid; the distance is
    c(N-1, M-1). Cells on one anti-diagonal i + j = k depend only on diagonals k-1 and
    k-2, so each diagonal is one vectorised step: N + M - 1 numpy steps in all.

    Args:
        a: (N, D) points, N >= 1, in any length unit.
        b: (M, D) points, M >= 1, same unit and D.

    Returns:
        Distance in the unit of the inputs, >= 0, lower is more similar; symmetric in
        (a, b) and at least the symmetric Hausdorff distance.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or len(a) < 1 or len(b) < 1:
        raise ValueError(f"a and b must have shapes (N, D) and (M, D) with N, M >= 1, got {a.shape} and {b.shape}")
    n, m = len(a), len(b)
    d = cdist(a, b)
    k_all = n + m - 1
    # Skewed layout: cell (i, j) of diagonal k = i + j lives at [k + 1, i + 1]; row 0
    # and column 0 are +inf padding, so out-of-grid predecessors read +inf.
    skew = np.full((k_all, n), np.inf)
    ii = np.arange(n)[:, None]
    jj = np.arange(m)[None, :]
    skew[ii + jj, np.broadcast_to(ii, (n, m))] = d
    c = np.full((k_all + 1, n + 1), np.inf)
    c[1, 1] = d[0, 0]
    tmp = np.empty(n)
    for k in range(1, k_all):
        lo, hi = max(0, k - m + 1), min(n - 1, k)
        w = hi - lo + 1
        t = tmp[:w]
        # predecessors of (i, j): (i-1, j) and (i, j-1) on diagonal k-1, (i-1, j-1) on k-2
        np.minimum(c[k, lo : hi + 1], c[k, lo + 1 : hi + 2], out=t)
        np.minimum(t, c[k - 1, lo : hi + 1], out=t)
        np.maximum(t, skew[k, lo : hi + 1], out=c[k + 1, lo + 1 : hi + 2])
    return float(c[k_all, n])
