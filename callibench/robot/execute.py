"""Execute a planned joint trajectory in MuJoCo and record what the brush tip did.

Control: the IK set-points q_k arrive at the control rate (default 100 Hz); between two
set-points the reference is interpolated (PCHIP: C1, no overshoot past the set-points)
at the physics rate (default 1 kHz, timestep 1 ms), as a robot's trajectory
interpolator does. Each joint has a MuJoCo position servo, torque = kp (u - q) - kv qdot,
clipped to the joint's torque limit; the command is

    u = q_ref + (kv qdot_ref + tau_ref) / kp

with tau_ref the joint torque of the reference motion by inverse dynamics (mj_inverse at
q_ref, qdot_ref, qddot_ref: inertia and Coriolis terms). This makes the servo a PD on
position and velocity error plus a computed-torque feed-forward, the usual structure
of an industrial joint controller. Without feed-forward a steady motion lags by
kv qdot / kp and every acceleration by about M qddot / kp: 0.5 to 1 mm at the tip for a
100-200 mm/s stroke with these gains; with inertia alone (no Coriolis) 0.4 mm; with the
full term below 0.1 mm (measured on a 72 mm, 0.5 s smooth stroke). Gravity is
compensated on every arm body (``gravcomp``), as the arm's own controller does.

The executed tip pose is read from the ``tcp`` site at every control step and returned in
the paper frame (mm, xyzw) as a :class:`~callibench.trajectory.Trajectory` on the control
time grid, so it renders through /s like any prediction.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..geometry import quat_angle_between
from ..trajectory import Trajectory
from .ik import IKParams, IKResult, plan
from .scene import Scene, build_scene

__all__ = ["ExecParams", "ReplayResult", "execute", "replay"]


@dataclass(frozen=True)
class ExecParams:
    """Physics settings.

    Attributes:
        physics_rate_hz: MuJoCo steps per second (timestep = 1 / rate), Hz. 1 kHz resolves the
            servos (kp / armature ~ 2e4 s^-2, i.e. ~140 rad/s) with margin.
        feedforward: add (kv qdot_ref + tau_ref) / kp to the servo command (see module docstring).
    """

    physics_rate_hz: float = 1000.0
    feedforward: bool = True

    def __post_init__(self) -> None:
        if not self.physics_rate_hz > 0:
            raise ValueError(f"physics_rate_hz must be > 0 Hz, got {self.physics_rate_hz}")


@dataclass
class ReplayResult:
    """What the arm did.

    Attributes:
        executed: executed tip poses (paper frame, mm, xyzw) at the control times; contact flags
            copied from the target where it has them.
        report: the JSON-able report (see :func:`execute`).
        q_plan: (K, n) IK joint set-points, rad.
        q_exec: (K, n) joint angles reached at the control times, rad.
        ik: the IK result (targets, residuals, per-step status).
    """

    executed: Trajectory
    report: dict
    q_plan: np.ndarray
    q_exec: np.ndarray
    ik: IKResult


def _stats(x: np.ndarray) -> dict:
    return {"mean": float(np.mean(x)), "max": float(np.max(x))} if len(x) else {"mean": 0.0, "max": 0.0}


def execute(scene: Scene, ik: IKResult, params: ExecParams = ExecParams(), *, fast: bool = True) -> ReplayResult:
    """Run the joint set-points of ``ik`` on the scene's servos and record the tip.

    The arm starts at rest at the first set-point. Returns a :class:`ReplayResult` whose
    report holds: tracking errors of the executed tip against the targets (position mm,
    orientation degrees: mean, max, and the fraction of steps within the IK tolerances),
    the IK summary (reachability fraction, unreachable / too-fast / joint-limit / infeasible
    step ranges), limit violations counted over physics steps (joint position outside
    its range, joint speed above its limit, servo torque at its limit; and in the plan),
    the lowest elbow/wrist height above the table, times (simulated and wall seconds),
    the arm, its placement, the brush tool and the control and physics rates.

    ``fast`` (default) evaluates the reference once for all physics steps and logs each
    step's joint state and servo torque into arrays checked at the end of each control
    interval; ``fast=False`` is the reference loop that checks after every physics step.
    Both run the same MuJoCo steps with the same commands, so their results are equal.
    """
    import mujoco

    m, d = scene.model, mujoco.MjData(scene.model)
    m.opt.timestep = 1.0 / params.physics_rate_hz
    K, n = ik.q.shape
    kp, kv = np.asarray(scene.arm.kp), np.asarray(scene.arm.kv)
    lower, upper, vmax = scene.lower, scene.upper, scene.vel_limit
    tlim = np.asarray(scene.arm.torque_limit)

    d.qpos[scene.qpos_adr] = ik.q[0]
    d.qvel[:] = 0.0
    d.ctrl[scene.actuator_ids] = ik.q[0]
    mujoco.mj_forward(m, d)

    p_exec = np.zeros((K, 3))
    R_exec = np.zeros((K, 3, 3))
    q_exec = np.zeros((K, n))
    min_height = np.inf
    joint_viol = vel_viol = torque_sat = 0
    max_speed_ratio = 0.0
    n_phys = 0
    wall0 = time.perf_counter()

    def record(k: int) -> None:
        nonlocal min_height
        p_exec[k], R_exec[k] = scene.tcp_world(d)
        q_exec[k] = d.qpos[scene.qpos_adr]
        min_height = min(min_height, scene.min_link_height(d))

    record(0)
    # Shape-preserving C1 interpolation of the set-points: no overshoot past the knots (so no
    # new joint-limit excursions), and a reference velocity and acceleration for feed-forward.
    ref = PchipInterpolator(ik.t, ik.q, axis=0)
    dref, ddref = ref.derivative(1), ref.derivative(2)
    d_ref = mujoco.MjData(m)
    if fast:
        n_phys, joint_viol, vel_viol, max_speed_ratio, torque_sat = _run_logged(
            scene, ik, params, m, d, d_ref, ref, dref, ddref, record)
    else:
        for k in range(1, K):
            dt = ik.t[k] - ik.t[k - 1]
            steps = max(1, int(round(dt * params.physics_rate_hz)))
            m.opt.timestep = dt / steps  # the last control interval of a grid may be shorter
            ts = ik.t[k - 1] + dt * np.arange(1, steps + 1) / steps
            q_ref, qd_ref, qdd_ref = ref(ts), dref(ts), ddref(ts)
            for j in range(steps):
                u = q_ref[j]
                if params.feedforward:
                    # Torque the reference motion needs (inertia and Coriolis; gravity cancels
                    # against gravcomp inside mj_inverse), fed through the servo.
                    d_ref.qpos[scene.qpos_adr] = q_ref[j]
                    d_ref.qvel[scene.dof_adr] = qd_ref[j]
                    d_ref.qacc[scene.dof_adr] = qdd_ref[j]
                    mujoco.mj_inverse(m, d_ref)
                    u = u + (kv * qd_ref[j] + d_ref.qfrc_inverse[scene.dof_adr]) / kp
                d.ctrl[scene.actuator_ids] = u
                mujoco.mj_step(m, d)
                n_phys += 1
                q, qd = d.qpos[scene.qpos_adr], d.qvel[scene.dof_adr]
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                    raise FloatingPointError(f"MuJoCo state became non-finite at control step {k}; the set-points are unusable")
                joint_viol += int(np.sum((q < lower - 1e-6) | (q > upper + 1e-6)))
                ratio = np.abs(qd) / vmax
                vel_viol += int(np.sum(ratio > 1.0 + 1e-6))
                max_speed_ratio = max(max_speed_ratio, float(ratio.max()))
                f = d.actuator_force[scene.actuator_ids]
                torque_sat += int(np.sum(np.abs(f) >= tlim * (1 - 1e-6)))
            record(k)
    physics_wall = time.perf_counter() - wall0
    m.opt.timestep = 1.0 / params.physics_rate_hz

    pos_mm, quat = scene.world_to_paper(p_exec, R_exec)
    executed = Trajectory(ik.t.copy(), pos_mm, quat, ik.target.contact)
    e_pos = np.linalg.norm(pos_mm - ik.target.pos, axis=-1)
    e_rot = np.degrees(quat_angle_between(executed.quat, ik.target.quat))
    ikp = ik.params
    within = (e_pos <= ikp.pos_tol_mm) & (e_rot <= ikp.rot_tol_deg)
    plan_dq = np.abs(np.diff(ik.q, axis=0)) / np.diff(ik.t)[:, None]
    report = {
        **scene.describe(),
        "control_rate_hz": ikp.control_rate_hz,
        "physics_rate_hz": params.physics_rate_hz,
        "servo": {
            "kp_Nm_per_rad": list(scene.arm.kp),
            "kv_Nms_per_rad": list(scene.arm.kv),
            "feedforward": "velocity and inverse dynamics (mj_inverse at the reference)" if params.feedforward else "none",
            "gravity_compensation": True,
            "interpolation": "PCHIP through the control set-points, evaluated at the physics rate",
        },
        "n_frames": int(K),
        "tracking": {
            "position_mm": _stats(e_pos),
            "orientation_deg": _stats(e_rot),
            "within_tolerance_fraction": float(np.mean(within)),
            "tolerance": {"position_mm": ikp.pos_tol_mm, "orientation_deg": ikp.rot_tol_deg},
        },
        "ik": ik.report(),
        "reachability": float(np.mean(ik.reachable)),
        "limits": {
            "joint_limit_violations": joint_viol,
            "velocity_limit_violations": vel_viol,
            "torque_saturations": torque_sat,
            "max_speed_fraction_of_limit": max_speed_ratio,
            "counted_over": f"{n_phys} physics steps x {n} joints",
            "plan_joint_limit_violations": int(np.sum((ik.q < lower) | (ik.q > upper))),
            "plan_velocity_limit_violations": int(np.sum(plan_dq > vmax * (1 + 1e-6))),
        },
        "min_link_height_m": float(min_height),
        "timing": {
            "simulated_s": float(ik.t[-1] - ik.t[0]),
            "physics_steps": n_phys,
            "physics_wall_s": physics_wall,
            "ik_wall_s": float(np.sum(ik.solve_s)),
        },
    }
    return ReplayResult(executed, report, ik.q.copy(), q_exec, ik)


def _run_logged(scene: Scene, ik: IKResult, params: ExecParams, m: Any, d: Any, d_ref: Any,
                ref: Any, dref: Any, ddref: Any, record: Callable[[int], None]) -> tuple[int, int, int, float, int]:
    """The fast physics loop of :func:`execute`: the same mj_step calls with the same commands,
    with the reference, its feed-forward and the limit counts computed in bulk.

    Returns (physics steps, joint limit violations, speed limit violations, max speed / limit,
    torque saturations), each counted over physics steps x joints as the reference loop does.
    """
    import mujoco

    K, n = ik.q.shape
    kp, kv = np.asarray(scene.arm.kp), np.asarray(scene.arm.kv)
    dts = np.diff(ik.t)
    steps = np.maximum(1, np.round(dts * params.physics_rate_hz).astype(int))
    # Physics times of every control interval, as the reference loop builds them (same arithmetic).
    ts = np.concatenate([ik.t[k - 1] + dts[k - 1] * np.arange(1, steps[k - 1] + 1) / steps[k - 1] for k in range(1, K)])
    q_ref, qd_ref, qdd_ref = ref(ts), dref(ts), ddref(ts)
    u = q_ref
    if params.feedforward:
        # Torque the reference motion needs (inertia and Coriolis; gravity cancels against
        # gravcomp inside mj_inverse): it depends on the reference only, so it is computed ahead.
        tau = np.empty_like(q_ref)
        qa, va, aa = scene.qpos_adr, scene.dof_adr, scene.dof_adr
        for j in range(len(ts)):
            d_ref.qpos[qa] = q_ref[j]
            d_ref.qvel[va] = qd_ref[j]
            d_ref.qacc[aa] = qdd_ref[j]
            mujoco.mj_inverse(m, d_ref)
            tau[j] = d_ref.qfrc_inverse[va]
        u = q_ref + (kv * qd_ref + tau) / kp
    N = len(ts)
    q_log, qd_log, f_log = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    qa, va, act = scene.qpos_adr, scene.dof_adr, scene.actuator_ids
    j = 0
    for k in range(1, K):
        m.opt.timestep = dts[k - 1] / steps[k - 1]  # the last control interval of a grid may be shorter
        j0 = j
        for _ in range(steps[k - 1]):
            d.ctrl[act] = u[j]
            mujoco.mj_step(m, d)
            q_log[j] = d.qpos[qa]
            qd_log[j] = d.qvel[va]
            f_log[j] = d.actuator_force[act]
            j += 1
        if not (np.all(np.isfinite(q_log[j0:j])) and np.all(np.isfinite(qd_log[j0:j]))):
            raise FloatingPointError(f"MuJoCo state became non-finite at control step {k}; the set-points are unusable")
        record(k)
    lower, upper, vmax = scene.lower, scene.upper, scene.vel_limit
    tlim = np.asarray(scene.arm.torque_limit)
    ratio = np.abs(qd_log) / vmax
    return (
        N,
        int(np.sum((q_log < lower - 1e-6) | (q_log > upper + 1e-6))),
        int(np.sum(ratio > 1.0 + 1e-6)),
        float(ratio.max()) if N else 0.0,
        int(np.sum(np.abs(f_log) >= tlim * (1 - 1e-6))),
    )


def replay(
    traj: Trajectory,
    robot: str | Scene = "builtin",
    *,
    ik_params: IKParams = IKParams(),
    exec_params: ExecParams = ExecParams(),
    fast: bool = True,
) -> ReplayResult:
    """Replay a brush trajectory (paper frame, mm, xyzw) on a simulated arm: IK, then execution.

    ``robot`` is "builtin", "menagerie:<model dir>" or a built :class:`Scene`. Returns a
    :class:`ReplayResult`: ``.executed`` is the Trajectory the arm actually wrote, ``.report``
    the JSON-able report of :func:`execute` with ``timing.wall_s`` covering IK and physics.
    ``fast=False`` runs the reference paths of :func:`~callibench.robot.ik.plan` (cvxpy QP at
    every step) and :func:`execute` (checks after every physics step); the default fast paths
    give the same joints and tip to within the QP solver's tolerance. The report records which
    (``timing.path``). Raises ValueError for a trajectory with non-finite values or fewer than 2 frames.
    """
    wall0 = time.perf_counter()
    scene = robot if isinstance(robot, Scene) else build_scene(robot)
    ik = plan(scene, traj, ik_params, fast=fast)
    ik_wall = time.perf_counter() - wall0
    res = execute(scene, ik, exec_params, fast=fast)
    res.report["timing"]["path"] = "fast" if fast else "reference"
    res.report["timing"]["ik_total_wall_s"] = ik_wall
    res.report["timing"]["wall_s"] = time.perf_counter() - wall0
    return res
