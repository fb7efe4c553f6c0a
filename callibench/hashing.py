"""The short content hashes that rows, caches and checkpoints record (one definition for all)."""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

__all__ = ["json_hash", "file_sha256"]


def json_hash(obj: Any) -> str:
    """16 hex digits of the SHA-256 of ``obj`` as canonical JSON (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def file_sha256(path: str | os.PathLike) -> str:
    """Full hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
