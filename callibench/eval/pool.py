"""Samples of one run mapped over worker processes, rows handed back in the split's order.

:func:`pool_rows` is what :func:`callibench.eval.runner.run_rows` uses for ``--workers N``
(N > 1). Each worker is a fresh interpreter (the ``spawn`` start method: no inherited locks,
threads or torch state) that unpickles the run's :class:`~callibench.eval.runner.RunContext`
once, runs the run's ``setup(ctx)`` once (method setup, the robot's scene), then runs
:func:`~callibench.eval.runner.run_sample` per sample id. The parent alone writes: it yields
``(sample_id, row)`` strictly in the order of ``ids``, so a file written from the pool is the
one a single process writes, except the timings.

Failures: a stage raising inside a worker is already a failure row (``run_sample`` catches it).
A worker that dies (killed, segfault, out of memory) breaks the pool
(:class:`~concurrent.futures.process.BrokenProcessPool`): the samples that were in flight are
rerun one at a time in a one-worker pool, so the one that kills its worker alone gets the
failure row ``{"stage": "worker", ...}`` and the others their normal rows (if the run's per-row
finish hook cannot run in the parent, e.g. the robot's fields need the worker's scene, the
failure says why under ``finish_error``); then a new pool
goes on with the rest. The parent only waits on futures, which a dead worker resolves, so it
never hangs on one. A ``setup`` that raises in a worker ends the run with that error, as it
does in one process.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Sequence

__all__ = ["default_workers", "check_workers", "pool_rows", "WORKER_STAGE", "MAX_DEFAULT_WORKERS"]

MAX_DEFAULT_WORKERS = 4
WORKER_STAGE = "worker"  # the failure stage of a sample whose worker process died

_CTX: Any = None  # the run context of this worker process
_INIT_ERROR: str | None = None


def default_workers() -> int:
    """``CALLIBENCH_WORKERS`` if set, else min(4, CPU count): more rarely pays on one machine,
    since /s renders are memory-bound and each worker holds its own method and simulator."""
    env = os.environ.get("CALLIBENCH_WORKERS")
    if env:
        return check_workers(env, what="CALLIBENCH_WORKERS")
    return max(1, min(MAX_DEFAULT_WORKERS, os.cpu_count() or 1))


def check_workers(value: Any, *, what: str = "--workers") -> int:
    """``value`` as a worker count >= 1, or ValueError naming ``what`` and the fix."""
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a whole number >= 1 (1 = in this process), got {value!r}") from None
    if n < 1 or str(value).strip() not in (str(n), f"+{n}"):
        raise ValueError(f"{what} must be a whole number >= 1 (1 = in this process), got {value!r}")
    return n


def _init(ctx_blob: bytes, setup: Callable[[Any], None] | None) -> None:
    global _CTX, _INIT_ERROR
    try:
        _CTX = pickle.loads(ctx_blob)
        if setup is not None:
            setup(_CTX)
    except Exception as e:  # reported by the first task, so the parent raises it (no silent failure rows)
        _INIT_ERROR = f"{type(e).__name__}: {e}"


def _work(sample_id: str) -> tuple[str | None, Any]:
    from .runner import run_sample

    if _INIT_ERROR is not None:
        return _INIT_ERROR, None
    return None, run_sample(_CTX, sample_id)


def _new_pool(n: int, ctx_blob: bytes, setup: Callable[[Any], None] | None) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init, initargs=(ctx_blob, setup))


def _dead_worker_row(ctx: Any, sample_id: str) -> dict[str, Any]:
    from .runner import SampleWork, empty_metrics, finish_row

    w = SampleWork(sample_id, timings={k: None for k in ctx.timing_keys}, metrics=empty_metrics(),
                   failure={"stage": WORKER_STAGE,
                            "error": "BrokenProcessPool: the worker process running this sample died "
                                     "(killed, crashed or out of memory) before returning its row"})
    hook = ctx.state.get("finish")
    if hook is not None:
        try:
            hook(w, ctx)
        except Exception as e:  # e.g. the robot's fields need the scene the dead worker held: the row
            # still counts, and says why the hook's fields (the robot rows' ``robot``) are missing
            w.failure["finish_error"] = f"{type(e).__name__}: {e}"
    return finish_row(w, ctx)


def _result(f: Future) -> Any:
    err, row = f.result()
    if err is not None:
        raise RuntimeError(f"a worker could not set up the run: {err}")
    return row


def pool_rows(ctx: Any, ids: Sequence[str], workers: int,
              setup: Callable[[Any], None] | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield ``(sample_id, row)`` for every id of ``ids``, in that order, computed by ``workers`` processes.

    Args:
        ctx: the run's RunContext (must pickle: its method, split and protocol objects).
        ids: the sample ids to run, in the order rows are to be written.
        workers: worker processes (>= 1).
        setup: picklable ``setup(ctx)`` run once per worker before its first sample.

    Raises:
        ValueError: the context does not pickle (name the fix: ``--workers 1``).
        RuntimeError: ``setup`` raised in a worker.
    """
    try:
        blob = pickle.dumps(ctx)
        pickle.dumps(setup)
    except Exception as e:
        raise ValueError(f"--workers {workers}: the run cannot be sent to worker processes "
                         f"({type(e).__name__}: {e}); run it with --workers 1") from None
    results: dict[str, dict[str, Any]] = {}
    todo = deque(ids)
    order = list(ids)
    nxt = 0
    pool = _new_pool(workers, blob, setup)
    inflight: dict[Future, str] = {}
    try:
        while todo or inflight:
            while todo and len(inflight) < 2 * workers:  # bounded: a dead worker loses few samples' work
                sid = todo.popleft()
                inflight[pool.submit(_work, sid)] = sid
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            suspects: list[str] = []
            for f in done:
                sid = inflight.pop(f)
                try:
                    results[sid] = _result(f)
                except BrokenProcessPool:
                    suspects.append(sid)
            if suspects:  # the pool is broken: every future still in flight resolves with the same error
                for f in list(inflight):
                    sid = inflight.pop(f)
                    try:
                        results[sid] = _result(f)
                    except BrokenProcessPool:
                        suspects.append(sid)
                pool.shutdown(wait=True, cancel_futures=True)
                for sid in sorted(suspects, key=order.index):
                    results[sid] = _alone(ctx, sid, blob, setup)
                pool = _new_pool(workers, blob, setup)
            while nxt < len(order) and order[nxt] in results:
                sid = order[nxt]
                yield sid, results.pop(sid)
                nxt += 1
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _alone(ctx: Any, sample_id: str, blob: bytes, setup: Callable[[Any], None] | None) -> dict[str, Any]:
    """Rerun one sample in its own one-worker pool: its row, or its failure row if that worker dies too."""
    with _new_pool(1, blob, setup) as p:
        try:
            return _result(p.submit(_work, sample_id))
        except BrokenProcessPool:
            return _dead_worker_row(ctx, sample_id)
