"""The paper's Table I: three forward models driven by the recorded trajectories of a split,
each compared with the scans.

* ``centerline``: the recorded tip path projected on the paper (frames with the tip below it,
  z < 0, form the strokes), each point drawn with the width that the simulator's
  width-depth calibration (:func:`callibench.sim.calibration.width_map`, ``"sim"``,
  measured on the default brush) gives for its press depth -z, by the /m drawing function
  (:func:`callibench.protocols.render_centerline`: capsules between consecutive points,
  radius linear along each, 1 px anti-aliased edge).
* ``particle``: the particle simulator with the default :class:`~callibench.sim.BrushParams`,
  driven exactly as protocol /s drives a 6-DoF prediction (:func:`callibench.protocols.render`:
  240 Hz with substeps), so that ``oracle`` under /s reproduces this row.
* ``surrogate``: the neural contact surrogate S_psi + the differentiable soft renderer
  (:func:`callibench.forward.raster.render_states`, default settings), one line per committed
  checkpoint (:data:`SURROGATE_CHECKPOINTS`): ``surrogate`` is the checkpoint CalliMaster's
  Stage III/V were trained through (``assets/surrogate/small``, 110 trajectories of the
  200-character root), ``surrogate-small`` the small config retrained on the v2 1,000-character
  root (``assets/surrogate/small-v2``), ``surrogate-paper`` the paper config (6 blocks, width
  192) where one is trained. A ``surrogate-<config>`` line refuses a checkpoint of another
  config, and its rows record the checkpoint hash, so lines never mix.

Particle and surrogate see the same input: the trajectory resampled uniformly in time to the
surrogate's rate (120 Hz for the committed checkpoint; CalliTraj-synth is recorded at
120 Hz, so this keeps its frames). Each model's ink is scored against the scan by every
image metric of :data:`callibench.metrics.METRICS` (mIoU, clDice, PSNR, and Enc where it is
registered) by the evaluation runner (:mod:`callibench.eval.runner`: stages load -> render
-> score -> save, with the run lock and the stale-settings refusal of every run); rows have
the schema of :func:`callibench.eval.results.row_base`, protocol ``"forward"`` and method =
the model's name, which is what :func:`callibench.leaderboard.build_tables` lays out as
Table I. The surrogate's ink is also compared with the particle simulator's (its teacher) on
the same trajectory: :func:`callibench.eval.fidelity.fidelity_summary` gives the mean IoU /
clDice of surrogate vs particle and the drops mean(particle vs scan) - mean(surrogate vs scan).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..canvas import Canvas
from ..trajectory import Centerline, Trajectory
from ..hashing import file_sha256, json_hash

__all__ = [
    "FORWARD_MODELS",
    "ForwardProtocol",
    "ForwardModel",
    "depth_to_width",
    "trajectory_centerline",
    "make_models",
    "SURROGATE_CHECKPOINTS",
    "is_surrogate",
    "TABLE1_STAGES",
    "run_table1",
]

FORWARD_MODELS: tuple[str, ...] = ("centerline", "particle", "surrogate", "surrogate-small", "surrogate-paper")
_ASSETS = Path(__file__).resolve().parents[1] / "assets" / "surrogate"
# The default checkpoint folder of each surrogate line of Table I.
SURROGATE_CHECKPOINTS: dict[str, Path] = {"surrogate": _ASSETS / "small", "surrogate-small": _ASSETS / "small-v2",
                                          "surrogate-paper": _ASSETS / "paper-v2"}
TABLE1_VERSION = "1"


@dataclass(frozen=True)
class ForwardProtocol:
    """The ``forward`` protocol of one model's rows (what :func:`callibench.eval.results.row_base` reads).

    Attributes:
        model: forward model name (one of :data:`FORWARD_MODELS`).
        rate_hz: rate the trajectories are resampled to, Hz (None = as recorded; centerline).
        settings: the model's own settings (JSON-ready: calibration, brush hash, checkpoint hash).
        brush: the simulator's BrushParams where the model involves one (particle; the
            surrogate's teacher), else None.
    """

    model: str
    rate_hz: float | None
    settings: dict[str, Any] = field(default_factory=dict)
    brush: Any = None
    name: str = "forward"
    version: str = TABLE1_VERSION

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings: name, version, model, rate and the model's settings."""
        return {"name": self.name, "version": self.version, "model": self.model, "rate_hz": self.rate_hz,
                **self.settings}

    def settings_hash(self) -> str:
        """16-hex-digit hash of :meth:`to_dict`."""
        return json_hash(self.to_dict())


