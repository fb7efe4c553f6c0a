"""`callibench replay LOG.mcap` and `callibench view LOG.mcap` (registered by cli.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROBOT_HELP = "arm: 'builtin' (UR5e from its DH table, offline) or 'menagerie:NAME' with $MENAGERIE_ROOT set"


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the top-level replay and view commands."""
    root = groups["root"]
    p = root.add_parser(
        "replay",
        help="replay a CalliTraj log on a simulated arm (IK + MuJoCo); prints the report (mm, degrees, s)",
        description="Differential IK (convex QP, joint and speed limits) and MuJoCo execution of a log's "
        "trajectory. Exit status 0 when every control step was tracked within tolerance, 1 otherwise.",
    )
    p.add_argument("log", type=Path, help="CalliTraj .mcap log")
    p.add_argument("--robot", default="builtin", help=ROBOT_HELP)
    p.add_argument("--out", type=Path, default=None, help="write the executed trajectory as a CalliTraj log here")
    p.add_argument("--report", type=Path, default=None, help="write the report as JSON here")
    p.add_argument("--control-rate", type=float, default=100.0, help="IK / servo set-point rate, Hz (default 100)")
    p.add_argument("--physics-rate", type=float, default=1000.0, help="MuJoCo rate, Hz (default 1000)")
    p.set_defaults(func=cmd_replay)

    p = root.add_parser("view", help="write a rerun recording (.rrd) of a log: tip path, brush poses, ink, optional arm replay")
    p.add_argument("log", type=Path, help="CalliTraj .mcap log")
    p.add_argument("--out", type=Path, required=True, help="the .rrd file to write")
    p.add_argument("--executed", type=Path, default=None, help="also draw this log (e.g. the --out of replay)")
    p.add_argument("--robot", default=None, help="also replay on this arm and draw it: " + ROBOT_HELP)
    p.set_defaults(func=cmd_view)


def _replay(log: Path, robot: str, control_rate: float = 100.0, physics_rate: float = 1000.0):
    from ..data.mcap_io import read_sample
    from .execute import ExecParams, replay
    from .ik import IKParams

    sample = read_sample(log)
    res = replay(sample.trajectory, robot, ik_params=IKParams(control_rate_hz=control_rate),
                 exec_params=ExecParams(physics_rate_hz=physics_rate))
    res.report["source_log"] = str(log)
    res.report["sample_id"] = sample.meta.sample_id
    res.report["synthetic"] = sample.meta.synthetic
    return sample, res


def cmd_replay(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ..atomic import atomic_write
    from ..data.mcap_io import Sample, write_sample

    sample, res = _replay(args.log, args.robot, args.control_rate, args.physics_rate)
    if args.out is not None:
        meta = replace(
            sample.meta,
            generator="callibench.robot replay",
            extra={**sample.meta.extra, "robot_replay": res.report},
        )
        # No scan: the ink of what the arm wrote comes from rendering this trajectory through /s.
        write_sample(args.out, Sample(trajectory=res.executed, meta=meta))
    text = json.dumps(res.report, indent=2, sort_keys=True)
    if args.report is not None:
        with atomic_write(args.report, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0 if res.report["reachability"] >= 1.0 else 1


def cmd_view(args: argparse.Namespace) -> int:
    from ..data.mcap_io import read_sample
    from ..viz.rerun_log import record_trajectory

    sample = read_sample(args.log)
    executed = read_sample(args.executed).trajectory if args.executed is not None else None
    arm_t = arm_pts = None
    if args.robot is not None:
        from .execute import replay
        from .scene import build_scene

        scene = build_scene(args.robot)
        res = replay(sample.trajectory, scene)
        executed = executed if executed is not None else res.executed
        arm_t, arm_pts = res.executed.t, scene.skeleton_mm(res.q_exec)
    out = record_trajectory(args.out, sample.trajectory, executed=executed, image=sample.image,
                            arm_t=arm_t, arm_points_mm=arm_pts, name="callibench")
    print(f"{out}: rerun recording of {sample.meta.sample_id} ({len(sample.trajectory)} poses"
          f"{', executed' if executed is not None else ''}{', arm' if arm_pts is not None else ''}); open with `rerun {out}`")
    return 0
