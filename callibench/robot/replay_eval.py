"""Table IV: run a method, replay its output on the simulated arm, and score the ink the arm wrote.

For every sample of a split (:func:`callibench.eval.splits.load_split`), by the evaluation
runner's stages (:mod:`callibench.eval.runner`: load -> predict -> check -> convert -> replay
-> render -> save -> score):

1. the method predicts from the sample's ink image, exactly as :func:`callibench.eval.runner.evaluate`
   calls it (a reference such as ``oracle`` gets ``reference=sample``);
2. a Centerline becomes the /s protocol's vertical-brush Trajectory
   (:func:`callibench.protocols.centerline_to_trajectory`, with the same width -> depth
   calibration); a 6-DoF Trajectory is used as predicted;
3. the arm replays it (:func:`callibench.robot.execute.replay`: QP differential IK at the
   control rate, MuJoCo position servos at the physics rate);
4. the EXECUTED tip trajectory (paper frame, mm, xyzw, on the control time grid) is inked in
   the CalliTraj-synth v2 world (:mod:`callibench.robot.world_ink`: the world brush, ink and
   paper of the sample's calligrapher, or of one fixed, named world calligrapher for data
   without one, such as the script sets), not by the /s simulator, and scored with the same
   metrics as any prediction: image metrics against the sample's reference ink (the scan),
   trajectory metrics against the recorded trajectory where the split has one (positions
   only for a Centerline method, whose brush orientation is the protocol's, as under /s).

Protocol version 2 (this one) inks in the world; version 1 rendered the executed path with
/s. Rows of the two versions never share a line (the version is part of the settings hash,
and a results file holding rows of other robot settings is refused).

Rows have the one row schema (:mod:`callibench.eval.results`) with
``protocol = "robot"``, ``protocol_settings`` = the /s settings used to convert Centerlines,
the world ink (:meth:`RobotWorld.to_dict`), the arm and its rates (:meth:`RobotProtocol.to_dict`),
the timings ``predict_s``, ``convert_s``,
``replay_s``, ``render_s``, ``metrics_s`` (wall s) and one extra object ``row["robot"]``
(:data:`ROBOT_FIELDS`):

* ``pos_err_mean_mm``, ``pos_err_max_mm``: executed tip vs target position, mm;
* ``ori_err_mean_deg``, ``ori_err_max_deg``: executed vs target brush orientation, degrees;
* ``reachability``: fraction of control steps the IK tracked within tolerance (1 mm, 2 deg);
* ``limit_violations``: joint position + joint speed limit violations during execution,
  counted over physics steps x joints (int);
* ``unreachable_steps``: control steps not tracked (any IK status other than ``ok``:
  unreachable, too fast, at a joint limit, infeasible), so
  reachability = 1 - unreachable_steps / steps (int);
* ``exec_time_s``: simulated duration of the executed trajectory, s;
* ``wall_time_s``: wall time of IK + physics, s;
* ``arm``: arm name; ``placement``: the paper origin in the world, [x, y, z] m;
* ``control_rate_hz``, ``physics_rate_hz``;
* ``subset``: the sample subset the row belongs to (:func:`subset_info`);
* ``world_calligrapher``, ``world_seed``: whose world brush and ink wrote the executed path
  and the dataset seed they were drawn with; ``sheet_seed``: the sheet's seed
  (:func:`callibench.robot.world_ink.ink_executed`).

Beside each row's saved executed trajectory (``prediction``, the :func:`save_prediction`
format with its /s render) the full replay report is written as ``<sample id>.report.json``
(IK step ranges of every failure kind, torque saturations, lowest link height, ...).

Rows are appended by the runner (one fsynced line each, under the run lock); a rerun skips the
sample ids already present for the same run key and robot settings, and refuses to mix
rows of other robot settings into the same file.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..atomic import atomic_write_text
from ..eval.results import line_key, prediction_stem, read_rows, result_filename, row_base
from ..eval.runner import EVAL_STAGES, RunContext, SampleWork, Stage, run_rows, stage_save
from ..eval.splits import SplitSource
from ..protocols import ProtocolS, centerline_to_trajectory, load_calibration
from ..trajectory import Trajectory
from .execute import ExecParams, ReplayResult, replay
from .ik import IKParams
from .scene import BrushTool, Placement, Scene, build_scene
from .world_ink import RobotWorld, ink_executed, root_world_seed
from ..hashing import json_hash

__all__ = [
    "ROBOT_PROTOCOL",
    "ROBOT_FIELDS",
    "SUBSETS",
    "DEFAULT_SUBSET_SIZE",
    "RobotProtocol",
    "subset_info",
    "robot_result_filename",
    "robot_fields",
    "replay_evaluate",
    "summarize_robot_rows",
]

ROBOT_PROTOCOL = "robot"
ROBOT_PROTOCOL_VERSION = "2"  # 2: the executed path is inked in the CalliTraj-synth world (1: by /s)
DEFAULT_SUBSET_SIZE = 20
SUBSETS: tuple[str, ...] = ("default", "all")
ROBOT_FIELDS: tuple[str, ...] = (
    "pos_err_mean_mm",
    "pos_err_max_mm",
    "ori_err_mean_deg",
    "ori_err_max_deg",
    "reachability",
    "limit_violations",
    "unreachable_steps",
    "exec_time_s",
    "wall_time_s",
    "arm",
    "placement",
    "control_rate_hz",
    "physics_rate_hz",
    "subset",
    "world_calligrapher",
    "world_seed",
    "sheet_seed",
)
_NOT_AVERAGED = ("control_rate_hz", "physics_rate_hz", "world_seed", "sheet_seed")


@dataclass(frozen=True)
class RobotProtocol:
    """Settings of the ``robot`` protocol: what a simulated arm executed, inked in the world.

    Attributes:
        render: the /s settings used to convert Centerlines to the arm's target (not to ink).
        ink: how the executed path is inked (:class:`callibench.robot.world_ink.RobotWorld`).
        robot: "builtin" or "menagerie:<model dir>".
        ik: differential IK settings (control rate, tolerances, QP solver).
        exec: physics settings (physics rate, feed-forward).
        placement: arm and paper placement in the world (m, rad).
        tool: the brush tool at the flange (mm).
    """

    name: str = field(default=ROBOT_PROTOCOL, init=False)
    version: str = field(default=ROBOT_PROTOCOL_VERSION, init=False)
    render: ProtocolS = field(default_factory=ProtocolS)
    ink: RobotWorld = field(default_factory=RobotWorld)
    robot: str = "builtin"
    ik: IKParams = field(default_factory=IKParams)
    exec: ExecParams = field(default_factory=ExecParams)
    placement: Placement = field(default_factory=Placement)
    tool: BrushTool = field(default_factory=BrushTool)

    @property
    def brush(self) -> Any:
        """The simulator's BrushParams of the /s render."""
        return self.render.brush

    @property
    def calibration(self) -> str:
        """Width -> depth calibration used to convert Centerlines (the /s one)."""
        return self.render.calibration

    def accepts(self, output: str) -> bool:
        """Both 6-DoF and centerline methods are replayed (a Centerline through /s's conversion)."""
        return self.render.accepts(output)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings: name, version, the /s settings, the world ink, arm, rates, IK/physics
        settings, placement, tool."""
        return {
            "name": self.name,
            "version": self.version,
            "render": self.render.to_dict(),
            "ink": self.ink.to_dict(),
            "robot": self.robot,
            "control_rate_hz": self.ik.control_rate_hz,
            "physics_rate_hz": self.exec.physics_rate_hz,
            "ik": asdict(self.ik),
            "exec": asdict(self.exec),
            "placement": self.placement.to_dict(),
            "tool": asdict(self.tool),
        }

    def settings_hash(self) -> str:
        """16-hex-digit hash of :meth:`to_dict`."""
        return json_hash(self.to_dict())

    def build_scene(self) -> Scene:
        """Compile the MuJoCo scene of these settings (arm, tool, paper)."""
        return build_scene(self.robot, self.placement, self.tool)


def subset_info(subset: str, source: SplitSource) -> tuple[list[str], dict[str, Any]]:
    """The sample ids of ``subset`` of ``source`` and the JSON statement recorded in rows.

    ``default`` (Table IV): the first :data:`DEFAULT_SUBSET_SIZE` sample ids of the split in
    evaluation order (sorted ids, as :func:`callibench.eval.splits.load_split` lists them);
    ``all``: every sample. Returns (ids, {"name", "rule", "size", "split_size"}), size =
    number of ids in the subset. Raises ValueError for another name.
    """
    if subset not in SUBSETS:
        raise ValueError(f"unknown subset {subset!r} (have: {', '.join(SUBSETS)})")
    if subset == "default":
        ids = list(source.ids[:DEFAULT_SUBSET_SIZE])
        rule = f"first {DEFAULT_SUBSET_SIZE} samples of the split (sorted sample ids)"
    else:
        ids, rule = list(source.ids), "every sample of the split"
    return ids, {"name": subset, "rule": rule, "size": len(ids), "split_size": len(source.ids)}


def robot_result_filename(method: str, dataset: str, split: str, protocol: RobotProtocol, calibration: str | None,
                          shard: tuple[int, int] = (0, 1)) -> str:
    """``<method>__<dataset>__<split>__robot[__<calibration>][__<arm>][__shard-i-of-n].jsonl``: the results
    file name (:func:`callibench.eval.results.result_filename`), with the arm unless it is the built-in one."""
    return result_filename(method, dataset, split, protocol, calibration,
                           arm=None if protocol.robot == "builtin" else protocol.robot, shard=shard)


def robot_fields(report: dict[str, Any] | None, scene: Scene, protocol: RobotProtocol, subset: dict[str, Any],
                 world: dict[str, Any] | None = None) -> dict[str, Any]:
    """``row["robot"]`` from a replay report (None: the replay did not run, numbers are null) and the
    world ink's writer and sheet (``world``: :func:`callibench.robot.world_ink.ink_executed`'s info;
    None: not inked, fields null)."""
    world = world or {}
    out: dict[str, Any] = {
        "arm": scene.arm.name,
        "placement": [float(v) for v in protocol.placement.paper_origin_m],
        "control_rate_hz": float(protocol.ik.control_rate_hz),
        "physics_rate_hz": float(protocol.exec.physics_rate_hz),
        "subset": subset,
        "world_calligrapher": world.get("world_calligrapher"),
        "world_seed": world.get("world_seed"),
        "sheet_seed": world.get("sheet_seed"),
    }
    if report is None:
        out.update({k: None for k in ROBOT_FIELDS if k not in out})
        return out
    lim = report["limits"]
    n_steps = int(report["ik"]["n_steps"])
    ok = int(round(report["ik"]["reachable_fraction"] * n_steps))
    out.update(
        pos_err_mean_mm=float(report["tracking"]["position_mm"]["mean"]),
        pos_err_max_mm=float(report["tracking"]["position_mm"]["max"]),
        ori_err_mean_deg=float(report["tracking"]["orientation_deg"]["mean"]),
        ori_err_max_deg=float(report["tracking"]["orientation_deg"]["max"]),
        reachability=float(report["reachability"]),
        limit_violations=int(lim["joint_limit_violations"]) + int(lim["velocity_limit_violations"]),
        unreachable_steps=n_steps - ok,
        exec_time_s=float(report["timing"]["simulated_s"]),
        wall_time_s=float(report["timing"]["wall_s"]),
        arm=str(report["arm"]),
    )
    return out


def replay_evaluate(
    method: Any,
    source: SplitSource,
    out: str | os.PathLike,
    protocol: RobotProtocol | None = None,
    *,
    subset: str = "default",
    predictions_dir: str | os.PathLike | None = None,
    seed: int = 0,
    limit: int | None = None,
    shard: tuple[int, int] = (0, 1),
    device: str = "cpu",
    progress: bool = True,
    workers: int = 1,
) -> list[dict[str, Any]]:
    """Run ``method`` on ``subset`` of ``source``, replay each output on the arm, score the executed ink.

    Args:
        method: a registered method instance (:func:`callibench.methods.get_method`).
        source: the split (:func:`callibench.eval.splits.load_split`).
        out: JSONL results file (created with its folder).
        protocol: robot settings (default :class:`RobotProtocol()`: built-in UR5e, 100 Hz
            control, 1 kHz physics, default /s conversion, world ink).
        subset: "default" (first 20 samples, Table IV) or "all"; recorded in ``row["robot"]["subset"]``.
        predictions_dir: where executed trajectories (``.npz`` with their /s render) and full
            replay reports (``.report.json``) go (default ``<out>.predictions``).
        seed: seeds each replay's sheet (:func:`callibench.robot.world_ink.sheet_seed`).
        limit: stop after the first ``limit`` ids of the subset (rows still state the subset).
        shard: (i, n): only the ids at positions i, i + n, ... of the (limited) subset
            (``callibench merge-results`` puts the shard files back together).
        device: passed to ``method.setup``.
        progress: show a tqdm bar.
        workers: processes the samples are mapped over (1: this process); the rows are the same.

    Returns:
        Every row of this run key and these robot settings in ``out`` after the run, in file order.

    Raises:
        ValueError: an unknown subset, or ``out`` already holds rows of this run key made
            with other robot settings (write them to another file).
    """
    protocol = protocol if protocol is not None else RobotProtocol()
    subset_ids, subset_row = subset_info(subset, source)
    i, n = shard
    if not 0 <= i < n:
        raise ValueError(f"shard must satisfy 0 <= i < n, got {i}/{n}")
    ids = (subset_ids[:limit] if limit is not None else list(subset_ids))[i::n]
    out = Path(out)
    pred_dir = Path(predictions_dir) if predictions_dir is not None else out.with_suffix(".predictions")
    calibration_name = protocol.calibration if method.output == "centerline" else None
    calibration = load_calibration(protocol.calibration, protocol.brush) if calibration_name else None
    # split_n / split_ids_hash describe the subset: a robot run never covers more, so its coverage check sees it complete.
    base = row_base(method, source, protocol, calibration_name=calibration_name, calibration=calibration,
                    seed=seed, shard=(i, n), limit=limit, covered_ids=subset_ids)
    existing = [r for r in read_rows(out) if _run_key(r) == _run_key(base)]
    other = sorted({r.get("protocol_hash") for r in existing} - {base["protocol_hash"]})
    if other:
        raise ValueError(
            f"{out} already holds {method.name} robot rows of {source.split} made with other robot settings "
            f"(protocol_hash {', '.join(map(str, other))}, now {base['protocol_hash']}); write to another --out"
        )
    ctx = RunContext(method, source, protocol, protocol.render, calibration, seed, pred_dir, out.parent, base,
                     ROBOT_STAGES, timing_keys=("predict_s", "convert_s", "replay_s", "render_s", "metrics_s"),
                     save_input=False, state={"subset": subset_row, "finish": _robot_row_fields, "key": _run_key,
                                              "root_seed": root_world_seed(source.root)})

    return run_rows(ctx, out, ids, setup=functools.partial(_robot_setup, device=device), progress=progress,
                    workers=workers, desc=f"{method.name} /robot {source.split}")


def _robot_setup(ctx: RunContext, device: str = "cpu") -> None:
    """Method setup and the arm's scene: once before the first new sample, in each worker under ``--workers``."""
    if hasattr(ctx.method, "setup"):
        ctx.method.setup(device)
    ctx.state["scene"] = ctx.protocol.build_scene()


