"""Rotations and bases used throughout callibench.

Quaternions are unit quaternions in scipy order (x, y, z, w). Conversions to and
from matrices go through :class:`scipy.spatial.transform.Rotation`; what scipy
does not offer (sign continuity, array-wise slerp between paired quaternions, the
6D representation, the DCT-II basis as a matrix) is written here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "normalize_quat",
    "quat_continuity",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_slerp",
    "quat_angle_between",
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "dct2_basis",
]


def normalize_quat(q: np.ndarray, *, name: str = "quat", tol: float | None = None) -> np.ndarray:
    """Return ``q`` (..., 4) scaled to unit norm.

    With ``tol`` set, quaternions whose norm differs from 1 by more than ``tol`` raise
    ``ValueError`` instead of being rescaled (a sign of corrupt data, not of rounding).
    Zero or non-finite quaternions always raise.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"{name} must have a last axis of length 4 (x, y, z, w), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.all(np.isfinite(q.reshape(-1, 4)), axis=-1)).ravel()
        raise ValueError(f"{name} has non-finite values at index {int(bad[0])}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    flat = n.reshape(-1)
    if np.any(flat < 1e-12):
        raise ValueError(f"{name} has a zero quaternion at index {int(np.argmax(flat < 1e-12))}")
    if tol is not None:
        off = np.abs(flat - 1.0)
        if np.any(off > tol):
            i = int(np.argmax(off > tol))
            raise ValueError(
                f"{name} is not a unit quaternion at index {i} (norm {flat[i]:.6g}, tolerance {tol}); "
                "store unit quaternions in (x, y, z, w) order"
            )
    return q / n


def quat_continuity(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 of ``q`` (T, 4) so that consecutive quaternions have a
    non-negative dot product. q and -q are the same rotation; interpolation and
    learning need the representative that does not jump."""
    q = np.array(q, dtype=np.float64, copy=True)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quat must have shape (T, 4), got {q.shape}")
    if len(q) < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    # A flip at step i flips every later quaternion relative to the raw sequence.
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) xyzw -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) xyzw with w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(m.shape[:-2] + (4,))


def quat_slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation between paired unit quaternions.

    q0, q1: (..., 4) xyzw; s: fraction in [0, 1], broadcast against (...).
    Takes the shorter arc (flips q1 when the dot product is negative).
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9
    safe = np.where(near, 1.0, sin_t)
    w0 = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w1 = np.where(near, s, np.sin(s * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians, in [0, pi], between paired unit quaternions (..., 4)."""
    dot = np.abs(np.sum(np.asarray(q0, float) * np.asarray(q1, float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def rot6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """The continuous 6D rotation representation (Zhou et al., CVPR 2019) -> matrices.

    r6: (..., 6), the first two columns of a rotation matrix, [a1; a2], unnormalised.
    Gram–Schmidt: b1 = a1/|a1|, b2 = unit(a2 - (b1.a2) b1), b3 = b1 x b2.
    Returns (..., 3, 3) with columns b1, b2, b3.
    """
    r6 = np.asarray(r6, dtype=np.float64)
    if r6.shape[-1] != 6:
        raise ValueError(f"r6 must have a last axis of length 6, got shape {r6.shape}")
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2p / np.linalg.norm(a2p, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_rot6d(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> 6D representation (..., 6): first column, then second."""
    m = np.asarray(m, dtype=np.float64)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def dct2_basis(m: int, k: int | None = None) -> np.ndarray:
    """Orthonormal DCT-II basis Phi of shape (m, k) (columns are basis vectors).

    Phi[n, j] = c_j cos(pi (n + 1/2) j / m), c_0 = sqrt(1/m), c_j = sqrt(2/m).
    For a signal x of length m, ``Phi.T @ x`` equals ``scipy.fft.dct(x, norm='ortho')[:k]``
    and ``Phi @ alpha`` inverts it when k = m (eq. 7 of the paper keeps k = K_c).
    """
    if m < 1:
        raise ValueError(f"m must be >= 1, got {m}")
    k = m if k is None else k
    if not 1 <= k <= m:
        raise ValueError(f"k must be in [1, m={m}], got {k}")
    n = np.arange(m)[:, None]
    j = np.arange(k)[None, :]
    phi = np.cos(np.pi * (n + 0.5) * j / m) * np.sqrt(2.0 / m)
    phi[:, 0] = np.sqrt(1.0 / m)
    return phi
