"""Static kinematics shared by the scene and the differential IK: units, the tip Jacobian,
pose errors, damped least squares and static IK solves (single start and multistart).

This module sits below both :mod:`callibench.robot.scene` (whose ``home_q`` is a multistart
solve) and :mod:`callibench.robot.ik` (which plans with these pieces), so neither of those two
imports the other's internals: scene -> kinematics, ik -> kinematics + scene. It imports
nothing from either; the ``scene`` arguments are duck-typed (model, tcp_site, dof_adr, set_q,
tcp_world, paper_to_world, lower, upper, min_link_height, arm).

Units: positions in m inside MuJoCo, mm in the paper frame and in the weighted errors;
angles in rad, orientation errors reported in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "MM_PER_M",
    "MIN_LINK_HEIGHT_M",
    "IKParams",
    "tcp_jacobian",
    "pose_error",
    "rotvec_of_matrix",
    "weighted_error",
    "dls_step",
    "wrap_q",
    "solve_pose",
    "solve_pose_multistart",
]

MM_PER_M = 1000.0
# Arm body origins (elbow, wrists) stay this far above the table in a chosen configuration (m):
# the UR5e's links are ~0.05 m in radius, and the scene has no collisions to stop them.
MIN_LINK_HEIGHT_M = 0.08
# Below this cos(angle) (angle > ~172 deg) the antisymmetric part of R loses the axis; scipy's
# quaternion route handles that rare case (far static-IK seeds only).
_COS_NEAR_PI = -0.99


@dataclass(frozen=True)
class IKParams:
    """Differential IK settings.

    Attributes:
        control_rate_hz: IK and servo set-point rate, Hz (UR's servoj runs at up to 500 Hz;
            100 Hz keeps one QP per 10 ms, fast enough for writing speeds of ~100 mm/s).
        rot_weight_mm_per_rad: w_r, how many mm of tip error one radian of orientation error
            is worth (100 mm/rad: 1 degree ~ 1.7 mm).
        damping: Tikhonov damping on dq, mm^2/rad^2 (J's singular values are ~100-800 mm/rad,
            so 1.0 biases a step by < 1e-4 away from singularities and bounds it near them).
        limit_margin_rad: distance kept from the joint position limits, rad.
        speed_fraction: the plan's joint speeds stay below this fraction of the limits, leaving
            the servos headroom to overshoot without exceeding the real limit.
        pos_tol_mm, rot_tol_deg: a step whose residual exceeds either is reported (mm, degrees).
        solver: cvxpy solver name, "CLARABEL" (interior point, default) or "OSQP" (ADMM), for
            the steps whose QP has an active bound (and for every step on the reference path).
    """

    control_rate_hz: float = 100.0
    rot_weight_mm_per_rad: float = 100.0
    damping: float = 1.0
    limit_margin_rad: float = 1e-3
    speed_fraction: float = 0.9
    pos_tol_mm: float = 1.0
    rot_tol_deg: float = 2.0
    solver: str = "CLARABEL"

    def __post_init__(self) -> None:
        if not self.control_rate_hz > 0:
            raise ValueError(f"control_rate_hz must be > 0 Hz, got {self.control_rate_hz}")
        if self.solver not in ("OSQP", "CLARABEL"):
            raise ValueError(f"solver must be 'OSQP' or 'CLARABEL', got {self.solver!r}")


def tcp_jacobian(scene: Any, data: Any = None) -> np.ndarray:
    """The tip Jacobian (6, n) in the world frame at the current kinematics: rows 0-2
    position in m/rad, rows 3-5 angular velocity in rad/rad (mj_jacSite)."""
    import mujoco

    d = scene.data if data is None else data
    jp = np.zeros((3, scene.model.nv))
    jr = np.zeros((3, scene.model.nv))
    mujoco.mj_jacSite(scene.model, d, jp, jr, scene.tcp_site)
    return np.vstack([jp[:, scene.dof_adr], jr[:, scene.dof_adr]])


def rotvec_of_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a rotation matrix R (3, 3): the matrix logarithm.

    From the antisymmetric part (sin(theta) * axis) and the trace (cos(theta)) with atan2, so
    small angles keep full relative precision; angles near pi go through scipy's quaternion
    route. Agrees with ``Rotation.from_matrix(R).as_rotvec()`` to ~1e-15 rad (tested).
    """
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    if c < _COS_NEAR_PI:
        return Rotation.from_matrix(R).as_rotvec()
    s = float(np.sqrt(v @ v))
    if s < 1e-300:
        return np.zeros(3)
    return v * (np.arctan2(s, c) / s)


