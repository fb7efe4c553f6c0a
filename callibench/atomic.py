"""Atomic file writes: write to a temporary file beside the target, then rename.

An interrupted write never leaves a half file under the final name, and an
existing file is only replaced once the new one is complete. :func:`run_lock` keeps a
second process from appending to a results file that a run is writing.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "lock_path", "run_lock"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on clean exit, fsync and rename it onto ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; a shared data root or served HTML must honour the umask as
        # open() would (0666 & ~umask), so others can read what the CLI writes.
        if hasattr(os, "fchmod"):  # not on Windows, where mode bits mean little
            os.fchmod(fd, 0o666 & ~_current_umask())
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _current_umask() -> int:
    """The process umask (read by setting and restoring it; there is no getter before 3.13)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


LOCK_SUFFIX = ".lock"


def lock_path(results: str | os.PathLike) -> Path:
    """The lock file of a results file: ``<results>.lock`` beside it (e.g. ``x.jsonl.lock``)."""
    p = Path(results)
    return p.with_name(p.name + LOCK_SUFFIX)


@contextlib.contextmanager
def run_lock(results: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock while one run appends to ``results``, so that two processes never
    write the same results file (their rows would be duplicated).

    The lock is ``flock`` on ``<results>.lock`` (:func:`lock_path`), a small file beside the
    results file that is created once and never removed: not on the ``.predictions`` folder,
    which a user may delete mid-run (the refusal message of a stale file suggests it) and which
    a second process would then re-create and lock afresh; not on the results file itself, which
    a repair replaces by rename. The OS releases the lock when the process ends, even by SIGKILL.
    Where ``fcntl`` does not exist (Windows) nothing is locked.

    Raises:
        ResultsBusyError: another process holds the lock; the message names ``results`` and
            how to run in parallel instead (shards).
    """
    from .errors import ResultsBusyError

    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock on this platform
        yield
        return
    lp = lock_path(results)
    lp.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ResultsBusyError(
                f"{results} is being written by another run right now; wait for it to finish (a rerun then "
                "resumes), or run in parallel with --shard i/n, each shard writing its own file"
            ) from None
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock
