"""Trajectory metrics of the paper's Sec. IV-D (Table III).

Every function takes one prediction and one reference, each a
:class:`callibench.trajectory.Trajectory`, an (N, 3) array of tip positions in mm, or
an (N, 7) array of positions then unit quaternions xyzw (N >= 2), and applies the
preprocessing of :func:`callibench.metrics.alignment.prepare_paths`: equal arc-length
resampling of the whole path to ``n`` points, then xy-centre alignment. RMSE, Fréchet
and orientation MAE add a rigid (Kabsch, 3-D by default, no scale) alignment of the prediction
onto the reference.

For a method whose output has no orientation (a Centerline turned into a vertical-brush
Trajectory by a protocol), pass only its positions (``traj.pos``), so that
:func:`orientation_mae` reports ``None`` instead of scoring the protocol's fixed brush.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..geometry import matrix_to_quat, quat_angle_between, quat_to_matrix
from ..trajectory import Trajectory
from .alignment import DEFAULT_N_POINTS, prepare_paths
from .frechet import discrete_frechet

__all__ = ["xyz_cosine", "rmse", "frechet", "orientation_mae"]

PathLike = Trajectory | np.ndarray
RotationKind = Literal["xyz", "z"]


def xyz_cosine(pred: PathLike, ref: PathLike, *, n: int = DEFAULT_N_POINTS) -> float:
    """XYZ cosine similarity of the preprocessed paths.

    With P, R the (n, 3) resampled, xy-centred positions (z kept in the paper frame):

        cos = <P, R>_F / (|P|_F |R|_F) = sum_i p_i . r_i / sqrt(sum_i |p_i|² sum_i |r_i|²)

    i.e. the cosine between the two paths read as 3n-vectors. No rigid alignment is
    applied, so a rotated or mirrored prediction scores lower; a uniformly scaled one
    (about the xy centre, with z scaled too) scores the same.

    Args:
        pred, ref: see the module docstring; positions in mm.
        n: resampling size, >= 2 (default 256).

    Returns:
        Cosine, dimensionless, in [-1, 1]; higher is better, 1 for identical paths.
        If both preprocessed paths are all zero (a single point on the paper at the xy
        centre) -> 1.0; if exactly one is -> 0.0.
    """
    pp = prepare_paths(pred, ref, n=n, orientation=False)
    npn, nrn = float(np.linalg.norm(pp.pred)), float(np.linalg.norm(pp.ref))
    if npn == 0.0 and nrn == 0.0:
        return 1.0
    if npn == 0.0 or nrn == 0.0:
        return 0.0
    c = float(np.sum(pp.pred * pp.ref)) / (npn * nrn)
    return float(np.clip(c, -1.0, 1.0))


def rmse(pred: PathLike, ref: PathLike, *, n: int = DEFAULT_N_POINTS, rotation: RotationKind = "xyz") -> float:
    """Root-mean-square position error after rigid alignment, mm.

    RMSE = sqrt(mean_i |R p_i + t - r_i|²) over the n resampled point pairs, with (R, t)
    the Kabsch alignment of the xy-centred prediction onto the xy-centred reference.

    Args:
        pred, ref: see the module docstring; positions in mm.
        n: resampling size, >= 2 (default 256).
        rotation: ``"xyz"`` (default) or ``"z"``, the rotation allowed in the rigid
            alignment (:func:`callibench.metrics.alignment.kabsch`).

    Returns:
        RMSE in mm, in [0, inf); lower is better, 0 for paths equal up to a rigid motion.
        Invariant to any rigid motion of the prediction.
    """
    pp = prepare_paths(pred, ref, n=n, orientation=False, rotation=rotation)
    diff = pp.pred_rigid - pp.ref
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


def frechet(pred: PathLike, ref: PathLike, *, n: int = DEFAULT_N_POINTS, rotation: RotationKind = "xyz") -> float:
    """Discrete Fréchet distance after rigid alignment, mm.

    :func:`callibench.metrics.frechet.discrete_frechet` between the rigidly aligned
    prediction (R p_i + t, the same Kabsch motion as :func:`rmse`) and the reference,
    both resampled to n points. The alignment minimises RMSE, not the Fréchet distance.

    Args:
        pred, ref: see the module docstring; positions in mm.
        n: resampling size, >= 2 (default 256).
        rotation: ``"xyz"`` (default) or ``"z"``, as in :func:`rmse`.

    Returns:
        Distance in mm, in [0, inf); lower is better, 0 for paths equal up to a rigid
        motion. Invariant to any rigid motion of the prediction; at least the Hausdorff
        distance between the two aligned point sets.
    """
    pp = prepare_paths(pred, ref, n=n, orientation=False, rotation=rotation)
    return discrete_frechet(pp.pred_rigid, pp.ref)


def orientation_mae(
    pred: PathLike, ref: PathLike, *, n: int = DEFAULT_N_POINTS, rotation: RotationKind = "xyz"
) -> float | None:
    """Mean angular error of brush orientation, degrees.

    Orientations are slerped at the same arc-length positions as the points. The
    prediction's orientations are rotated by the Kabsch rotation R of the position
    alignment (q'_i = R q_i, the whole predicted motion moved rigidly), then

        MAE = mean_i angle(q'_i, r_i)  in degrees,

    with angle the geodesic distance 2 arccos|<q', r>| in [0, 180] degrees
    (:func:`callibench.geometry.quat_angle_between`; q and -q are the same rotation).

    Args:
        pred, ref: see the module docstring; orientations come from a Trajectory or the
            last four columns of an (N, 7) array.
        n: resampling size, >= 2 (default 256).
        rotation: ``"xyz"`` (default) or ``"z"``, as in :func:`rmse`.

    Returns:
        MAE in degrees, in [0, 180]; lower is better; 0 for identical orientations, 180
        for every frame off by a half turn. ``None`` when ``pred`` or ``ref`` has no
        orientation (an (N, 3) array): shown as a dash in tables, as in the paper.
        When the positions are collinear the Kabsch rotation about that line is not
        unique, and so neither is this value.
    """
    pp = prepare_paths(pred, ref, n=n, rotation=rotation)
    if pp.pred_quat is None or pp.ref_quat is None:
        return None
    q_aligned = matrix_to_quat(pp.rotation @ quat_to_matrix(pp.pred_quat))
    ang = quat_angle_between(q_aligned, pp.ref_quat)
    return float(np.degrees(np.mean(ang)))