@dataclass
class ForwardModel:
    """One forward model: trajectory -> ink.

    Attributes:
        name: row method name. version: its version string (recorded per row).
        protocol: its :class:`ForwardProtocol`.
        render: ``render(traj, canvas) -> float32 (H, W)`` coverage in [0, 1].
        output: the output kind recorded in rows ("ink": a forward model outputs an image).
        uses_reference: False (the model sees the recorded trajectory, never the scan).
        recipe: for the models of :func:`make_models`, the arguments that rebuild the model
            (checkpoint, seed, name, calibration): it pickles as that recipe, so that a spawned
            worker process rebuilds it (``render`` is a closure); None: pickled as it is.
    """

    name: str
    version: str
    protocol: ForwardProtocol
    render: Callable[[Trajectory, Canvas], np.ndarray]
    output: str = "ink"
    uses_reference: bool = False
    recipe: tuple[str, int, str, str] | None = None

    def __reduce__(self) -> Any:
        if self.recipe is None:
            return super().__reduce__()
        return (_rebuild_model, self.recipe)


def _rebuild_model(checkpoint: str, seed: int, name: str, calibration: str) -> ForwardModel:
    """The model ``name`` of :func:`make_models` (how a :class:`ForwardModel` unpickles)."""
    return make_models(checkpoint, seed=seed, names=[name], calibration=calibration)[0]


def depth_to_width(cal: Any) -> Callable[[np.ndarray], np.ndarray]:
    """Invert a width -> tip-height calibration map into press depth (mm, >= 0) -> width (mm).

    Args:
        cal: a :class:`~callibench.sim.calibration.WidthDepthMap` (monotone knots ``width_mm``
            increasing, ``z_mm`` non-increasing; z < 0 pressed in).

    Returns:
        f(depth_mm) -> full stroke width in mm, any shape: piecewise linear through the knots
        (depth = -z); depths above the deepest knot give its width; depth 0 (a touch) gives
        the width of the first contact knot. Knots of equal depth keep the widest width.
    """
    w = np.asarray(cal.width_mm, float)
    d = -np.asarray(cal.z_mm, float)
    order = np.lexsort((-w, d))
    d, w = d[order], w[order]
    keep = np.concatenate([[True], np.diff(d) > 1e-12])
    d, w = d[keep], np.maximum.accumulate(w[keep])

    def f(depth_mm: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(depth_mm, float), d, w)

    return f


def trajectory_centerline(traj: Trajectory, width_of_depth: Callable[[np.ndarray], np.ndarray]) -> Centerline:
    """The recorded tip path projected on the paper, as a Centerline with calibrated widths.

    Args:
        traj: the recorded trajectory (tip positions in mm; z < 0 = pressed into the paper).
        width_of_depth: press depth (mm) -> full width (mm), e.g. :func:`depth_to_width`.

    Returns:
        One stroke per maximal run of frames with z < 0: its tip xy (N, 2) mm and widths
        width_of_depth(-z) (N,) mm. An empty Centerline when the tip never goes below the paper.
    """
    down = traj.pos[:, 2] < 0.0
    strokes, widths = [], []
    k, T = 0, len(down)
    while k < T:
        if not down[k]:
            k += 1
            continue
        e = k
        while e < T and down[e]:
            e += 1
        strokes.append(traj.pos[k:e, :2])
        widths.append(np.maximum(width_of_depth(-traj.pos[k:e, 2]), 0.0))
        k = e
    return Centerline(strokes, widths)


def is_surrogate(name: str) -> bool:
    """True for a surrogate line's model name (``surrogate`` or ``surrogate-<config>``)."""
    return name == "surrogate" or name.startswith("surrogate-")


