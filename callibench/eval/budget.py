"""Results that fit in git: which saved predictions a committed line keeps, pruning the rest,
packing the kept files compactly, and packing every prediction of the committed runs into one
archive outside git.

Rule (:func:`committed_ids`): every row of every line is committed; of its prediction files
(``.npz`` with render and input, and a robot row's ``.report.json``) only

* the first :data:`COMMITTED_FIRST_N` sample ids of the line, sorted (the Fig. 5 figures draw
  the first 4 of these, :func:`callibench.viz.figures.plot_figures`), and
* for Table I's pair lines (:data:`PAIR_MODELS`: the particle simulator and every surrogate
  checkpoint's line), the first :data:`PAIR_FIRST_N` sample ids, sorted: the surrogate-vs-teacher
  pairs of :func:`callibench.eval.fidelity.surrogate_particle_pairs` that can be recomputed from
  the committed files, and the rows ``scripts/check_sim_tolerance.py`` checks on committed
  files alone (its default ``--n`` is 20). A Table I run computes its pairs over the whole split
  in its own output folder, before any pruning.

Every row records its prediction's content hash (``prediction_sha256``), so ``check-results``
still vouches for a row whose file is not committed; ``callibench leaderboard --pack OUT``
(:func:`pack_predictions`) writes the full predictions that exist locally into one tar.

Compact files (:func:`repack_prediction`): a kept ``.npz`` is rewritten with LZMA-compressed
members instead of ``np.savez_compressed``'s deflate (the same ``.npy`` members, names, order,
dtypes and bytes; ``np.load`` reads both), after checking that its arrays still hash to the
row's ``prediction_sha256``. The hash covers the arrays, not the container, so the row stays
valid and ``check-results`` passes; the files are ~14 % smaller (float64 poses compress better).
"""

from __future__ import annotations

import io
import os
import tarfile
import zipfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..atomic import atomic_write_bytes
from .predictions import arrays_sha256
from .results import group_lines, read_rows

__all__ = ["COMMITTED_FIRST_N", "PAIR_FIRST_N", "PAIR_MODELS", "BUDGET_BYTES", "committed_ids", "is_pair_line",
           "prediction_files", "repack_prediction", "is_repacked", "prune_predictions", "pack_predictions", "tree_bytes"]

COMMITTED_FIRST_N = 5
PAIR_FIRST_N = 20  # Table I pair lines: predictions kept for their first 20 sample ids
# Table I lines (protocol "forward") whose first PAIR_FIRST_N predictions are kept: the teacher and
# one line per surrogate checkpoint (callibench.eval.table1.FORWARD_MODELS).
PAIR_MODELS: tuple[str, ...] = ("particle", "surrogate", "surrogate-small", "surrogate-paper")
BUDGET_BYTES = 100 * 1024 * 1024  # leaderboard/ in git, Tables I-V complete
_EPOCH = (1980, 1, 1, 0, 0, 0)  # member timestamps of a repacked file (same arrays, same bytes)


def is_pair_line(rows: Sequence[dict[str, Any]]) -> bool:
    """True for a Table I line of :data:`PAIR_MODELS` (protocol ``forward``)."""
    return bool(rows) and rows[0].get("protocol") == "forward" and rows[0].get("method") in PAIR_MODELS


def committed_ids(rows: Sequence[dict[str, Any]]) -> set[str]:
    """The sample ids of one line whose prediction files are committed (see the module docstring)."""
    n = PAIR_FIRST_N if is_pair_line(rows) else COMMITTED_FIRST_N
    return set(sorted(r["sample_id"] for r in rows)[:n])


def prediction_files(results_file: Path, row: dict[str, Any]) -> list[Path]:
    """The files a row's prediction consists of: its ``.npz`` and, beside it, a ``.report.json``."""
    if not row.get("prediction"):
        return []
    npz = results_file.parent / row["prediction"]
    return [npz, npz.with_suffix(".report.json")]


