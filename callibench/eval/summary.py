"""``<run>.summary.json``: one machine-readable summary beside a run's result rows.

As evaluation harnesses write one results JSON next to their per-sample rows, every run of
:func:`callibench.eval.runner.run_rows` (``callibench evaluate``, ``callibench replay --method``,
Table I) ends by writing, atomically, ``<results stem>.summary.json`` beside its JSONL file:

* ``line``: dataset, split, method, protocol, calibration (arm and control rate for the robot),
  and whether the data are synthetic;
* ``n``, ``split_n``, ``partial`` (fewer samples with a row than the split holds, e.g. a
  ``--limit`` run or a missing shard), ``limit``, the shards present;
* ``failures``: count, by stage, and the first few (sample id, stage, error);
* ``metrics``: per metric (and ``robot.<field>`` for robot rows) the mean with its percentile
  bootstrap 95% interval and the number of samples with a value — computed by
  :func:`callibench.leaderboard.summarize`, so the numbers are the leaderboard's;
* ``settings``: the fields every row of the run shares (:data:`~callibench.eval.results.CONSISTENT_FIELDS`:
  versions, hashes, seed);
* ``versions`` (callibench, Python, numpy, torch where loaded), ``command`` (this process's
  command line), ``git`` (revision and whether the tree was dirty, where the working folder
  is in a git checkout), ``date`` (UTC, ISO 8601).

The summary is a report of the rows, never an input: the leaderboard reads only the rows.
"""

from __future__ import annotations

import datetime as _dt
import json
import platform
import shlex
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

__all__ = ["SUMMARY_SCHEMA", "summary_path", "run_summary", "write_run_summary"]

SUMMARY_SCHEMA = 1
N_FAILURES_LISTED = 20


def summary_path(results: str | Path) -> Path:
    """``runs/x.jsonl`` -> ``runs/x.summary.json``."""
    p = Path(results)
    return p.with_name(p.stem + ".summary.json") if p.suffix == ".jsonl" else p.with_name(p.name + ".summary.json")


def _git(cwd: Path) -> dict[str, Any] | None:
    """Revision and dirty flag of the checkout holding ``cwd``; None outside git or without git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10)
        if rev.returncode != 0:
            return None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                                capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return {"revision": rev.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def _versions() -> dict[str, str]:
    from .. import __version__

    out = {"callibench": __version__, "python": platform.python_version()}
    import numpy

    out["numpy"] = numpy.__version__
    if "torch" in sys.modules:  # only where the run loaded it: no import just to name it
        out["torch"] = str(sys.modules["torch"].__version__)
    return out


def _command() -> str:
    """The ``callibench ...`` command being run (as :func:`callibench.cli.main` saw it), else this
    process's own command line (a script or a notebook calling the library)."""
    cli = sys.modules.get("callibench.cli")
    argv = getattr(cli, "INVOKED", None) or list(sys.argv) or ["python"]
    return shlex.join(argv)


def run_summary(rows: Sequence[dict[str, Any]], *, results: str | Path | None = None, n_boot: int = 2000,
                seed: int = 0, git_dir: str | Path | None = None) -> dict[str, Any]:
    """The summary (a JSON-able dict, layout in the module docstring) of the rows of one run.

    ``rows`` must be one line's rows (one leaderboard line); ``results`` names their file;
    ``git_dir`` is where the git revision is looked up (default: the working folder).
    Raises ValueError for no rows or rows of more than one line.
    """
    from ..leaderboard import summarize
    from .results import CONSISTENT_FIELDS, line_key

    if not rows:
        raise ValueError("run_summary: no rows")
    keys = {line_key(r) for r in rows}
    if len(keys) != 1:
        raise ValueError(f"run_summary: the rows form {len(keys)} lines; give the rows of one run")
    with warnings.catch_warnings():  # the partial-run warning: here it is the "partial" field
        warnings.simplefilter("ignore", UserWarning)
        (g,) = summarize(rows, n_boot=n_boot, seed=seed)
    first = rows[0]
    failed = [r for r in rows if r.get("failure")]
    by_stage: dict[str, int] = {}
    for r in failed:
        stage = str((r["failure"] or {}).get("stage", "?")) if isinstance(r["failure"], dict) else "?"
        by_stage[stage] = by_stage.get(stage, 0) + 1
    listed = [{"sample_id": r["sample_id"], **(r["failure"] if isinstance(r["failure"], dict) else
                                              {"error": str(r["failure"])})} for r in failed[:N_FAILURES_LISTED]]
    metric_failed = getattr(g, "metric_failed", {}) or {}
    metrics = {name: {"mean": st.mean, "ci_low": st.low, "ci_high": st.high, "n": st.n,
                      **({"n_failed": int(metric_failed[name])} if metric_failed.get(name) else {})}
               for name, st in sorted(g.stats.items())}
    line = {"dataset": g.dataset, "split": g.split, "method": g.method, "protocol": g.protocol,
            "calibration": g.calibration, "synthetic": g.synthetic, "is_reference": g.is_reference}
    if g.arm is not None:
        line.update(arm=g.arm, control_rate_hz=g.control_rate_hz)
    return {
        "schema": SUMMARY_SCHEMA,
        "results": None if results is None else Path(results).name,
        "line": line,
        "n": g.n,
        "split_n": g.n_expected,
        "partial": g.n < g.n_expected,
        "limit": first.get("limit"),
        "shards": sorted({f"{r['shard'][0]}/{r['shard'][1]}" for r in rows if isinstance(r.get("shard"), list)}),
        "failures": {"count": len(failed), "by_stage": dict(sorted(by_stage.items())), "first": listed},
        "metrics": metrics,
        "interval": {"kind": "percentile bootstrap of the mean", "level": 0.95, "n_boot": n_boot, "seed": seed},
        "settings": {f: first.get(f) for f in CONSISTENT_FIELDS},
        "versions": _versions(),
        "command": _command(),
        "git": _git(Path(git_dir) if git_dir is not None else Path.cwd()),
        "date": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
    }


def write_run_summary(results: str | Path, rows: Sequence[dict[str, Any]], **kw: Any) -> Path | None:
    """Write :func:`run_summary` of ``rows`` atomically to :func:`summary_path` of ``results``.

    Returns the path, or None when there are no rows (nothing ran and nothing was there).
    ``kw`` goes to :func:`run_summary`.
    """
    from ..atomic import atomic_write_text

    if not rows:
        return None
    path = summary_path(results)
    atomic_write_text(path, json.dumps(run_summary(rows, results=results, **kw), indent=2, sort_keys=True) + "\n")
    return path