def make_models(checkpoint: str | Path | None, *, seed: int = 0, names: Sequence[str] = ("centerline", "particle", "surrogate"),
                calibration: str = "sim") -> list[ForwardModel]:
    """The Table I forward models.

    Args:
        checkpoint: surrogate checkpoint folder (``model.safetensors`` + ``config.json``) of every
            surrogate model in ``names``; None: each its :data:`SURROGATE_CHECKPOINTS` folder.
        seed: the particle simulator's seed (its bristle-root sampling).
        names: which of :data:`FORWARD_MODELS` to build, in this order.
        calibration: the width-depth map name of the centerline model.

    Raises:
        ValueError: an unknown name, or a ``surrogate-<config>`` name given a checkpoint of
            another config (the field and both values named).

    Returns:
        The models, each with its protocol settings and version.
    """
    from ..forward.fidelity import surrogate_ink
    from ..forward.stage1 import simulator_version
    from ..forward.surrogate import load_checkpoint
    from ..protocols import ProtocolS, brush_hash, calibration_hash, render, render_centerline
    from ..sim import BrushParams
    from ..sim.calibration import width_map

    unknown = [n for n in names if n not in FORWARD_MODELS]
    if unknown:
        raise ValueError(f"unknown forward model(s) {unknown}; have {', '.join(FORWARD_MODELS)}")
    params = BrushParams()
    sim_v = simulator_version()
    models: list[ForwardModel] = []
    loaded: dict[str, tuple[Path, Any, dict[str, Any]]] = {}
    for n in names:
        if is_surrogate(n):
            ck_dir = Path(checkpoint) if checkpoint is not None else SURROGATE_CHECKPOINTS[n]
            m, c = load_checkpoint(ck_dir)
            want = n.split("-", 1)[1] if "-" in n else None
            got = c.get("model", {}).get("name")
            if want is not None and got != want:
                raise ValueError(f"{ck_dir}/config.json: model.name is {got!r}, but the forward model {n!r} is the "
                                 f"{want!r} config; pass a {want} checkpoint, or name the line surrogate-{got}")
            loaded[n] = (ck_dir, m, c)
    for n in names:
        if n == "centerline":
            cal = width_map(calibration)
            wod = depth_to_width(cal)

            def render_cl(traj: Trajectory, canvas: Canvas, wod: Callable[[np.ndarray], np.ndarray] = wod) -> np.ndarray:
                cl = trajectory_centerline(traj, wod)
                return render_centerline(cl, canvas, 1.0) if len(cl) else np.zeros(canvas.shape, np.float32)

            prot = ForwardProtocol("centerline", None, {"calibration": calibration,
                                                        "calibration_hash": calibration_hash(cal), "edge_px": 1.0})
            models.append(ForwardModel("centerline", f"{TABLE1_VERSION}+cal.{calibration_hash(cal)}", prot, render_cl,
                                       recipe=(str(checkpoint), int(seed), n, calibration)))
        elif n == "particle":
            # Rendered exactly as protocol /s renders a 6-DoF prediction (its rate, substeps, brush
            # and seed), so the oracle's /s row on a split is this row, sample for sample.
            s_proto = ProtocolS(brush=params)

            def render_sim(traj: Trajectory, canvas: Canvas, s_proto: ProtocolS = s_proto) -> np.ndarray:
                return render(traj, s_proto, canvas, seed=seed)

            prot = ForwardProtocol("particle", s_proto.rate_hz,
                                   {"brush_hash": brush_hash(params), "simulator_version": sim_v, "seed": int(seed),
                                    "as_protocol": "s", "s_protocol_hash": s_proto.settings_hash()}, params)
            models.append(ForwardModel("particle", f"{TABLE1_VERSION}+sim.{sim_v}", prot, render_sim,
                                       recipe=(str(checkpoint), int(seed), n, calibration)))
        else:
            ck_dir, model, cfg = loaded[n]
            rate = float(model.config.rate_hz)
            ck = file_sha256(ck_dir / "model.safetensors")[:16]

            def render_sur(traj: Trajectory, canvas: Canvas, model: Any = model, rate: float = rate) -> np.ndarray:
                tr = traj.resample_time(rate)
                return surrogate_ink(model, tr.pos, tr.quat, canvas)

            prot = ForwardProtocol(n, rate, {"checkpoint_hash": ck, "config": cfg.get("model", {}).get("name"),
                                             "teacher_simulator_version": cfg.get("simulator_version"),
                                             "renderer": "soft-sdf eps=0.25px tau_c=0.05"}, params)
            models.append(ForwardModel(n, f"{TABLE1_VERSION}+ck.{ck}", prot, render_sur,
                                       recipe=(str(ck_dir), int(seed), n, calibration)))
    return models


def _stage_load_recorded(w: Any, ctx: Any) -> None:
    """Table I needs the recorded trajectory (the models' input) and the scan (the reference)."""
    if w.sample is None:
        w.sample = ctx.source.load(w.sample_id)
    if w.sample.trajectory is None or w.sample.image is None:
        raise ValueError(f"the sample has no recorded {'trajectory' if w.sample.trajectory is None else 'scan'}")
    w.prediction = w.sample.trajectory  # saved with the ink: what drove the model


def _stage_forward_render(w: Any, ctx: Any) -> None:
    """The forward model's ink of the recorded trajectory."""
    w.rendered = np.asarray(ctx.method.render(w.sample.trajectory, w.sample.canvas), np.float32)


def _stages() -> tuple[Any, ...]:
    from .runner import Stage, stage_save, stage_score

    return (
        Stage("load", _stage_load_recorded),
        Stage("render", _stage_forward_render, timing="render_s"),
        Stage("score", stage_score, fatal=False, timing="metrics_s"),
        Stage("save", stage_save, fatal=False),
    )


