"""Atomic writes honour the umask like open() does, and never leave half files."""

from __future__ import annotations

import os
import stat

import pytest

from callibench.atomic import atomic_write, atomic_write_bytes, atomic_write_text

pytestmark = pytest.mark.skipif(not hasattr(os, "fchmod"), reason="mode bits are POSIX")


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_mode_matches_plain_open(tmp_path, umask):
    old = os.umask(umask)
    try:
        reference = tmp_path / "plain.txt"
        with open(reference, "w") as f:
            f.write("x")
        atomic_write_text(tmp_path / "atomic.txt", "x")
        atomic_write_bytes(tmp_path / "atomic.bin", b"x")
    finally:
        os.umask(old)
    want = stat.S_IMODE(reference.stat().st_mode)
    assert want == 0o666 & ~umask
    assert stat.S_IMODE((tmp_path / "atomic.txt").stat().st_mode) == want
    assert stat.S_IMODE((tmp_path / "atomic.bin").stat().st_mode) == want


def test_umask_022_readable_by_others(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "index.html", "<html></html>")
    finally:
        os.umask(old)
    mode = (tmp_path / "index.html").stat().st_mode
    assert mode & stat.S_IROTH and mode & stat.S_IRGRP


def test_failure_leaves_target_untouched(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target, "w") as f:
            f.write("new, half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]
