"""Exceptions shared across the package, and the one "did you mean" helper.

Kept out of cli.py so that `python -m callibench.cli`, which loads cli.py a second time as
__main__, still catches the same class.
"""

from __future__ import annotations

import difflib
from typing import Iterable

__all__ = ["CliError", "ResultsBusyError", "suggest"]


class CliError(Exception):
    """An error meant for the user: printed as one line by the CLI, exit status 2."""


class ResultsBusyError(RuntimeError):
    """Another process is appending to the same results file (see ``atomic.run_lock``);
    printed as one line by the CLI, exit status 2."""


def suggest(name: str, choices: Iterable[str], *, n: int = 3, cutoff: float = 0.5) -> str:
    """``"; did you mean 'a' or 'b'?"`` for the closest of ``choices`` to ``name``, or ``""``.

    One wording for every unknown-name message (methods, protocols, splits, metrics,
    calibrations, logs). ``cutoff`` is difflib's similarity ratio in (0, 1]: a cutoff of 0
    would "suggest" names sharing no character at all (``'x'`` -> ``'s'``), so it is refused.
    """
    if not 0.0 < cutoff <= 1.0:
        raise ValueError(f"suggest: cutoff must be in (0, 1], got {cutoff!r}")
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=n, cutoff=cutoff)
    return f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
