"""`callibench replay` and `callibench view` (registered by cli.py).

``replay`` has two forms:

* ``callibench replay LOG.mcap``: replay one log's trajectory and print the report;
* ``callibench replay --method M --split S``: Table IV rows (protocol ``robot``) of a method on a
  split (:func:`callibench.robot.replay_eval.replay_evaluate`).

``view`` writes a rerun recording of a log or of a split's sample, optionally with a saved
prediction beside the reference, the simulator's contact footprints and the arm's replay.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

ROBOT_HELP = "arm: 'builtin' (UR5e from its DH table, offline) or 'menagerie:NAME' with $MENAGERIE_ROOT set"
DEFAULT_RUNS = "runs"


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the top-level replay and view commands."""
    root = groups["root"]
    p = root.add_parser(
        "replay",
        help="replay a CalliTraj log, or a method's outputs on a split, on a simulated arm (IK + MuJoCo)",
        description="Differential IK (convex QP, joint and speed limits) and MuJoCo execution. "
        "`replay LOG.mcap` shows its stages on stderr, writes the full report (mm, degrees, s) to a JSON "
        "file (--report), prints a few summary lines and exits 0 when every control step was reachable, "
        "1 otherwise. `replay --method M --split S` runs the method on the "
        "split's Table IV subset, replays each output, inks what the arm executed in the CalliTraj-synth "
        "world (the sample's calligrapher's brush, ink and paper; a fixed world calligrapher for the script "
        "sets) and appends result rows with protocol 'robot' to a JSONL file (a rerun resumes).",
    )
    p.add_argument("log", type=Path, nargs="?", default=None, help="CalliTraj .mcap log (first form)")
    p.add_argument("--method", default=None, help="registered method name (second form; see `callibench methods`)")
    p.add_argument("--split", default=None, help="with --method: train|val|test|collected, "
                   "regular|running|cursive|clerical (scans), regular-clean etc., or a folder of PNG/JPEG images")
    p.add_argument("--data", default=None, help="with --method: dataset root (default: the built-in data) or font data dir")
    p.add_argument("--subset", default="default", choices=("default", "all"),
                   help="with --method: 'default' = the first 20 samples of the split (Table IV), or 'all'")
    p.add_argument("--limit", type=int, default=None, help="with --method: stop after the first N samples of the subset")
    p.add_argument("--seed", type=int, default=0, help="with --method: seed of the sheets the executed paths are inked on")
    p.add_argument("--device", default="cpu", help="with --method: passed to the method's setup()")
    p.add_argument("--quiet", action="store_true", help="with --method: no progress bar")
    p.add_argument("--shard", default="0/1", help="with --method: i/n, replay every n-th sample of the subset "
                   "starting at i (merge the shard files with `callibench merge-results`)")
    p.add_argument("--workers", default=None, metavar="N",
                   help="with --method: worker processes the samples are mapped over (default: min(4, CPU count), "
                   "or $CALLIBENCH_WORKERS; 1 = in this process); the rows are the same except timings")
    p.add_argument("--robot", default="builtin", help=ROBOT_HELP)
    p.add_argument("--out", type=Path, default=None,
                   help="LOG form: write the executed trajectory as a CalliTraj log here. --method form: "
                   f"results .jsonl file or a folder for an automatically named one (default: {DEFAULT_RUNS}/)")
    p.add_argument("--report", type=Path, default=None,
                   help="LOG form: write the full report (JSON) here; '-' prints it on stdout instead. Default: "
                   f"beside --out (<out>.report.json), or {DEFAULT_RUNS}/<log name>.replay.json without --out")
    p.add_argument("--control-rate", type=float, default=100.0, help="IK / servo set-point rate, Hz (default 100)")
    p.add_argument("--physics-rate", type=float, default=1000.0, help="MuJoCo rate, Hz (default 1000)")
    p.add_argument("--frames", type=Path, default=None,
                   help="LOG form: render pictures of the arm writing into this folder (PNG per frame; MuJoCo "
                   "offscreen through EGL or OSMesa, see docs/robot.md)")
    p.add_argument("--every", type=int, default=10, help="with --frames: render every K-th control step (default 10)")
    p.add_argument("--view", default="arm", choices=("arm", "paper", "both"),
                   help="with --frames: camera on the whole arm, close on the paper, or both side by side (default arm)")
    p.add_argument("--size", default="640x480", help="with --frames: image size WIDTHxHEIGHT, px (default 640x480)")
    p.add_argument("--gif", action="store_true", help="with --frames: also write DIR/replay.gif (320 px wide)")
    p.set_defaults(func=cmd_replay)

    p = root.add_parser(
        "view",
        help="write a rerun recording (.rrd): tip path, brush poses, ink, a saved prediction, footprints, arm replay",
        description="Write a rerun recording of a log (LOG.mcap) or of a split's sample (SAMPLE_ID --split S). "
        "No viewer is needed; open the file with `rerun FILE.rrd`.",
    )
    p.add_argument("log", help="CalliTraj .mcap log, or a sample id of --split")
    p.add_argument("--split", default=None, help="the split SAMPLE_ID belongs to (see `callibench evaluate --help`)")
    p.add_argument("--data", default=None, help="dataset root of --split (default: the built-in data) or font data dir")
    p.add_argument("--out", type=Path, required=True, help="the .rrd file to write")
    p.add_argument("--prediction", type=Path, default=None,
                   help="a saved prediction (.npz of evaluate's or replay's predictions folder), or that folder "
                   "(then <folder>/<sample id>.npz), drawn beside the reference with its stored render")
    p.add_argument("--footprints", action="store_true",
                   help="also simulate the reference (and a 6-DoF prediction / the executed trajectory) through /s "
                   "and draw the contact footprint of every frame")
    p.add_argument("--footprint-every", type=int, default=1, help="draw every N-th footprint frame (default 1)")
    p.add_argument("--particle-frames", type=int, default=0, metavar="N",
                   help="also simulate the reference through /s recording its bristle particles, and draw them "
                   "(Points3D, mm; contact particles red) at N frames spread evenly over its contact frames "
                   "(memory: about 0.3 MB per simulated frame with the default brush)")
    p.add_argument("--ink-steps", type=int, default=0, metavar="N",
                   help="also log the simulated ink as it accumulates, as images at N frames spread evenly over "
                   "the contact frames (reference, and the executed trajectory / a 6-DoF prediction when drawn)")
    p.add_argument("--executed", type=Path, default=None, help="also draw this log (e.g. the --out of replay)")
    p.add_argument("--robot", default=None, help="also replay on this arm and draw it: " + ROBOT_HELP)
    p.set_defaults(func=cmd_view)


