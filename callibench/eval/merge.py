"""Merge the shard files of one run into the results file one unsharded run writes.

``callibench evaluate --shard i/n`` (and ``replay --method --shard``) writes the ids at
positions i, i + n, ... of the (limited) split, in that order, into its own file (the
Slurm array of ``scripts/slurm_leaderboard.sh`` runs one shard per task). :func:`merge_result_files`
puts them back together:

* every row must belong to the same line (:data:`~callibench.eval.results.LINE_KEY`, the robot's
  arm and rate) and share :data:`~callibench.eval.results.CONSISTENT_FIELDS` and ``limit``: rows
  made under other settings are refused, naming the file, the sample and the fields;
* every shard 0..n-1 must be there, complete (a shard of k ids has k rows), once; a sample
  twice is refused, naming both files;
* row k of shard i is at position i + k n of the split, so the merged rows come out in the
  split's order without reading the split;
* each row's ``shard`` becomes [0, 1], and its saved prediction (and a robot row's replay
  report) is copied (hard-linked where the file system allows) into ``<OUT>.predictions``,
  so the merged file equals a one-process run's except timings.

OUT is written atomically, with its ``.summary.json``, under the run lock of OUT.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Sequence

from .results import CONSISTENT_FIELDS, line_key, read_rows

__all__ = ["merge_result_files", "merged_rows"]

_SAME = CONSISTENT_FIELDS + ("limit",)


def merged_rows(files: Sequence[str | os.PathLike]) -> list[tuple[Path, dict[str, Any]]]:
    """(source file, row) of every row of ``files``, in the split's order; ValueError naming the
    problem (mixed settings, duplicates, a missing or incomplete shard, an empty file)."""
    if not files:
        raise ValueError("merge-results: give the shard files of one run")
    placed: dict[int, tuple[Path, dict[str, Any]]] = {}
    seen: dict[str, Path] = {}
    ref: tuple[Path, dict[str, Any]] | None = None
    n_of: int | None = None
    shards: dict[int, Path] = {}
    for f in map(Path, files):
        if not f.is_file():
            raise ValueError(f"{f}: no such results file")
        rows = read_rows(f)
        if not rows:
            raise ValueError(f"{f}: holds no rows; rerun its shard (it resumes) or leave it out")
        for k, r in enumerate(rows):
            if ref is None:
                ref = (f, r)
            _same_run(ref, f, r)
            sid = r["sample_id"]
            if sid in seen:
                raise ValueError(f"{f}: sample {sid!r} is also in {seen[sid]}; each sample must be in one shard once")
            seen[sid] = f
            i, n = _shard_of(f, r)
            if n_of is None:
                n_of = n
            elif n != n_of:
                raise ValueError(f"{f}: sample {sid!r} is of shard {i}/{n}, other rows of shard i/{n_of}; "
                                 f"merge the shards of one split into n parts")
            if shards.setdefault(i, f) != f:
                raise ValueError(f"{f}: shard {i}/{n} is also {shards[i]}; give each shard file once")
            placed[i + k * n] = (f, r)
    assert ref is not None and n_of is not None
    r0 = ref[1]
    total = r0["split_n"] if r0.get("limit") is None else min(int(r0["limit"]), int(r0["split_n"]))
    for i in range(n_of):
        want = len(range(i, total, n_of))
        got = sum(1 for p in placed if p % n_of == i)
        if i not in shards and want:
            raise ValueError(f"merge-results: shard {i}/{n_of} is missing ({want} samples); run it and give its file")
        if got != want:
            raise ValueError(f"{shards[i]}: shard {i}/{n_of} has {got} of its {want} rows; rerun it (it resumes)")
    return [placed[p] for p in sorted(placed)]


def _shard_of(f: Path, r: dict[str, Any]) -> tuple[int, int]:
    s = r.get("shard")
    if not (isinstance(s, list) and len(s) == 2 and all(isinstance(x, int) for x in s) and 0 <= s[0] < s[1]):
        raise ValueError(f"{f}: sample {r['sample_id']!r} has no valid 'shard' [i, n] (got {s!r}); the file is corrupted")
    return s[0], s[1]


def _same_run(ref: tuple[Path, dict[str, Any]], f: Path, r: dict[str, Any]) -> None:
    rf, r0 = ref
    bad = [k for k in _SAME if r.get(k) != r0.get(k)]
    if line_key(r) != line_key(r0):
        bad.insert(0, "line (dataset, split, method, protocol, calibration, robot arm / rate)")
    if bad:
        raise ValueError(f"{f}: sample {r['sample_id']!r} was made under other settings than "
                         f"{rf} sample {r0['sample_id']!r} (differs in {', '.join(bad)}); "
                         f"rerun the shards under one setting")


def _place_prediction(src_file: Path, row: dict[str, Any], out: Path) -> int:
    """Copy the row's prediction (and robot replay report) into ``<out>.predictions``; rewrite its path."""
    rel = row.get("prediction")
    if not rel:
        return 0
    src = (src_file.parent / rel)
    if not src.is_file():
        raise ValueError(f"{src_file}: sample {row['sample_id']!r}: its prediction {src} is missing; rerun with "
                         f"--no-predictions to keep the paths as they are")
    dest_dir = out.with_suffix(".predictions")
    dest_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for s in (src, src.with_name(src.name[: -len(".npz")] + ".report.json") if src.name.endswith(".npz") else None):
        if s is None or not s.is_file():
            continue
        d = dest_dir / s.name
        if d.exists() and d.resolve() != s.resolve():
            d.unlink()
        if not d.exists():
            try:
                os.link(s, d)
            except OSError:
                shutil.copy2(s, d)
        n += 1
    row["prediction"] = os.path.relpath(dest_dir / src.name, out.parent)
    return n


def merge_result_files(out: str | os.PathLike, files: Sequence[str | os.PathLike], *,
                       copy_predictions: bool = True) -> dict[str, int]:
    """Write the rows of the shard ``files`` of one run to ``out`` as one unsharded run's file.

    Args:
        out: the merged JSONL file; must not exist yet (never mixed into another run's rows).
        files: the shard files (any order).
        copy_predictions: copy the saved predictions into ``<out>.predictions``; else the rows
            keep paths to the shards' own folders (rewritten relative to ``out``'s folder).

    Returns:
        ``{"rows", "files", "preds"}``: rows written, input files, prediction files placed.

    Raises:
        ValueError: ``out`` exists, or the rows cannot be one run (see :func:`merged_rows`).
    """
    from ..atomic import atomic_write_text, run_lock
    from .summary import write_run_summary

    out = Path(out)
    if out.suffix != ".jsonl":
        raise ValueError(f"{out}: the merged results file must end in .jsonl")
    if out.exists():
        raise ValueError(f"{out}: already exists; merge into a new file (a results file holds one run)")
    placed = merged_rows(files)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_preds = 0
    rows = []
    with run_lock(out):
        for f, r in placed:
            r = dict(r, shard=[0, 1])
            if copy_predictions:
                n_preds += _place_prediction(f, r, out)
            elif r.get("prediction"):
                r["prediction"] = os.path.relpath(f.parent / r["prediction"], out.parent)
            rows.append(r)
        # the same line format as results.append_row, so the file matches a one-process run byte for byte
        atomic_write_text(out, "".join(json.dumps(r, ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n"
                                       for r in rows))
        write_run_summary(out, rows)
    return {"rows": len(rows), "files": len({f for f, _ in placed}), "preds": n_preds}