def pose_error(p_des: np.ndarray, R_des: np.ndarray, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error from pose (p, R) to (p_des, R_des): position (3,) in the units of p, rotation vector (3,) rad
    of R_des R^T (world frame)."""
    return p_des - p, rotvec_of_matrix(R_des @ R.T)


def weighted_error(
    params: IKParams, p: np.ndarray, R: np.ndarray, J: np.ndarray, p_des: np.ndarray, R_des: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The weighted linearisation at a pose already computed: tip (p (3,) m, R (3, 3)) and its
    Jacobian J (6, n). Returns (A (6, n) in mm/rad, b (6,) in mm, pos error mm, rot error deg)."""
    ep, er = pose_error(p_des, R_des, p, R)
    w = params.rot_weight_mm_per_rad
    A = np.vstack([J[:3] * MM_PER_M, J[3:] * w])
    b = np.concatenate([ep * MM_PER_M, er * w])
    return A, b, float(np.linalg.norm(ep) * MM_PER_M), float(np.degrees(np.linalg.norm(er)))


def _weighted(scene: Any, params: IKParams, data: Any, p_des: np.ndarray, R_des: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(A (6, n), b (6,), pos error mm, rot error deg) at the current kinematics of ``data``."""
    p, R = scene.tcp_world(data)
    return weighted_error(params, p, R, tcp_jacobian(scene, data), p_des, R_des)


def dls_step(A: np.ndarray, b: np.ndarray, damping: float) -> np.ndarray:
    """Plain damped least squares: dq = A^T (A A^T + damping I)^-1 b (no limits)."""
    return A.T @ np.linalg.solve(A @ A.T + damping * np.eye(A.shape[0]), b)


def wrap_q(scene: Any, q: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] where the joint range allows it, leaving room to turn either way."""
    w = (q + np.pi) % (2 * np.pi) - np.pi
    ok = (w >= scene.lower) & (w <= scene.upper)
    return np.where(ok, w, q)


def solve_pose(
    scene: Any,
    pos_mm: np.ndarray,
    quat: np.ndarray,
    q0: np.ndarray,
    *,
    params: IKParams = IKParams(),
    iters: int = 300,
    tol_mm: float = 1e-3,
    tol_deg: float = 1e-3,
    data: Any = None,
) -> tuple[np.ndarray, bool, tuple[float, float]]:
    """Static IK for one paper-frame pose (mm, xyzw) from joints ``q0`` (n,) rad by damped
    least squares clipped to the joint limits.

    Returns (q (n,), converged, (position error mm, orientation error deg)).
    """
    import mujoco

    d = data if data is not None else mujoco.MjData(scene.model)
    p_des, R_des = scene.paper_to_world(np.asarray(pos_mm, float), np.asarray(quat, float))
    lo, hi = scene.lower + params.limit_margin_rad, scene.upper - params.limit_margin_rad
    q = np.clip(np.asarray(q0, float).copy(), lo, hi)
    err = (np.inf, np.inf)
    for _ in range(iters):
        scene.set_q(q, d)
        A, b, e_mm, e_deg = _weighted(scene, params, d, p_des, R_des)
        err = (e_mm, e_deg)
        if e_mm < tol_mm and e_deg < tol_deg:
            return q, True, err
        dq = dls_step(A, b, params.damping)
        step = np.abs(dq).max()
        if step > 0.3:  # keep far-away solves inside the region where the linearisation holds
            dq *= 0.3 / step
        q = np.clip(q + dq, lo, hi)
    scene.set_q(q, d)
    _, _, e_mm, e_deg = _weighted(scene, params, d, p_des, R_des)
    return q, bool(e_mm < tol_mm and e_deg < tol_deg), (e_mm, e_deg)


def _seeds(n: int) -> list[np.ndarray]:
    """Elbow-up / elbow-down, wrist-flipped seeds around the base (UR-style arms)."""
    out = []
    for pan in np.linspace(-np.pi, np.pi, 6, endpoint=False):
        for lift, elbow in ((-np.pi / 2, np.pi / 2), (-np.pi / 2, -np.pi / 2), (-np.pi / 4, np.pi / 2), (-3 * np.pi / 4, -np.pi / 2)):
            for w2 in (np.pi / 2, -np.pi / 2):
                q = np.zeros(n)
                q[:6] = [pan, lift, elbow, -np.pi / 2, w2, 0.0][: min(n, 6)]
                out.append(q)
    return out


def solve_pose_multistart(
    scene: Any, pos_mm: np.ndarray, quat: np.ndarray, *, params: IKParams = IKParams()
) -> tuple[np.ndarray, bool, tuple[float, float]]:
    """Static IK from a fixed set of seeds; among converged solutions with the elbow and wrists
    at least MIN_LINK_HEIGHT_M above the table, picks the one farthest from singularity
    (largest smallest singular value of the weighted Jacobian).
    Returns (q, converged, (pos error mm, rot error deg)) like :func:`solve_pose`."""
    import mujoco

    d = mujoco.MjData(scene.model)
    best, best_score, best_fail = None, -np.inf, None
    for seed in _seeds(len(scene.arm.joint_names)):
        q, ok, err = solve_pose(scene, pos_mm, quat, seed, params=params, iters=150, data=d)
        if ok:
            q = wrap_q(scene, q)
            scene.set_q(q, d)
            if scene.min_link_height(d) < MIN_LINK_HEIGHT_M:
                continue
            J = tcp_jacobian(scene, d)
            A = np.vstack([J[:3] * MM_PER_M, J[3:] * params.rot_weight_mm_per_rad])
            score = float(np.linalg.svd(A, compute_uv=False)[-1])
            if score > best_score:
                best, best_score = (q, True, err), score
        elif best_fail is None or err[0] < best_fail[2][0]:
            best_fail = (q, False, err)
    return best if best is not None else best_fail