def _replay(log: Path, robot: str | Any, control_rate: float = 100.0, physics_rate: float = 1000.0):
    """Replay a log's trajectory on ``robot`` (a name or a built Scene) -> (sample, ReplayResult)."""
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
    """Dispatch the two forms of ``callibench replay``."""
    from ..errors import CliError

    if (args.log is None) == (args.method is None):
        raise CliError("give either a LOG.mcap or --method NAME --split SPLIT")
    if args.method is not None:
        if args.split is None:
            raise CliError("--method needs --split")
        if args.report is not None:
            raise CliError("--report applies to the LOG.mcap form; with --method the reports go beside the rows")
        if args.frames is not None:
            raise CliError("--frames applies to the LOG.mcap form (render one replay)")
        return _cmd_replay_method(args)
    given = [f for f in ("split", "data", "limit", "workers") if getattr(args, f) is not None]
    given += ["shard"] if args.shard != "0/1" else []
    if given:
        raise CliError(f"--{given[0]} applies to the --method form only")
    return _cmd_replay_log(args)


def _frame_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480) px; CliError for anything else."""
    from ..errors import CliError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CliError(f"--size must be WIDTHxHEIGHT in pixels (e.g. 640x480), got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise CliError(f"--size {text}: width and height must be 16..4096 px")
    return w, h


def _cmd_replay_method(args: argparse.Namespace) -> int:
    from ..eval.runner import summarize_rows
    from ..eval.splits import load_split
    from ..methods import get_method
    from .execute import ExecParams
    from .ik import IKParams
    from .replay_eval import RobotProtocol, replay_evaluate, robot_result_filename, summarize_robot_rows

    from ..eval.results import parse_shard
    from ..eval_commands import parse_workers

    shard = parse_shard(args.shard)
    workers = parse_workers(args.workers)
    method = get_method(args.method)
    protocol = RobotProtocol(robot=args.robot, ik=IKParams(control_rate_hz=args.control_rate),
                             exec=ExecParams(physics_rate_hz=args.physics_rate))
    source = load_split(args.split, args.data)
    out = Path(args.out) if args.out is not None else Path(DEFAULT_RUNS)
    if out.suffix != ".jsonl":
        cal = protocol.calibration if method.output == "centerline" else None
        out = out / robot_result_filename(method.name, source.dataset, source.split, protocol, cal, shard)
    rows = replay_evaluate(method, source, out, protocol, subset=args.subset, seed=args.seed, limit=args.limit,
                           shard=shard, device=args.device, progress=not args.quiet, workers=workers)
    print(f"{method.name} /robot on {source.dataset} {source.split}{' (synthetic)' if source.synthetic else ''}: {out}")
    print(summarize_rows(rows))
    print(summarize_robot_rows(rows))
    return 0


def _cmd_replay_log(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ..atomic import atomic_write
    from ..data.mcap_io import Sample, write_sample

    from ..errors import CliError
    from .scene import build_scene

    size = _frame_size(args.size) if args.frames is not None else None
    if args.frames is not None:
        if args.every < 1:
            raise CliError(f"--every must be >= 1 control step, got {args.every}")
        from .render import NO_GL_MESSAGE, gl_backend

        if gl_backend() is None:  # before the replay, so a machine without GL fails in a second
            raise CliError(f"--frames: {NO_GL_MESSAGE}")
    report_path = _report_path(args.report, args.out, args.log)
    _stage(f"replay {args.log}: building the arm ({args.robot})")
    scene = build_scene(args.robot)
    _stage(f"replay {args.log}: IK at {args.control_rate:g} Hz and MuJoCo at {args.physics_rate:g} Hz")
    sample, res = _replay(args.log, scene, args.control_rate, args.physics_rate)
    _stage(f"replay {args.log}: done in {res.report['timing']['wall_s']:.1f} s")
    if args.frames is not None and size is not None:
        from .render import render_replay_frames

        _stage(f"replay {args.log}: rendering frames into {args.frames}")
        rendered = render_replay_frames(scene, res.q_exec, res.executed, args.frames, every=args.every,
                                        width=size[0], height=size[1], view=args.view, gif=args.gif)
        res.report["frames"] = rendered.to_dict()
    if args.out is not None:
        meta = replace(
            sample.meta,
            generator="callibench.robot replay",
            extra={**sample.meta.extra, "robot_replay": res.report},
        )
        # No scan: the ink of what the arm wrote comes from rendering this trajectory through /s.
        write_sample(args.out, Sample(trajectory=res.executed, meta=meta))
        print(f"wrote {args.out}")
    text = json.dumps(res.report, indent=2, sort_keys=True)
    if report_path is None:
        print(text)
    else:
        report_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(report_path, "w") as f:
            f.write(text + "\n")
        print(_report_lines(res.report))
        print(f"wrote {report_path}")
    return 0 if res.report["reachability"] >= 1.0 else 1


def _stage(text: str) -> None:
    """One progress line on stderr (a replay of one log has a few long stages, no loop to count)."""
    import sys

    print(text, file=sys.stderr, flush=True)


def _report_path(report: Path | None, out: Path | None, log: Path) -> Path | None:
    """Where the LOG form writes its report: --report, else beside --out, else runs/<log>.replay.json;
    None for ``--report -`` (stdout)."""
    if report is not None:
        return None if str(report) == "-" else report
    if out is not None:
        return out.with_name(out.stem + ".report.json")
    return Path(DEFAULT_RUNS) / f"{Path(log).stem}.replay.json"


def _report_lines(report: dict[str, Any]) -> str:
    """The few numbers of a replay report a reader looks at first (mm, degrees, s)."""
    tr, ik, lim = report["tracking"], report.get("ik", {}), report.get("limits", {})
    fast = (ik.get("too_fast") or {}).get("count", 0)
    return "\n".join([
        f"arm {report.get('arm', '?')}: reachability {report['reachability']:.4f}"
        f"{f' ({fast} control steps too fast for the arm)' if fast else ''}",
        f"tracking: position {tr['position_mm']['mean']:.3f} mm mean, {tr['position_mm']['max']:.3f} mm max; "
        f"orientation {tr['orientation_deg']['mean']:.3f} deg mean, {tr['orientation_deg']['max']:.3f} deg max; "
        f"{100 * tr['within_tolerance_fraction']:.1f}% of steps within tolerance",
        f"limits: {lim.get('joint_limit_violations', 0)} joint, {lim.get('velocity_limit_violations', 0)} velocity, "
        f"{lim.get('torque_saturations', 0)} torque saturations; "
        f"simulated {report['timing']['simulated_s']:.2f} s in {report['timing']['wall_s']:.1f} s wall",
    ])


def _view_sample(args: argparse.Namespace) -> tuple[str, Any, Any, Any]:
    """(sample id, trajectory or None, image or None, canvas) of a log path or a split's sample id."""
    from ..errors import CliError

    p = Path(args.log)
    if args.split is None:
        if not p.exists() and p.suffix != ".mcap":
            raise CliError(f"{p}: no such log file; to view a sample of a split give --split (e.g. --split collected)")
        from ..data.mcap_io import read_sample

        s = read_sample(p)
        return s.meta.sample_id, s.trajectory, s.image, s.meta.canvas
    from ..errors import suggest
    from ..eval.splits import load_split

    src = load_split(args.split, args.data)
    if args.log not in src.ids:
        raise CliError(f"sample {args.log!r} is not in split {src.split}{suggest(args.log, src.ids)}")
    s = src.load(args.log)
    return args.log, s.trajectory, s.image, s.canvas


