"""Time one differential-IK control step: the convex QP (cvxpy, DPP, re-solved) against a
plain damped-least-squares step (numpy, no limits), on the same linearisations, in one run.

    .venv/bin/python benchmarks/robot.py [--steps 100] [--repeat 3] [--solver CLARABEL]

The linearisations come from planning a 1 s smooth 72 mm stroke with a 30 degree tilt on
the built-in UR5e at 100 Hz. Each time is the best of ``--repeat`` passes over all steps.
Ratio = QP step time / DLS step time. Also prints one full replay's timings.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from callibench.robot.execute import replay
from callibench.robot.ik import DiffIKQP, IKParams, _weighted, dls_step
from callibench.robot.scene import build_scene
from callibench.trajectory import Trajectory


def stroke(duration: float) -> Trajectory:
    n = int(duration * 100) + 1
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s = u * u * (3 - 2 * u)
    pos = np.stack([10 + 60 * s, 20 + 40 * s, 0.5 - 1.0 * s], axis=-1)
    rv = np.stack([np.zeros(n), np.radians(30) * s, np.zeros(n)], axis=-1)
    return Trajectory(t, pos, Rotation.from_rotvec(rv).as_quat())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--solver", default="CLARABEL", choices=["CLARABEL", "OSQP"])
    args = ap.parse_args(argv)

    import mujoco

    params = IKParams(solver=args.solver)
    scene = build_scene("builtin")
    res = replay(stroke(args.steps / 100.0), scene, ik_params=params)
    d = mujoco.MjData(scene.model)
    p_des, R_des = scene.paper_to_world(res.ik.target.pos, res.ik.target.quat)
    cases = []
    for k in range(1, len(res.ik.t)):
        scene.set_q(res.ik.q[k - 1], d)
        A, b, _, _ = _weighted(scene, params, d, p_des[k], R_des[k])
        v = params.speed_fraction * scene.vel_limit * (res.ik.t[k] - res.ik.t[k - 1])
        cases.append((A, b, np.maximum(scene.lower - res.ik.q[k - 1], -v), np.minimum(scene.upper - res.ik.q[k - 1], v)))

    qp = DiffIKQP(scene.arm.n, params.damping, params.solver)
    qp.solve(*cases[0])  # the first solve compiles the DPP problem; time re-solves only

    def run_qp() -> None:
        for c in cases:
            qp.solve(*c)

    def run_dls() -> None:
        for A, b, lo, hi in cases:
            np.clip(dls_step(A, b, params.damping), lo, hi)

    def best(fn) -> float:
        out = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            fn()
            out.append((time.perf_counter() - t0) / len(cases))
        return min(out)

    t_qp, t_dls = best(run_qp), best(run_dls)
    diff = max(np.abs(qp.solve(*c)[0] - np.clip(dls_step(c[0], c[1], params.damping), c[2], c[3])).max() for c in cases)
    print(f"steps: {len(cases)} linearisations of a {args.steps / 100:.2f} s stroke, built-in UR5e, 100 Hz")
    print(f"QP ({args.solver}, cvxpy DPP re-solve): {t_qp * 1e3:8.3f} ms/step")
    print(f"DLS (numpy, clipped):            {t_dls * 1e3:8.3f} ms/step")
    print(f"ratio QP / DLS: {t_qp / t_dls:.1f}x   (max |dq_QP - dq_DLS| = {diff:.2e} rad: no bound active here)")
    tm = res.report["timing"]
    print(f"replay: {tm['simulated_s']:.2f} s simulated in {tm['wall_s']:.2f} s wall "
          f"(IK {tm['ik_total_wall_s']:.2f} s incl. scene and home solve, physics {tm['physics_wall_s']:.2f} s "
          f"for {tm['physics_steps']} steps); tracking max {res.report['tracking']['position_mm']['max']:.3f} mm, "
          f"{res.report['tracking']['orientation_deg']['max']:.3f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