def _run_key(row: dict[str, Any]) -> tuple:
    """The rows of one robot run in its file: the line key without the arm and rate, which the
    shared ``row_base`` does not hold (other robot settings in the file are refused)."""
    return line_key(row)[:5]


def _stage_convert(w: SampleWork, ctx: RunContext) -> None:
    """The arm's target: a 6-DoF prediction as is, a Centerline through /s's conversion (once)."""
    pred = w.prediction
    w.trajectory = pred if isinstance(pred, Trajectory) else centerline_to_trajectory(pred, ctx.render_protocol,
                                                                                     ctx.calibration)


def _stage_replay(w: SampleWork, ctx: RunContext) -> None:
    """Replay the target on the arm; the executed trajectory replaces it for render and scoring."""
    assert w.trajectory is not None
    p: RobotProtocol = ctx.protocol
    res: ReplayResult = replay(w.trajectory, ctx.state["scene"], ik_params=p.ik, exec_params=p.exec)
    res.report["sample_id"] = w.sample_id
    w.extra["_report"] = res.report
    w.trajectory = res.executed
    w.prediction = res.executed  # what is saved: the executed trajectory


def _stage_render_executed(w: SampleWork, ctx: RunContext) -> None:
    """The executed trajectory inked in the world (:func:`callibench.robot.world_ink.ink_executed`)."""
    assert w.trajectory is not None and w.sample is not None
    w.rendered, w.extra["_world"] = ink_executed(w.trajectory, w.sample.meta, w.sample_id, w.sample.canvas, ctx.seed,
                                                 ctx.state["root_seed"], ctx.protocol.ink)


