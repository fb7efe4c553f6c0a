"""Trajectory preprocessing of the paper's Sec. IV-D, and rigid (Kabsch) alignment.

Steps, applied identically to prediction and reference:

1. Equal arc-length resampling of the whole tip path to ``n`` points (3-D arc length
   of the tip positions; orientations slerped at the same positions).
2. xy-centre alignment: each path is translated in x and y so that the mean of its
   resampled xy points is the origin. z is left in the paper frame (z = 0 is the paper
   surface, which prediction and reference share), as the paper translates xy only.

The RMSE, Fréchet and orientation metrics then apply one more rigid alignment of the
prediction onto the reference: the least-squares rotation about all three axes plus a
3-D translation, no scale (Kabsch); ``rotation="z"`` restricts it to rotations about
the paper normal. See ``docs/metrics.md`` for why 3-D is the default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..trajectory import Trajectory, resample_polyline
from ._validate import as_path, check_n_points

__all__ = ["DEFAULT_N_POINTS", "PreparedPaths", "prepare_paths", "resample_path", "kabsch"]

#: Default number of points after equal arc-length resampling.
DEFAULT_N_POINTS = 256


def resample_path(
    name: str, path: Trajectory | np.ndarray, n: int, *, orientation: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Resample a trajectory argument to ``n`` points equally spaced in 3-D arc length.

    Args:
        name: argument name used in error messages.
        path: a Trajectory, an (N, 3) array of positions in mm, or an (N, 7) array of
            positions then unit quaternions xyzw; N >= 2.
        n: number of output points, >= 2.
        orientation: resample orientations too; False skips the slerp and returns None
            for them (positions are the same either way).

    Returns:
        (positions (n, 3) mm, quaternions (n, 4) xyzw or None when ``path`` carries no
        orientation). Endpoints are kept; a path of zero length gives ``n`` copies of its
        first point (orientations then follow the frames evenly in time; in frame index
        for an array).
    """
    n = check_n_points(n)
    pos, quat = as_path(name, path)
    if quat is None or not orientation:
        (rp,) = resample_polyline(pos, n)
        return rp, None
    traj = path if isinstance(path, Trajectory) else Trajectory(np.arange(len(pos), dtype=np.float64), pos, quat)
    rs = traj.resample_arclength(n)
    return rs.pos, rs.quat


def kabsch(
    moving: np.ndarray, fixed: np.ndarray, *, rotation: Literal["xyz", "z"] = "xyz"
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion: a proper rotation and a 3-D translation, no scale.

    Finds the rotation R (det R = +1) and translation t minimising
    sum_i |R moving_i + t - fixed_i|² (Kabsch 1976: SVD of the cross-covariance of the
    centred points, with the reflection correction).

    Args:
        moving: (N, 3) points, mm.
        fixed: (N, 3) corresponding points, mm.
        rotation: ``"xyz"`` (default) for any rotation in 3-D; ``"z"`` for rotations about
            the paper normal only (the 2-D Kabsch problem on x, y; z is only translated),
            which keeps the paper plane and the page's handedness fixed.

    Returns:
        (R (3, 3), t (3,) mm); the aligned points are ``moving @ R.T + t``.
        When the centred points are rank-deficient (all collinear, or N < 3) the
        rotation about the degenerate axes is not unique; one minimiser is returned.
    """
    a = np.asarray(moving, dtype=np.float64)
    b = np.asarray(fixed, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"moving and fixed must both have shape (N, 3), got {a.shape} and {b.shape}")
    if rotation not in ("xyz", "z"):
        raise ValueError(f"rotation must be 'xyz' (3-D) or 'z' (about the paper normal), got {rotation!r}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    k = 3 if rotation == "xyz" else 2
    h = (a - ca)[:, :k].T @ (b - cb)[:, :k]
    u, _, vt = np.linalg.svd(h)
    corr = np.ones(k)
    corr[-1] = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    r = np.eye(3)
    r[:k, :k] = vt.T @ np.diag(corr) @ u.T
    return r, cb - r @ ca


@dataclass(frozen=True)
class PreparedPaths:
    """A (prediction, reference) pair after Sec. IV-D preprocessing.

    Attributes:
        pred, ref: (n, 3) resampled, xy-centred positions, mm.
        pred_quat, ref_quat: (n, 4) xyzw orientations at the same points, or None.
        rotation: (3, 3) Kabsch rotation taking ``pred`` onto ``ref``.
        translation: (3,) mm, the matching translation.
    """

    pred: np.ndarray
    ref: np.ndarray
    pred_quat: np.ndarray | None
    ref_quat: np.ndarray | None
    rotation: np.ndarray
    translation: np.ndarray

    @property
    def pred_rigid(self) -> np.ndarray:
        """(n, 3) prediction after the additional rigid alignment onto ``ref``, mm."""
        return self.pred @ self.rotation.T + self.translation


def prepare_paths(
    pred: Trajectory | np.ndarray,
    ref: Trajectory | np.ndarray,
    *,
    n: int = DEFAULT_N_POINTS,
    orientation: bool = True,
    rotation: Literal["xyz", "z"] = "xyz",
) -> PreparedPaths:
    """Resample both paths to ``n`` points by arc length, centre their xy, and compute the
    Kabsch alignment of the prediction onto the reference.

    The whole path is compared, airborne transitions included (contact flags are not
    used): stroke counts of prediction and reference may differ, and the lifts are part
    of the executable motion.

    Args:
        pred, ref: Trajectory, (N, 3) positions in mm, or (N, 7) positions + xyzw; N >= 2.
        n: resampling size, >= 2 (default 256).
        orientation: also resample orientations (False: ``pred_quat`` and ``ref_quat``
            are None; the position metrics use this to skip the slerp).
        rotation: rotation of the rigid alignment, ``"xyz"`` (default, the registry's) or
            ``"z"``; see :func:`kabsch`.
    """
    n = check_n_points(n)
    p, pq = resample_path("pred", pred, n, orientation=orientation)
    r, rq = resample_path("ref", ref, n, orientation=orientation)
    p = p.copy()
    r = r.copy()
    p[:, :2] -= p[:, :2].mean(axis=0)
    r[:, :2] -= r[:, :2].mean(axis=0)
    rot, t = kabsch(p, r, rotation=rotation)
    return PreparedPaths(p, r, pq, rq, rot, t)
