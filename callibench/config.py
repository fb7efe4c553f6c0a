"""Where callibench keeps its data: the one definition of the data directory.

Font packages, the script sets, the demo root and the built-in CalliTraj-synth roots all
live under :func:`data_dir`.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV", "data_dir"]

DATA_ENV = "CALLIBENCH_DATA"  # environment variable that overrides the default location


def data_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The callibench data directory: ``path`` if given, else ``$CALLIBENCH_DATA``, else the
    user's cache directory (``$XDG_CACHE_HOME/callibench``, default ``~/.cache/callibench``;
    ``%LOCALAPPDATA%\\callibench`` on Windows). Not created here."""
    if path is not None:
        return Path(path).expanduser()
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    if os.name == "nt" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "callibench"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "callibench"