TABLE1_STAGES = "load -> render -> score -> save"  # the pipeline of every Table I row (see _stages)


def run_table1(
    root: str | Path,
    models: Sequence[ForwardModel],
    out_dir: str | Path,
    *,
    split: str = "collected",
    seed: int = 0,
    limit: int | None = None,
    shard: tuple[int, int] = (0, 1),
    log: Callable[[str], None] = print,
    workers: int = 1,
) -> dict[str, Any]:
    """Drive every model with the split's recorded trajectories; append rows to ``out_dir``.

    Rows go to ``out_dir/<model>__<dataset>__<split>__forward.jsonl`` (one fsynced line at a
    time, under each file's run lock; rows of other settings in a file are refused; a rerun
    skips samples that already have a row of the same run), each model's ink to the
    ``.predictions`` folder beside it (the driving trajectory, the ink as ``render`` and the
    scan as ``input``, 8-bit). Every sample is loaded once for all models. A sample without
    a trajectory or a scan is a failed row (no values, counted).

    ``shard`` (i, n) runs the ids at positions i, i + n, ... of the (limited) split into
    ``..._shard-i-of-n.jsonl`` files (``callibench merge-results`` puts them back together).

    ``workers`` > 1 runs each model's samples over that many spawned processes
    (:func:`callibench.eval.pool.pool_rows`; the models must pickle, as those of
    :func:`make_models` do, by their recipe), one model after the other; this process alone
    appends, in the split's order, so every file is the one-process file except timings (each
    worker loads its samples itself, once per model).

    Returns {"rows": {model: [rows of this run]}, "pairs": per-sample IoU and clDice of the
    surrogate's saved ink against the particle simulator's (samples where both have one; the
    first surrogate model of ``models``, named in "surrogate"),
    "dataset", "split", "n": samples, "files": {model: path}}.
    """
    from contextlib import ExitStack

    from ..atomic import run_lock
    from .fidelity import surrogate_particle_pairs
    from .results import append_row, line_key, read_rows, refuse_other_settings, result_filename, row_base
    from .runner import RunContext, run_sample
    from .splits import load_split

    source = load_split(split, data=root)
    si, sn = shard
    if not 0 <= si < sn:
        raise ValueError(f"--shard must be i/n with 0 <= i < n, got {si}/{sn}")
    ids = (source.ids[:limit] if limit is not None else list(source.ids))[si::sn]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = _stages()
    files: dict[str, Path] = {}
    ctxs: dict[str, RunContext] = {}
    done: dict[str, set[str]] = {}
    with ExitStack() as locks:
        for m in models:
            base = row_base(m, source, m.protocol, calibration_name=None, calibration=None, seed=seed, limit=limit,
                            shard=(si, sn))
            f = out_dir / result_filename(m.name, source.dataset, source.split, m.protocol, None, (si, sn))
            locks.enter_context(run_lock(f))
            old = read_rows(f, repair=True)
            refuse_other_settings(f, old, base)
            files[m.name] = f
            ctxs[m.name] = RunContext(m, source, m.protocol, m.protocol, None, seed, f.with_suffix(".predictions"),
                                      out_dir, base, stages)
            done[m.name] = {r["sample_id"] for r in old if line_key(r) == line_key(base)}
        t_start = time.perf_counter()
        if workers > 1:
            from .pool import pool_rows

            for m in models:
                todo_m = [sid for sid in ids if sid not in done[m.name]]
                for k, (sid, row) in enumerate(pool_rows(ctxs[m.name], todo_m, workers)):
                    append_row(files[m.name], row)
                    log(f"[{m.name} {k + 1}/{len(todo_m)}] {sid} ({time.perf_counter() - t_start:.0f} s)")
            ids_loop: Sequence[str] = ()
        else:
            ids_loop = ids
        for k, sid in enumerate(ids_loop):
            todo = [m for m in models if sid not in done[m.name]]
            if not todo:
                continue
            try:
                sample = source.load(sid)
            except Exception:  # the load stage of each row records it
                sample = None
            for m in todo:
                append_row(files[m.name], run_sample(ctxs[m.name], sid, sample))
            log(f"[{k + 1}/{len(ids)}] {sid} ({time.perf_counter() - t_start:.0f} s)")
    rows = {m.name: [r for r in read_rows(files[m.name]) if line_key(r) == line_key(ctxs[m.name].base)] for m in models}
    sur = next((m.name for m in models if is_surrogate(m.name)), "surrogate")
    pairs = surrogate_particle_pairs(rows, out_dir, ids, surrogate=sur)
    return {"rows": rows, "pairs": pairs, "surrogate": sur, "dataset": source.dataset, "split": source.split,
            "n": len(ids), "files": {k: str(v) for k, v in files.items()}}
