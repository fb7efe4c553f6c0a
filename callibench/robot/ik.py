"""Inverse kinematics for the brush tip: a static solver (damped least squares with
joint limits, multistart) and differential IK as a convex QP per control step.

Differential IK (:func:`plan`): at control step k, with the joints at q_{k-1},

    minimise   || W (J(q_{k-1}) dq - e_k) ||^2 + damping ||dq||^2
    subject to lower + margin <= q_{k-1} + dq <= upper - margin
               |dq_i| <= speed_fraction * vel_limit_i * dt_k

where e_k stacks the tip position error (mm) and the brush orientation error (rotation
vector, rad) from the pose at q_{k-1} to the target pose at step k, both in the world
frame, and W = diag(1, 1, 1, w_r, w_r, w_r) with w_r in mm/rad. J is MuJoCo's site
Jacobian (mj_jacSite) at the ``tcp`` site, position rows in mm/rad. The problem is
built once in cvxpy with Parameters (DPP) and re-solved every step (Clarabel by default, OSQP on request).

After each step the pose at q_k is compared with the target: a residual above the
tolerance marks the step ``joint_limit`` when a position bound is active and the target is
not reached, ``unreachable`` when a static solve from q_k cannot reach the target either
and no bound is active (out of the workspace), ``too_fast`` when the target could be held
but a speed bound stopped the arm getting there in one step. A solver failure marks it
``infeasible`` and leaves the joints where they were.
Errors never feed forward silently: the next step starts from the joints actually reached.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..trajectory import Trajectory
from .scene import MM_PER_M, Scene

__all__ = [
    "IKParams",
    "IKResult",
    "DiffIKQP",
    "plan",
    "solve_pose",
    "solve_pose_multistart",
    "check_reachability",
    "tcp_jacobian",
    "pose_error",
    "dls_step",
    "STEP_STATUSES",
]

# Arm body origins (elbow, wrists) stay this far above the table in a chosen configuration (m):
# the UR5e's links are ~0.05 m in radius, and the scene has no collisions to stop them.
MIN_LINK_HEIGHT_M = 0.08
STEP_STATUSES = ("ok", "unreachable", "too_fast", "joint_limit", "infeasible")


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
        solver: cvxpy solver name, "CLARABEL" (interior point, default) or "OSQP" (ADMM).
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


def tcp_jacobian(scene: Scene, data: object | None = None) -> np.ndarray:
    """The tip Jacobian (6, n) in the world frame at the current kinematics: rows 0-2
    position in m/rad, rows 3-5 angular velocity in rad/rad (mj_jacSite)."""
    import mujoco

    d = scene.data if data is None else data
    jp = np.zeros((3, scene.model.nv))
    jr = np.zeros((3, scene.model.nv))
    mujoco.mj_jacSite(scene.model, d, jp, jr, scene.tcp_site)
    return np.vstack([jp[:, scene.dof_adr], jr[:, scene.dof_adr]])


def pose_error(p_des: np.ndarray, R_des: np.ndarray, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error from pose (p, R) to (p_des, R_des): position (3,) in the units of p, rotation vector (3,) rad
    of R_des R^T (world frame)."""
    return p_des - p, Rotation.from_matrix(R_des @ R.T).as_rotvec()


