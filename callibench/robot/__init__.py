"""Robot replay in MuJoCo: a UR5e-class arm with a brush at its flange, the paper on a table,
differential IK as a convex QP (cvxpy), and execution by position servos.

Entry point for other parts (evaluation, /s rendering of executed poses)::

    from callibench.robot import replay
    result = replay(trajectory, "builtin")      # or "menagerie:universal_robots_ur5e"
    result.executed   # Trajectory the arm wrote (paper frame, mm, xyzw)
    result.report     # JSON-able dict: tracking, reachability, limits, timing, arm, placement, rates

Pictures of the arm writing (offscreen MuJoCo through EGL or OSMesa)::

    from callibench.robot.render import render_replay_frames
    render_replay_frames(scene, result.q_exec, result.executed, "frames/", every=10, gif=True)

Heavy imports (mujoco, cvxpy) happen inside the functions, so importing this package is cheap.
"""

from __future__ import annotations

from typing import Any

__all__ = ["replay", "build_scene", "IKParams", "ExecParams", "ReplayResult", "Placement", "BrushTool"]


def __getattr__(name: str) -> Any:
    if name in ("replay", "ExecParams", "ReplayResult"):
        from . import execute

        return getattr(execute, name)
    if name in ("build_scene", "Placement", "BrushTool"):
        from . import scene

        return getattr(scene, name)
    if name == "IKParams":
        from .ik import IKParams

        return IKParams
    raise AttributeError(f"module 'callibench.robot' has no attribute {name!r}")
