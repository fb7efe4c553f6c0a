"""The one per-sample pipeline: every result row of ``callibench evaluate``, of the robot
replay (:mod:`callibench.robot.replay_eval`) and of Table I (:mod:`callibench.eval.table1`)
is made here, by named stages run in order on one sample.

``callibench evaluate`` runs :data:`EVAL_STAGES`::

    load -> predict -> check -> render (under the protocol) -> save -> score

and :func:`finish_row` turns the sample's state into the row. A *fatal* stage (load,
predict, check; convert and replay of the robot) that raises ends the sample: its row has
no values and ``failure = {stage, error}`` (counted, never dropped). A non-fatal one
(render, save) records the failure and the later stages still run, so a prediction that
cannot be saved is still scored. Under /s a Centerline becomes a trajectory once per sample
(:attr:`SampleWork.trajectory`): the simulator renders it and the trajectory metrics score it.

:func:`run_sample` is a function of (the run's :class:`RunContext`, a sample id) alone, and
:func:`run_rows` is the loop around it (run lock, stale-settings refusal, resume, one
fsynced line per row), so samples can be mapped over worker processes that each build the
same context.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..methods import EvalSample, check_prediction
from ..trajectory import Centerline, Trajectory
from .predictions import save_prediction
from .summary import write_run_summary
from .results import (
    append_row,
    line_key,
    metric_value_problem,
    metrics_not_applicable,
    prediction_stem,
    read_rows,
    refuse_other_settings,
    row_base,
)

__all__ = [
    "Stage",
    "SampleWork",
    "RunContext",
    "EVAL_STAGES",
    "stage_load",
    "stage_predict",
    "stage_check",
    "stage_render",
    "stage_save",
    "stage_score",
    "score_prediction",
    "run_sample",
    "finish_row",
    "run_rows",
    "evaluate",
    "setup_method",
    "summarize_rows",
]


@dataclass
class SampleWork:
    """What the stages know of one sample so far.

    Attributes:
        sample_id: the sample.
        sample: the loaded :class:`~callibench.methods.EvalSample` (after ``load``).
        prediction: the method's Centerline or Trajectory (after ``predict``).
        trajectory: the prediction as a trajectory (a 6-DoF prediction itself, a Centerline
            converted by the protocol once; for the robot, the executed trajectory).
        rendered: float32 (H, W) coverage in [0, 1] of the prediction under the protocol.
        timings: seconds per timed stage (None where it did not run).
        failure: ``{"stage", "error"}`` of the first failing stage, or None.
        extra: row fields a pipeline adds (the robot's ``robot`` and replay report).
    """

    sample_id: str
    sample: EvalSample | None = None
    prediction: Trajectory | Centerline | None = None
    trajectory: Trajectory | None = None
    rendered: np.ndarray | None = None
    timings: dict[str, float | None] = field(default_factory=dict)
    failure: dict[str, str] | None = None
    prediction_file: str | None = None
    prediction_sha256: str | None = None
    metrics: dict[str, float | None] = field(default_factory=dict)
    metric_errors: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def sample_meta(self) -> dict[str, Any]:
        return dict(self.sample.meta) if self.sample is not None else {}


@dataclass(frozen=True)
class Stage:
    """A named step of the pipeline: ``run(work, ctx)``; ``timing`` names its ``timings`` key."""

    name: str
    run: Callable[[SampleWork, "RunContext"], None]
    fatal: bool = True
    timing: str | None = None


@dataclass
class RunContext:
    """Everything a stage needs that is the same for every sample of one run.

    Attributes:
        method: the method (or forward model) being scored.
        source: the split (:class:`~callibench.eval.splits.SplitSource`).
        protocol: the protocol object the rows record (``m``, ``s``, ``robot``, ``forward``).
        render_protocol: the /m or /s protocol that renders (the robot's ``render``; else ``protocol``).
        calibration: the width -> depth map of a Centerline under /s, else None.
        seed: simulator seed of the renders.
        pred_dir: folder of the saved predictions; ``base_dir``: what row paths are relative to.
        base: the fields every row of the run shares (:func:`~callibench.eval.results.row_base`).
        stages: the pipeline.
        timing_keys: the ``timings`` keys every row has, in order.
        save_input: whether the saved prediction holds the input ink.
        state: per-run objects a pipeline builds once (the robot's scene, the subset), and
            optionally ``"finish"`` (a hook run on every finished sample) and ``"key"`` (the row ->
            run key function, default :func:`~callibench.eval.results.line_key`).
    """

    method: Any
    source: Any
    protocol: Any
    render_protocol: Any
    calibration: Any
    seed: int
    pred_dir: Path
    base_dir: Path
    base: dict[str, Any]
    stages: Sequence[Stage]
    timing_keys: tuple[str, ...] = ("predict_s", "render_s", "metrics_s")
    save_input: bool = True
    state: dict[str, Any] = field(default_factory=dict)

    @property
    def uses_reference(self) -> bool:
        return bool(getattr(self.method, "uses_reference", False))


# --------------------------------------------------------------------------- stages


def stage_load(w: SampleWork, ctx: RunContext) -> None:
    """Read the sample; one without an ink image cannot be predicted from."""
    if w.sample is None:
        w.sample = ctx.source.load(w.sample_id)
    if w.sample.image is None:
        raise ValueError("the sample has no ink image to predict from")


def stage_predict(w: SampleWork, ctx: RunContext) -> None:
    """The method's one call; a reference also gets the sample as ``reference=``."""
    assert w.sample is not None
    kw = {"reference": w.sample} if ctx.uses_reference else {}
    w.prediction = ctx.method.predict(w.sample.image, w.sample.canvas, sample_id=w.sample_id, **kw)


def stage_check(w: SampleWork, ctx: RunContext) -> None:
    """The prediction is of the declared kind, non-empty and finite (:func:`check_prediction`)."""
    check_prediction(w.prediction, ctx.method.output)


def stage_render(w: SampleWork, ctx: RunContext) -> None:
    """Render under the protocol: /m draws the Centerline; /s converts a Centerline into a
    trajectory once (kept for the trajectory metrics) or resamples a Trajectory, then simulates."""
    from ..protocols import ProtocolM, centerline_to_trajectory, render_centerline, resample_for_simulation, simulate_ink

    assert w.sample is not None and w.prediction is not None
    p = ctx.render_protocol
    if isinstance(p, ProtocolM):
        if not isinstance(w.prediction, Centerline):
            raise ValueError("protocol /m draws centerlines; a 6-DoF trajectory is scored under /s only")
        w.rendered = render_centerline(w.prediction, w.sample.canvas, p.edge_px)
        return
    if isinstance(w.prediction, Centerline):
        w.trajectory = centerline_to_trajectory(w.prediction, p, ctx.calibration)
        sim_input = w.trajectory
    else:
        w.trajectory = w.prediction
        sim_input = resample_for_simulation(w.prediction, p.rate_hz, p.max_step_mm)
    w.rendered = simulate_ink(sim_input, p.brush, w.sample.canvas, ctx.seed)


def prediction_path(ctx: RunContext, sample_id: str) -> Path:
    """``<pred_dir>/<prediction stem>.npz`` (:func:`~callibench.eval.results.prediction_stem`)."""
    return ctx.pred_dir / f"{prediction_stem(sample_id)}.npz"


def stage_save(w: SampleWork, ctx: RunContext) -> None:
    """Save the prediction with its render (and input) and record its content hash."""
    assert w.prediction is not None and w.sample is not None
    ctx.pred_dir.mkdir(parents=True, exist_ok=True)
    pf = prediction_path(ctx, w.sample_id)
    w.prediction_sha256 = save_prediction(pf, w.prediction, w.rendered, w.sample.image if ctx.save_input else None)
    w.prediction_file = os.path.relpath(pf, ctx.base_dir)


def stage_score(w: SampleWork, ctx: RunContext) -> None:
    """Every metric of the registry that applies (see :func:`score_prediction`).

    A metric that applies to the row (:func:`~callibench.eval.results.metrics_not_applicable`)
    and got no value gets its reason in ``metric_errors``; when no metric at all got a value,
    the sample fails at ``score`` with those reasons, so a row of nulls is never a silent success.
    """
    assert w.sample is not None
    w.metrics, w.metric_errors = score_prediction(w.sample, w.rendered, ctx.method.output, w.trajectory)
    na = metrics_not_applicable(ctx.base)
    for name, v in w.metrics.items():
        if v is None and name not in na and name not in w.metric_errors:
            w.metric_errors[name] = _missing_reason(w, name)
    if w.failure is None and not any(v is not None for v in w.metrics.values()):
        reasons = "; ".join(f"{k}: {e}" for k, e in sorted(w.metric_errors.items())) or "no metric applies"
        w.failure = {"stage": "score", "error": f"no metric could be scored ({reasons})"}


def _missing_reason(w: SampleWork, name: str) -> str:
    """Why an applicable metric has no value although it did not raise."""
    from ..metrics import METRICS

    if METRICS[name].kind == "image":
        if w.rendered is None:
            return "not scored: there is no render (see the row's failure)"
        return "not scored: the sample has no ink image"
    if w.sample is not None and w.sample.trajectory is None:
        return "not scored: the sample has no recorded trajectory"
    if w.trajectory is None:
        return "not scored: the prediction was not converted to a trajectory (see the row's failure)"
    return "returned no value (None) for a prediction it applies to"


EVAL_STAGES: tuple[Stage, ...] = (
    Stage("load", stage_load),
    Stage("predict", stage_predict, timing="predict_s"),
    Stage("check", stage_check),
    Stage("render", stage_render, fatal=False, timing="render_s"),
    Stage("save", stage_save, fatal=False),
    Stage("score", stage_score, fatal=False, timing="metrics_s"),
)


def _checked_value(name: str, v: Any) -> float | None:
    """``v`` as a float, or ValueError naming why it is not a value of metric ``name`` (NaN, inf,
    not a number, outside the registry's declared range). ``None`` (not applicable) passes."""
    if v is None:
        return None
    if isinstance(v, (np.floating, np.integer)) and not isinstance(v, np.bool_):
        v = float(v)
    elif isinstance(v, np.ndarray) and v.shape == () and v.dtype.kind in "fiu":
        v = float(v)
    why = metric_value_problem(name, v)
    if why is not None:
        raise ValueError(why)
    return float(v)


def _metric_suite() -> tuple[list[Any], list[Any]]:
    from ..metrics import metrics_of_kind

    return metrics_of_kind("image"), metrics_of_kind("trajectory")


def empty_metrics() -> dict[str, float | None]:
    """Every registered metric, null: the values of a failed row."""
    image_specs, traj_specs = _metric_suite()
    return {s.name: None for s in image_specs + traj_specs}


def score_prediction(sample: EvalSample, rendered: np.ndarray | None, output: str,
                     trajectory: Trajectory | None) -> tuple[dict[str, float | None], dict[str, str]]:
    """Score one sample: (values by metric name, errors by metric name).

    Image metrics compare ``rendered`` with the sample's ink; trajectory metrics compare
    ``trajectory`` with the recorded one where both exist. A Centerline's converted trajectory
    has the protocol's fixed vertical brush, so only its positions are scored (orientation
    MAE stays null instead of scoring the protocol). One metric failing never loses the others:
    one that raises, or returns NaN, inf, a non-number or a value outside its declared range,
    is null with its reason in the errors.
    """
    image_specs, traj_specs = _metric_suite()
    values: dict[str, float | None] = {s.name: None for s in image_specs + traj_specs}
    errors: dict[str, str] = {}
    if rendered is not None and sample.image is not None:
        for s in image_specs:
            kw = {"canvas": sample.canvas} if getattr(s, "takes_canvas", False) else {}
            try:
                values[s.name] = _checked_value(s.name, s(rendered, sample.image, **kw))
            except Exception as e:
                errors[s.name] = f"{type(e).__name__}: {e}"
    if sample.trajectory is not None and trajectory is not None:
        p = trajectory if output == "6dof" else trajectory.pos
        for s in traj_specs:
            try:
                values[s.name] = _checked_value(s.name, s(p, sample.trajectory))
            except Exception as e:
                errors[s.name] = f"{type(e).__name__}: {e}"
    return values, errors


# --------------------------------------------------------------------------- one sample, one run


def run_sample(ctx: RunContext, sample_id: str, sample: EvalSample | None = None) -> dict[str, Any]:
    """Run the pipeline of ``ctx`` on one sample -> its complete result row.

    ``sample`` may be given when already loaded (Table I drives several models with one load).
    """
    w = SampleWork(sample_id, sample=sample, timings={k: None for k in ctx.timing_keys})
    for st in ctx.stages:
        t0 = time.perf_counter()
        try:
            st.run(w, ctx)
        except Exception as e:  # a stage failing is a row with its failure, never a lost sample
            w.failure = w.failure or {"stage": st.name, "error": f"{type(e).__name__}: {e}"}
            if st.fatal:
                w.metrics, w.metric_errors = empty_metrics(), {}
                w.prediction_file = w.prediction_sha256 = None
                break
            continue
        if st.timing:
            w.timings[st.timing] = time.perf_counter() - t0
    hook = ctx.state.get("finish")
    if hook is not None:
        hook(w, ctx)
    return finish_row(w, ctx)


def finish_row(w: SampleWork, ctx: RunContext) -> dict[str, Any]:
    """The row of a finished sample: the run's shared fields + this sample's."""
    row = dict(ctx.base, sample_id=w.sample_id)
    row.update(metrics=w.metrics or empty_metrics(), metric_errors=w.metric_errors, timings=w.timings,
               failure=w.failure, prediction=w.prediction_file, prediction_sha256=w.prediction_sha256,
               sample_meta=w.sample_meta)
    row.update(w.extra)
    return row


def run_rows(ctx: RunContext, out: Path, ids: Sequence[str], *, on_start: Callable[[], None] | None = None,
             progress: bool = True, desc: str = "", workers: int = 1,
             setup: Callable[[RunContext], None] | None = None) -> list[dict[str, Any]]:
    """Append the row of every id of ``ids`` not yet in ``out`` for this run; return the run's rows.

    Under the run lock of ``out`` (:func:`callibench.atomic.run_lock`: a second writer gets
    :class:`~callibench.errors.ResultsBusyError`); rows of other settings in ``out`` are
    refused (:func:`~callibench.eval.results.refuse_other_settings`); a half-written last
    line is repaired; ``on_start`` runs once before the first new sample (method setup).

    ``workers`` > 1 maps the samples over that many processes (:func:`callibench.eval.pool.pool_rows`):
    ``setup(ctx)`` (picklable) then runs once in each worker instead of ``on_start`` here; this
    process alone appends, in the order of ``ids``, so the file is a one-process file except timings.
    """
    from tqdm import tqdm

    from ..atomic import run_lock

    key_of = ctx.state.get("key", line_key)  # which rows of ``out`` are this run's
    key = key_of(ctx.base)
    out.parent.mkdir(parents=True, exist_ok=True)
    with run_lock(out):
        existing = read_rows(out, repair=True)
        refuse_other_settings(out, existing, ctx.base)
        done = {r["sample_id"] for r in existing if key_of(r) == key}
        todo = [s for s in ids if s not in done]
        if todo and on_start is not None and not (workers > 1 and len(todo) > 1):
            on_start()
        if workers > 1 and len(todo) > 1:
            from .pool import pool_rows

            bar = tqdm(total=len(todo), desc=desc, disable=not progress, unit="sample")
            for _sid, row in pool_rows(ctx, todo, min(workers, len(todo)), setup):
                append_row(out, row)
                bar.update(1)
            bar.close()
        else:
            if todo and on_start is None and setup is not None:
                setup(ctx)
            for sid in tqdm(todo, desc=desc, disable=not progress, unit="sample"):
                append_row(out, run_sample(ctx, sid))
        rows = [r for r in read_rows(out) if key_of(r) == key]
        write_run_summary(out, rows)  # <out stem>.summary.json, under the same lock as the rows
    return rows


def evaluate(
    method: Any,
    source: Any,
    protocol: Any,
    out: str | os.PathLike,
    *,
    predictions_dir: str | os.PathLike | None = None,
    seed: int = 0,
    limit: int | None = None,
    shard: tuple[int, int] = (0, 1),
    device: str = "cpu",
    progress: bool = True,
    workers: int = 1,
) -> list[dict[str, Any]]:
    """Evaluate ``method`` on ``source`` under ``protocol``, appending rows to the JSONL ``out``.

    Args:
        method: a registered method instance (see :mod:`callibench.methods`).
        source: the split (:func:`callibench.eval.splits.load_split`).
        protocol: :class:`~callibench.protocols.ProtocolM` or :class:`~callibench.protocols.ProtocolS`.
        out: JSONL results file (created with its folder); rows already present for the same
            run are kept and their samples skipped.
        predictions_dir: folder of per-sample ``.npz`` predictions (default ``<out>.predictions``).
        seed: simulator seed (the brush's root sampling) of /s renders.
        limit: evaluate only the first ``limit`` sample ids of the split (before sharding).
        shard: (i, n): evaluate the ids at positions i, i + n, ... of the (limited) list.
        device: passed to ``method.setup``.
        progress: show a tqdm bar.
        workers: processes the samples are mapped over (1: this process); the rows are the same.

    Returns:
        Every row of this run in ``out`` after the run (old and new), in file order.

    Raises:
        ValueError: a 6-DoF method under /m (scored under /s only), a bad shard, or ``out``
            holding rows of other settings.
        ResultsBusyError: another process is writing ``out``.
    """
    from ..protocols import ProtocolS, load_calibration

    if not protocol.accepts(method.output):
        raise ValueError(f"method {method.name!r} outputs {method.output!r}: it is scored under protocol /s only")
    i, n = shard
    if not 0 <= i < n:
        raise ValueError(f"shard must satisfy 0 <= i < n, got {i}/{n}")
    out = Path(out)
    pred_dir = Path(predictions_dir) if predictions_dir is not None else out.with_suffix(".predictions")
    ids = (source.ids[:limit] if limit is not None else list(source.ids))[i::n]
    calibration_name = protocol.calibration if isinstance(protocol, ProtocolS) and method.output == "centerline" else None
    calibration = load_calibration(protocol.calibration, protocol.brush) if calibration_name else None
    base = row_base(method, source, protocol, calibration_name=calibration_name, calibration=calibration,
                    seed=seed, shard=(i, n), limit=limit)
    ctx = RunContext(method, source, protocol, protocol, calibration, seed, pred_dir, out.parent, base, EVAL_STAGES)
    setup = functools.partial(setup_method, device=device) if hasattr(method, "setup") else None
    return run_rows(ctx, out, ids, setup=setup, progress=progress, workers=workers,
                    desc=f"{method.name} /{protocol.name} {source.split}")


def setup_method(ctx: RunContext, device: str = "cpu") -> None:
    """``ctx.method.setup(device)``: once before the first new sample, in each worker under ``--workers``."""
    ctx.method.setup(device)


def summarize_rows(rows: Sequence[dict[str, Any]]) -> str:
    """A short plain-text summary of rows: count, failures and each metric's mean."""
    from ..metrics import METRICS

    n_fail = sum(1 for r in rows if r.get("failure"))
    lines = [f"{len(rows)} samples, {n_fail} failed"]
    for name, spec in METRICS.items():
        vals = [r["metrics"][name] for r in rows if r.get("metrics", {}).get(name) is not None]
        if vals:
            arrow = "↑" if spec.higher_is_better else "↓"
            unit = f" {spec.unit}" if spec.unit else ""
            lines.append(f"  {name:16s}{arrow} {np.mean(vals):10.4f}{unit}  (n={len(vals)})")
    return "\n".join(lines)