def _weighted(scene: Scene, params: IKParams, data: object, p_des: np.ndarray, R_des: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(A (6, n), b (6,), pos error mm, rot error deg) at the current kinematics of ``data``."""
    p, R = scene.tcp_world(data)
    ep, er = pose_error(p_des, R_des, p, R)
    J = tcp_jacobian(scene, data)
    w = params.rot_weight_mm_per_rad
    A = np.vstack([J[:3] * MM_PER_M, J[3:] * w])
    b = np.concatenate([ep * MM_PER_M, er * w])
    return A, b, float(np.linalg.norm(ep) * MM_PER_M), float(np.degrees(np.linalg.norm(er)))


def dls_step(A: np.ndarray, b: np.ndarray, damping: float) -> np.ndarray:
    """Plain damped least squares: dq = A^T (A A^T + damping I)^-1 b (no limits)."""
    return A.T @ np.linalg.solve(A @ A.T + damping * np.eye(A.shape[0]), b)


def _wrap_q(scene: Scene, q: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] where the joint range allows it, leaving room to turn either way."""
    w = (q + np.pi) % (2 * np.pi) - np.pi
    ok = (w >= scene.lower) & (w <= scene.upper)
    return np.where(ok, w, q)


def solve_pose(
    scene: Scene,
    pos_mm: np.ndarray,
    quat: np.ndarray,
    q0: np.ndarray,
    *,
    params: IKParams = IKParams(),
    iters: int = 300,
    tol_mm: float = 1e-3,
    tol_deg: float = 1e-3,
    data: object | None = None,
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
    scene: Scene, pos_mm: np.ndarray, quat: np.ndarray, *, params: IKParams = IKParams()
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
            q = _wrap_q(scene, q)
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


class DiffIKQP:
    """The per-step differential IK QP, built once with cvxpy Parameters (DPP) and re-solved.

    Parameters A (6, n) and b (6,) are the weighted Jacobian and error; lo, hi (n,) the
    bounds on dq in rad. ``damping`` is fixed at construction (mm^2/rad^2).
    """

    def __init__(self, n: int, damping: float, solver: str = "OSQP") -> None:
        import cvxpy as cp

        self.n, self.solver = n, solver
        self.dq = cp.Variable(n)
        self.A = cp.Parameter((6, n))
        self.b = cp.Parameter(6)
        self.lo = cp.Parameter(n)
        self.hi = cp.Parameter(n)
        obj = cp.sum_squares(self.A @ self.dq - self.b) + damping * cp.sum_squares(self.dq)
        self.problem = cp.Problem(cp.Minimize(obj), [self.dq >= self.lo, self.dq <= self.hi])
        if not self.problem.is_dpp():
            raise RuntimeError("the differential IK problem is not DPP; it would be recompiled every step")
        if solver == "OSQP":
            # Tight tolerances: dq is ~1e-3 rad per step and must be accurate to ~1e-6 rad.
            self._kw = dict(solver=cp.OSQP, eps_abs=1e-8, eps_rel=1e-8, max_iter=20000, polish=True, warm_start=True)
        else:
            self._kw = dict(solver=cp.CLARABEL)

    def solve(self, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Solve for dq (n,) rad; returns (dq or None when the solver fails, cvxpy status)."""
        import cvxpy as cp

        self.A.value, self.b.value = A, b
        self.lo.value, self.hi.value = lo, hi
        try:
            self.problem.solve(**self._kw)
        except cp.error.SolverError as e:
            return None, f"solver_error: {e}"
        status = str(self.problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.dq.value is None:
            return None, status
        return np.asarray(self.dq.value, dtype=np.float64), status


@dataclass
class IKResult:
    """A planned joint trajectory and how well it reaches the targets.

    Attributes:
        t: (K,) control times, s.
        q: (K, n) joint angles, rad.
        target: the target Trajectory resampled at the control times (paper frame, mm).
        pos_err_mm: (K,) tip position residual at each step, mm.
        rot_err_deg: (K,) brush orientation residual at each step, degrees.
        status: (K,) one of STEP_STATUSES per step.
        solver_status: (K,) the cvxpy status per step ("static" for step 0).
        solve_s: (K,) wall time of each step's QP solve, s.
        params: the IK settings used.
    """

    t: np.ndarray
    q: np.ndarray
    target: Trajectory
    pos_err_mm: np.ndarray
    rot_err_deg: np.ndarray
    status: np.ndarray
    solver_status: list[str]
    solve_s: np.ndarray
    params: IKParams

    @property
    def reachable(self) -> np.ndarray:
        """(K,) bool, True where the step was tracked within tolerance."""
        return self.status == "ok"

    def report(self) -> dict:
        """JSON-able summary: reachability fraction and the step indices (as [first, last] ranges) of
        every kind of failure, with the residuals there."""
        out: dict = {
            "n_steps": int(len(self.t)),
            "reachable_fraction": float(np.mean(self.reachable)) if len(self.t) else 0.0,
            "residual_position_mm": {"mean": float(np.mean(self.pos_err_mm)), "max": float(np.max(self.pos_err_mm))},
            "residual_orientation_deg": {"mean": float(np.mean(self.rot_err_deg)), "max": float(np.max(self.rot_err_deg))},
            "qp_solver": self.params.solver,
            "qp_ms_per_step": {"mean": float(np.mean(self.solve_s[1:]) * 1e3) if len(self.t) > 1 else 0.0,
                               "max": float(np.max(self.solve_s[1:]) * 1e3) if len(self.t) > 1 else 0.0},
            "params": asdict(self.params),
        }
        for kind in STEP_STATUSES[1:]:
            idx = np.flatnonzero(self.status == kind)
            out[kind] = {
                "count": int(len(idx)),
                "step_ranges": _ranges(idx),
                "max_position_mm": float(self.pos_err_mm[idx].max()) if len(idx) else 0.0,
                "max_orientation_deg": float(self.rot_err_deg[idx].max()) if len(idx) else 0.0,
            }
        bad = [s for s in self.solver_status[1:] if s not in ("optimal", "optimal_inaccurate")]
        out["solver_failures"] = {s: bad.count(s) for s in sorted(set(bad))}
        return out


def _ranges(idx: np.ndarray) -> list[list[int]]:
    """Sorted indices -> [[first, last], ...] runs of consecutive indices."""
    if len(idx) == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [[int(a), int(b)] for a, b in zip(starts, ends)]


def _check_finite(traj: Trajectory) -> None:
    for name, arr in (("t", traj.t), ("pos", traj.pos), ("quat", traj.quat)):
        a = np.asarray(arr, float).reshape(len(traj), -1)
        bad = ~np.all(np.isfinite(a), axis=1)
        if np.any(bad):
            raise ValueError(f"trajectory {name} is not finite at frame {int(np.argmax(bad))}; the arm cannot replay it")


def plan(scene: Scene, traj: Trajectory, params: IKParams = IKParams(), *, q_start: np.ndarray | None = None) -> IKResult:
    """Differential IK of ``traj`` (paper frame, mm, xyzw) at ``params.control_rate_hz``.

    Step 0 is a static solve from ``q_start`` (default the scene's home configuration,
    falling back to multistart), so the arm starts at the first pose; every later step is
    one QP (see the module docstring). Returns an :class:`IKResult`; never raises for an
    unreachable pose (it is reported), raises ValueError for non-finite input.
    """
    import mujoco

    if len(traj) < 2:
        raise ValueError("robot replay needs a trajectory of at least 2 frames")
    _check_finite(traj)
    target = traj.resample_time(params.control_rate_hz)
    K, n = len(target), len(scene.arm.joint_names)
    p_des, R_des = scene.paper_to_world(target.pos, target.quat)
    d = mujoco.MjData(scene.model)
    d_static = mujoco.MjData(scene.model)
    q = np.zeros((K, n))
    pos_err, rot_err = np.zeros(K), np.zeros(K)
    status = np.full(K, "ok", dtype=object)
    solver_status = ["static"]
    solve_s = np.zeros(K)

    seed = scene.home_q if q_start is None else np.asarray(q_start, float)
    q0, ok, err = solve_pose(scene, target.pos[0], target.quat[0], seed, params=params, data=d)
    if not ok:
        q0m, okm, errm = solve_pose_multistart(scene, target.pos[0], target.quat[0], params=params)
        if okm or errm[0] < err[0]:
            q0, ok, err = q0m, okm, errm
    q[0] = q0
    pos_err[0], rot_err[0] = err
    if err[0] > params.pos_tol_mm or err[1] > params.rot_tol_deg:
        status[0] = "unreachable"

    qp = DiffIKQP(n, params.damping, params.solver)
    lo_lim = scene.lower + params.limit_margin_rad
    hi_lim = scene.upper - params.limit_margin_rad
    dts = np.diff(target.t)
    for k in range(1, K):
        qk = q[k - 1]
        scene.set_q(qk, d)
        A, b, _, _ = _weighted(scene, params, d, p_des[k], R_des[k])
        vstep = params.speed_fraction * scene.vel_limit * dts[k - 1]
        lo = np.maximum(lo_lim - qk, -vstep)
        hi = np.minimum(hi_lim - qk, vstep)
        lo = np.minimum(lo, hi)  # q is kept inside the limits, so this only guards rounding
        t0 = time.perf_counter()
        dq, st = qp.solve(A, b, lo, hi)
        solve_s[k] = time.perf_counter() - t0
        solver_status.append(st)
        if dq is None:
            q[k] = qk
            status[k] = "infeasible"
        else:
            q[k] = np.clip(qk + dq, lo_lim, hi_lim)
        scene.set_q(q[k], d)
        _, _, pos_err[k], rot_err[k] = _weighted(scene, params, d, p_des[k], R_des[k])
        if status[k] == "ok" and (pos_err[k] > params.pos_tol_mm or rot_err[k] > params.rot_tol_deg):
            # Why: a target the arm could hold (a static solve from here converges) but not get
            # to in one step is too fast; one it cannot hold at all is out of reach.
            _, holdable, _ = solve_pose(scene, target.pos[k], target.quat[k], q[k], params=params,
                                        iters=60, tol_mm=params.pos_tol_mm, tol_deg=params.rot_tol_deg, data=d_static)
            at_limit = bool(np.any(q[k] <= lo_lim + 1e-6) or np.any(q[k] >= hi_lim - 1e-6))
            if not holdable:
                status[k] = "joint_limit" if at_limit else "unreachable"
            elif dq is not None and np.any(np.abs(dq) >= vstep * (1 - 1e-4)):
                status[k] = "too_fast"
            else:
                status[k] = "joint_limit" if at_limit else "unreachable"
    return IKResult(target.t, q, target, pos_err, rot_err, status, solver_status, solve_s, params)


def check_reachability(
    scene: Scene,
    points_mm: np.ndarray,
    tilts_deg: tuple[float, ...] = (0.0, 45.0),
    azimuths_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
    *,
    params: IKParams = IKParams(),
) -> dict:
    """Static IK at every point (P, 3) mm of the paper frame, for the brush vertical and tilted
    by each of ``tilts_deg`` towards each of ``azimuths_deg`` (measured from paper +x).

    Each pose is solved from the home configuration, then by multistart if that fails; a
    solution counts only with the elbow and wrists MIN_LINK_HEIGHT_M above the table.
    Returns {"fraction", "n_poses", "failures": [{"point_mm", "tilt_deg", "azimuth_deg",
    "position_mm", "orientation_deg"}], "max_position_mm", "max_orientation_deg"}.
    """
    import mujoco

    d = mujoco.MjData(scene.model)
    home = scene.home_q
    failures, errs = [], []
    n = 0
    for p in np.asarray(points_mm, float).reshape(-1, 3):
        for tilt in tilts_deg:
            for az in (azimuths_deg if tilt > 0 else (0.0,)):
                # Tilt the brush axis by `tilt` towards azimuth `az`: rotate about the horizontal
                # axis perpendicular to that direction.
                axis = np.array([-np.sin(np.radians(az)), np.cos(np.radians(az)), 0.0])
                quat = Rotation.from_rotvec(axis * np.radians(tilt)).as_quat()
                q, ok, err = solve_pose(scene, p, quat, home, params=params, data=d)
                if ok:
                    scene.set_q(q, d)
                    ok = scene.min_link_height(d) >= MIN_LINK_HEIGHT_M
                if not ok:
                    q, ok, err = solve_pose_multistart(scene, p, quat, params=params)
                n += 1
                errs.append(err)
                if not ok:
                    failures.append({"point_mm": p.tolist(), "tilt_deg": tilt, "azimuth_deg": az,
                                     "position_mm": err[0], "orientation_deg": err[1]})
    e = np.array(errs)
    return {
        "fraction": 1.0 - len(failures) / max(n, 1),
        "n_poses": n,
        "failures": failures,
        "max_position_mm": float(e[:, 0].max()),
        "max_orientation_deg": float(e[:, 1].max()),
    }