def _simulate_for_view(name: str, traj: Any, canvas: Any, *, footprints: bool, particle_frames: int,
                       ink_steps: int) -> dict[str, Any]:
    """Simulate ``traj`` once through the default /s brush (resampled as /s does) and cut what the
    recording draws from it: {"footprints": Footprints | None, "particles": ParticleFrames | None,
    "ink": InkSteps | None}. Particles are recorded only when ``particle_frames`` > 0."""
    from ..protocols import ProtocolS, resample_for_simulation
    from ..sim import simulate
    from ..viz.rerun_log import Footprints, ink_steps as cut_ink_steps, particle_frames as cut_particles

    proto = ProtocolS()
    sim_traj = resample_for_simulation(traj, proto.rate_hz, proto.max_step_mm)
    res = simulate(sim_traj, proto.brush, canvas, seed=0, ink=False, record_particles=particle_frames > 0)
    out: dict[str, Any] = {"footprints": Footprints(name, sim_traj.t, res.contours) if footprints else None,
                           "particles": None, "ink": None}
    if particle_frames > 0:
        out["particles"] = cut_particles(name, sim_traj.t, res.particles, res.in_contact, particle_frames,
                                         proto.brush.contact_eps_mm)
    if ink_steps > 0:
        out["ink"] = cut_ink_steps(name, sim_traj.t, res.contours, canvas, ink_steps)
    return out


