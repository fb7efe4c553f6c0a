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
built once in cvxpy with Parameters (DPP) (Clarabel by default, OSQP on request).

Fast path (default, ``plan(..., fast=True)``): the objective is strictly convex (damping > 0),
so when the unconstrained minimiser dq* = (A^T A + damping I)^-1 A^T b lies inside the box it
IS the QP's optimum; that closed form (a 6x6 solve) is taken, and cvxpy is called only for the
steps where dq* leaves the box (a bound is active). The pose and Jacobian at q_k serve both the
residual of step k and the linearisation of step k + 1 (one kinematics pass per step). The
reference path (``fast=False``) solves the cvxpy QP at every step with two kinematics passes
and scipy's rotation-vector conversion, as before; both give the same joints to within the QP
solver's tolerance (tests/test_robot_ik_fast.py).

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
from .kinematics import (
    MIN_LINK_HEIGHT_M,
    MM_PER_M,
    IKParams,
    dls_step,
    pose_error,
    solve_pose,
    solve_pose_multistart,
    tcp_jacobian,
    weighted_error,
)
from .kinematics import wrap_q as _wrap_q  # noqa: F401  (kept importable under its old name)
from .scene import Scene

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
    "box_qp_closed_form",
    "STEP_STATUSES",
    "MIN_LINK_HEIGHT_M",
]

STEP_STATUSES = ("ok", "unreachable", "too_fast", "joint_limit", "infeasible")
# Solver status of a step solved in closed form (the unconstrained optimum was inside the box).
CLOSED_FORM = "closed_form"
_SOLVED = ("optimal", "optimal_inaccurate", CLOSED_FORM)


def box_qp_closed_form(A: np.ndarray, b: np.ndarray, damping: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """The optimum dq (n,) of min ||A dq - b||^2 + damping ||dq||^2 subject to lo <= dq <= hi
    when no bound is active, else None.

    With damping > 0 the objective is strictly convex, so the unconstrained minimiser
    (A^T A + damping I)^-1 A^T b is the constrained optimum whenever it lies in the box."""
    H = A.T @ A
    H[np.diag_indices_from(H)] += damping
    dq = np.linalg.solve(H, A.T @ b)
    if np.all(dq >= lo) and np.all(dq <= hi):
        return dq
    return None


def _weighted_scipy(scene: Scene, params: IKParams, data: object, p_des: np.ndarray, R_des: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The reference path's linearisation: as :func:`kinematics._weighted`, with scipy's
    matrix -> rotation vector conversion (the code before the fast path)."""
    p, R = scene.tcp_world(data)
    ep, er = p_des - p, Rotation.from_matrix(R_des @ R.T).as_rotvec()
    J = tcp_jacobian(scene, data)
    w = params.rot_weight_mm_per_rad
    A = np.vstack([J[:3] * MM_PER_M, J[3:] * w])
    b = np.concatenate([ep * MM_PER_M, er * w])
    return A, b, float(np.linalg.norm(ep) * MM_PER_M), float(np.degrees(np.linalg.norm(er)))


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
        solver_status: (K,) the cvxpy status per step ("static" for step 0, "closed_form" for a
            step whose unconstrained optimum was inside the bounds, solved without cvxpy).
        solve_s: (K,) wall time of each step's QP solve (closed form or cvxpy), s.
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
            "qp_steps": {"closed_form": sum(s == CLOSED_FORM for s in self.solver_status[1:]),
                         "cvxpy": sum(s not in ("static", CLOSED_FORM) for s in self.solver_status[1:])},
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
        bad = [s for s in self.solver_status[1:] if s not in _SOLVED]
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


def plan(scene: Scene, traj: Trajectory, params: IKParams = IKParams(), *, q_start: np.ndarray | None = None,
         fast: bool = True) -> IKResult:
    """Differential IK of ``traj`` (paper frame, mm, xyzw) at ``params.control_rate_hz``.

    Step 0 is a static solve from ``q_start`` (default the scene's home configuration,
    falling back to multistart), so the arm starts at the first pose; every later step is
    one QP (see the module docstring): in closed form where no bound is active and through
    cvxpy otherwise (``fast=True``), or through cvxpy at every step (``fast=False``, the
    reference path). Returns an :class:`IKResult`; never raises for an unreachable pose (it
    is reported), raises ValueError for non-finite input.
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

    # The cvxpy problem (and cvxpy's ~1 s import) only when a step needs it.
    qp = None if fast else DiffIKQP(n, params.damping, params.solver)
    lo_lim = scene.lower + params.limit_margin_rad
    hi_lim = scene.upper - params.limit_margin_rad
    vmax = params.speed_fraction * scene.vel_limit
    dts = np.diff(target.t)
    if fast:  # pose and Jacobian at q_{k-1}, carried from the end of the previous step
        scene.set_q(q[0], d)
        p_cur, R_cur = scene.tcp_world(d)
        J_cur = tcp_jacobian(scene, d)
    for k in range(1, K):
        qk = q[k - 1]
        if fast:
            A, b, _, _ = weighted_error(params, p_cur, R_cur, J_cur, p_des[k], R_des[k])
        else:
            scene.set_q(qk, d)
            A, b, _, _ = _weighted_scipy(scene, params, d, p_des[k], R_des[k])
        vstep = vmax * dts[k - 1]
        lo = np.maximum(lo_lim - qk, -vstep)
        hi = np.minimum(hi_lim - qk, vstep)
        lo = np.minimum(lo, hi)  # q is kept inside the limits, so this only guards rounding
        t0 = time.perf_counter()
        dq = box_qp_closed_form(A, b, params.damping, lo, hi) if fast else None
        if dq is not None:
            st = CLOSED_FORM
        else:
            if qp is None:
                qp = DiffIKQP(n, params.damping, params.solver)
            dq, st = qp.solve(A, b, lo, hi)
        solve_s[k] = time.perf_counter() - t0
        solver_status.append(st)
        if dq is None:
            q[k] = qk
            status[k] = "infeasible"
        else:
            q[k] = np.clip(qk + dq, lo_lim, hi_lim)
        scene.set_q(q[k], d)
        if fast:
            p_cur, R_cur = scene.tcp_world(d)
            J_cur = tcp_jacobian(scene, d)
            _, _, pos_err[k], rot_err[k] = weighted_error(params, p_cur, R_cur, J_cur, p_des[k], R_des[k])
        else:
            _, _, pos_err[k], rot_err[k] = _weighted_scipy(scene, params, d, p_des[k], R_des[k])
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
