"""Reading a whole root before anything is written, and writing an export atomically."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from ...atomic import _current_umask
from ..dataset import SPLIT_NAMES, load_index, load_splits
from ..mcap_io import Sample, read_sample

__all__ = ["ExportError", "collect_samples", "staged_output", "split_order"]


class ExportError(ValueError):
    """An export that cannot be made; the message names the file and the fix."""


def split_order(root: Path) -> list[tuple[str, list[str]]]:
    """The root's splits as (name, sample ids) in a fixed order: train, val, test, collected,
    then any other split by name, then ``unassigned`` for logs in no split. Every indexed
    sample appears exactly once (the first split that lists it)."""
    index = load_index(root)
    splits = load_splits(root)["splits"]
    names = [n for n in SPLIT_NAMES if n in splits] + sorted(n for n in splits if n not in SPLIT_NAMES)
    known = set(index["sample_id"])
    seen: set[str] = set()
    out: list[tuple[str, list[str]]] = []
    for name in names:
        ids = [s for s in splits[name] if s in known and s not in seen]
        seen.update(ids)
        if ids:
            out.append((name, ids))
    rest = [s for s in index["sample_id"] if s not in seen]
    if rest:
        out.append(("unassigned", rest))
    return out


def collect_samples(root: str | os.PathLike) -> tuple[list[tuple[str, Sample]], list[tuple[str, list[str]]]]:
    """Read every log of ``root`` (full read, scans included) in split order.

    Returns ([(split, sample), ...], split_order). Raises :class:`ExportError` listing every
    unreadable log, before anything is written.
    """
    root = Path(root)
    try:
        order = split_order(root)
        index = load_index(root)
    except (FileNotFoundError, ValueError) as e:
        raise ExportError(str(e)) from None
    path_of = dict(zip(index["sample_id"], index["path"]))
    samples: list[tuple[str, Sample]] = []
    bad: list[str] = []
    for split, ids in order:
        for sid in ids:
            p = root / path_of[sid]
            try:
                samples.append((split, read_sample(p)))
            except (ValueError, OSError) as e:
                bad.append(f"  {p}: {e}")
    if bad:
        raise ExportError(
            f"{root}: {len(bad)} log(s) cannot be read; nothing was exported. "
            "Fix or remove them (`callibench data validate ROOT` lists every problem):\n" + "\n".join(bad)
        )
    return samples, order


@contextlib.contextmanager
def staged_output(out: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty staging folder beside ``out``; on clean exit it replaces ``out``.

    ``out`` must not exist or be empty unless ``overwrite``. On an exception the staging
    folder is removed and ``out`` is untouched.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder; give a new folder to export into")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ExportError(f"{out}: folder is not empty; pass --overwrite to replace it, or give a new folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield stage
        os.chmod(stage, 0o777 & ~_current_umask())  # mkdtemp makes 0700; a shared export honours the umask
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(stage, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