def cmd_view(args: argparse.Namespace) -> int:
    """Write the rerun recording of ``callibench view``."""
    from ..errors import CliError
    from ..viz.rerun_log import record_trajectory

    for flag in ("particle_frames", "ink_steps", "footprint_every"):
        if getattr(args, flag) < (1 if flag == "footprint_every" else 0):
            raise CliError(f"--{flag.replace('_', '-')} must be >= {1 if flag == 'footprint_every' else 0}")
    sid, traj, image, canvas = _view_sample(args)
    if traj is None:
        raise CliError(f"sample {sid!r} has no recorded trajectory to draw (a font or image sample)")
    prediction = pred_image = None
    if args.prediction is not None:
        import numpy as np

        from ..eval.predictions import load_prediction
        from ..eval.results import prediction_stem

        pf = args.prediction / f"{prediction_stem(sid)}.npz" if args.prediction.is_dir() else args.prediction
        if not pf.exists():
            raise CliError(f"{pf}: no saved prediction")
        prediction = load_prediction(pf)
        with np.load(pf, allow_pickle=False) as z:
            pred_image = z["render"].astype(np.float32) / 255.0 if "render" in z else None
    executed = None
    if args.executed is not None:
        from ..data.mcap_io import read_sample

        executed = read_sample(args.executed).trajectory
    arm_t = arm_pts = None
    if args.robot is not None:
        from .execute import replay
        from .scene import build_scene

        scene = build_scene(args.robot)
        res = replay(traj, scene)
        executed = executed if executed is not None else res.executed
        arm_t, arm_pts = res.executed.t, scene.skeleton_mm(res.q_exec)
    sims: list[dict[str, Any]] = []
    if args.footprints or args.particle_frames or args.ink_steps:
        from ..trajectory import Trajectory

        # The reference carries the particles; the others are simulated for footprints or ink only.
        todo = [("target", traj, args.particle_frames)]
        if args.footprints or args.ink_steps:
            todo += [(n, tr, 0) for n, tr in (("executed", executed), ("prediction", prediction))
                     if isinstance(tr, Trajectory)]
        sims = [_simulate_for_view(n, tr, canvas, footprints=args.footprints, particle_frames=k, ink_steps=args.ink_steps)
                for n, tr, k in todo]

    def cut(key: str) -> list[Any] | None:
        got = [s[key] for s in sims if s[key] is not None]
        return got or None

    footprints, particles, ink = cut("footprints"), cut("particles"), cut("ink")
    out = record_trajectory(args.out, traj, executed=executed, image=image, arm_t=arm_t, arm_points_mm=arm_pts,
                            prediction=prediction, prediction_image=pred_image, footprints=footprints,
                            particles=particles, ink_accumulation=ink,
                            canvas=canvas, footprint_every=args.footprint_every, name="callibench")
    extras = [x for x, on in (("executed", executed is not None), ("arm", arm_pts is not None),
                              ("prediction", prediction is not None), ("footprints", footprints is not None),
                              ("particles", particles is not None), ("ink steps", ink is not None)) if on]
    print(f"{out}: rerun recording of {sid} ({len(traj)} poses{', ' + ', '.join(extras) if extras else ''}); "
          f"open with `rerun {out}`")
    return 0
