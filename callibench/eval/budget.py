"""Results that fit in git: which saved predictions a committed line keeps, pruning the rest,
and packing every prediction of the committed runs into one archive outside git.

Rule (:func:`committed_ids`): every row of every line is committed; of its prediction files
(``.npz`` with render and input, and a robot row's ``.report.json``) only

* the first :data:`COMMITTED_FIRST_N` sample ids of the line, sorted (the Fig. 5 figures draw
  the first 4 of these, :func:`callibench.viz.figures.plot_figures`), and
* every sample of Table I's ``surrogate`` and ``particle`` lines (the surrogate-vs-teacher
  pairs of :func:`callibench.eval.fidelity.surrogate_particle_pairs`).

Every row records its prediction's content hash (``prediction_sha256``), so ``check-results``
still vouches for a row whose file is not committed; ``callibench leaderboard --pack OUT``
(:func:`pack_predictions`) writes the full predictions that exist locally into one tar.
"""

from __future__ import annotations

import os
import tarfile
from pathlib import Path
from typing import Any, Iterable, Sequence

from .results import group_lines, read_rows

__all__ = ["COMMITTED_FIRST_N", "PAIR_MODELS", "BUDGET_BYTES", "committed_ids", "prediction_files",
           "prune_predictions", "pack_predictions", "tree_bytes"]

COMMITTED_FIRST_N = 5
PAIR_MODELS: tuple[str, ...] = ("surrogate", "particle")  # Table I lines whose predictions are all kept
BUDGET_BYTES = 100 * 1024 * 1024  # leaderboard/ in git, Tables I-V complete


def committed_ids(rows: Sequence[dict[str, Any]]) -> set[str]:
    """The sample ids of one line whose prediction files are committed (see the module docstring)."""
    if rows and rows[0].get("protocol") == "forward" and rows[0].get("method") in PAIR_MODELS:
        return {r["sample_id"] for r in rows}
    return set(sorted(r["sample_id"] for r in rows)[:COMMITTED_FIRST_N])


def prediction_files(results_file: Path, row: dict[str, Any]) -> list[Path]:
    """The files a row's prediction consists of: its ``.npz`` and, beside it, a ``.report.json``."""
    if not row.get("prediction"):
        return []
    npz = results_file.parent / row["prediction"]
    return [npz, npz.with_suffix(".report.json")]


def prune_predictions(results_files: Iterable[Path], *, dry_run: bool = False) -> dict[str, int]:
    """Delete the prediction files outside :func:`committed_ids` of every line of the files.

    Only files named by a row that records ``prediction_sha256`` are removed (a row without a
    hash would lose its only evidence). Returns {"kept", "removed", "removed_bytes"}.
    """
    kept = removed = removed_bytes = 0
    for f in map(Path, results_files):
        rows = read_rows(f)
        for line in group_lines(rows).values():
            keep = committed_ids(line)
            for r in line:
                files = [p for p in prediction_files(f, r) if p.exists()]
                if r["sample_id"] in keep or not r.get("prediction_sha256"):
                    kept += len(files)
                    continue
                for p in files:
                    removed += 1
                    removed_bytes += p.stat().st_size
                    if not dry_run:
                        p.unlink()
    return {"kept": kept, "removed": removed, "removed_bytes": removed_bytes}


def pack_predictions(results_files: Iterable[Path], archive: str | os.PathLike) -> dict[str, int]:
    """Write every prediction file of the rows of ``results_files`` that exists here into one tar.

    Members are named as the rows name them, relative to the results folder (``<run>.predictions/
    <id>.npz``), so unpacking the tar into the results folder restores them. The tar is written
    to a temporary name and renamed (atomic). Returns {"files", "bytes", "missing"}: files
    packed, their bytes, and rows whose prediction is not present locally.
    """
    archive = Path(archive)
    archive.parent.mkdir(parents=True, exist_ok=True)
    tmp = archive.with_name(f".{archive.name}.partial")
    n = size = missing = 0
    seen: set[Path] = set()
    with tarfile.open(tmp, "w") as tar:  # .npz members are compressed already
        for f in map(Path, results_files):
            for r in read_rows(f):
                files = prediction_files(f, r)
                if files and not files[0].exists():
                    missing += 1
                for p in files:
                    if p.exists() and p.resolve() not in seen:
                        seen.add(p.resolve())
                        tar.add(p, arcname=os.path.relpath(p, f.parent))
                        n += 1
                        size += p.stat().st_size
    os.replace(tmp, archive)
    return {"files": n, "bytes": size, "missing": missing}


def tree_bytes(folder: str | os.PathLike) -> int:
    """Bytes of every file under ``folder``."""
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())