def is_repacked(path: str | os.PathLike) -> bool:
    """True when every member of the ``.npz`` at ``path`` is LZMA-compressed (:func:`repack_prediction`)."""
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
    return bool(infos) and all(i.compress_type == zipfile.ZIP_LZMA for i in infos)


def repack_prediction(path: str | os.PathLike, want_sha256: str | None = None) -> int:
    """Rewrite a saved prediction ``.npz`` with LZMA-compressed members, the arrays unchanged.

    The new file holds the same ``.npy`` members (names, order, dtypes, shapes, bytes) with fixed
    member timestamps, so one prediction always repacks to the same bytes and its
    :func:`~callibench.eval.predictions.arrays_sha256` (what rows record) is unchanged; that is
    checked on the new bytes before they replace the file (atomically). A file already repacked,
    or one that LZMA would not make smaller, is left as it is.

    Args:
        path: the ``.npz``.
        want_sha256: the row's ``prediction_sha256``; when given, a file whose arrays hash to
            anything else is refused (ValueError naming both), not rewritten.

    Returns:
        Bytes saved (0 when the file was left as it is).
    """
    path = Path(path)
    if is_repacked(path):
        return 0
    with zipfile.ZipFile(path) as zf:
        names = [i.filename for i in zf.infolist()]
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    got = arrays_sha256(arrays)
    if want_sha256 is not None and got != want_sha256:
        raise ValueError(f"{path}: its arrays hash to {got}, not the row's prediction_sha256 {want_sha256}; "
                         f"not repacked (check-results names the row)")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_LZMA) as zf:
        for name in names:
            a = io.BytesIO()
            np.lib.format.write_array(a, np.asanyarray(arrays[name[:-4] if name.endswith(".npy") else name]),
                                      allow_pickle=False)
            info = zipfile.ZipInfo(name, date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_LZMA
            zf.writestr(info, a.getvalue())
    data = buf.getvalue()
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if arrays_sha256({k: z[k] for k in z.files}) != got:  # never replace a file with other arrays
            raise RuntimeError(f"{path}: the repacked arrays differ from the file's; left as it is")
    saved = path.stat().st_size - len(data)
    if saved <= 0:
        return 0
    atomic_write_bytes(path, data)
    return saved


def prune_predictions(results_files: Iterable[Path], *, dry_run: bool = False, repack: bool = True) -> dict[str, int]:
    """Delete the prediction files outside :func:`committed_ids` of every line of the files and
    (``repack``) rewrite the kept ``.npz`` files compactly (:func:`repack_prediction`).

    Only files named by a row that records ``prediction_sha256`` are removed or repacked (a row
    without a hash would lose its only evidence). A kept file whose arrays do not match its row's
    hash is left as it is and counted in "mismatched" (``check-results`` reports the row).
    Returns {"kept", "removed", "removed_bytes", "repacked", "repacked_saved_bytes", "mismatched"}.
    """
    kept = removed = removed_bytes = repacked = saved = mismatched = 0
    for f in map(Path, results_files):
        rows = read_rows(f)
        for line in group_lines(rows).values():
            keep = committed_ids(line)
            for r in line:
                files = [p for p in prediction_files(f, r) if p.exists()]
                if r["sample_id"] in keep or not r.get("prediction_sha256"):
                    kept += len(files)
                    if repack and not dry_run and r.get("prediction_sha256"):
                        for p in files:
                            if p.suffix != ".npz":
                                continue
                            try:
                                s = repack_prediction(p, r["prediction_sha256"])
                            except ValueError:
                                mismatched += 1
                                continue
                            repacked += s > 0
                            saved += s
                    continue
                for p in files:
                    removed += 1
                    removed_bytes += p.stat().st_size
                    if not dry_run:
                        p.unlink()
    return {"kept": kept, "removed": removed, "removed_bytes": removed_bytes, "repacked": repacked,
            "repacked_saved_bytes": saved, "mismatched": mismatched}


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