def _stage_save_with_report(w: SampleWork, ctx: RunContext) -> None:
    """The executed trajectory with its render, and the full replay report beside it."""
    stage_save(w, ctx)
    atomic_write_text(ctx.pred_dir / f"{prediction_stem(w.sample_id)}.report.json",
                      json.dumps(w.extra["_report"], indent=1, sort_keys=True) + "\n")


def _robot_row_fields(w: SampleWork, ctx: RunContext) -> None:
    """``row["robot"]`` of every row, failed ones included (numbers null without a replay)."""
    report = w.extra.pop("_report", None)
    w.extra["robot"] = robot_fields(report, ctx.state["scene"], ctx.protocol, ctx.state["subset"],
                                    w.extra.pop("_world", None))


_EVAL = {st.name: st for st in EVAL_STAGES}
ROBOT_STAGES: tuple[Stage, ...] = (
    _EVAL["load"],
    _EVAL["predict"],
    _EVAL["check"],
    Stage("convert", _stage_convert, timing="convert_s"),
    Stage("replay", _stage_replay, timing="replay_s"),
    Stage("render", _stage_render_executed, fatal=False, timing="render_s"),
    Stage("save", _stage_save_with_report, fatal=False),
    _EVAL["score"],
)


def summarize_robot_rows(rows: Sequence[dict[str, Any]]) -> str:
    """Plain-text summary of robot rows: the arm and subset, then the mean of each numeric robot field."""
    if not rows:
        return "no robot rows"
    rb = [r["robot"] for r in rows if r.get("robot")]
    arms = sorted({str(r["arm"]) for r in rb})
    sub = rb[0]["subset"] if rb else {}
    lines = [f"arm {', '.join(arms)}; subset {sub.get('name')}: {sub.get('rule')} "
             f"({sub.get('size')} of {sub.get('split_size')})"]
    for k in ROBOT_FIELDS:
        vals = [r[k] for r in rb if isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool)]
        if vals and k not in _NOT_AVERAGED:
            agg = f"{np.mean(vals):10.4f} mean  {np.max(vals):10.4f} max" if k.endswith("_max_mm") or k.endswith("_max_deg") \
                else f"{np.mean(vals):10.4f} mean"
            lines.append(f"  {k:18s} {agg}  (n={len(vals)})")
    return "\n".join(lines)
