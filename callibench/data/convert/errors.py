"""The one error type of conversion."""

from __future__ import annotations

import os

__all__ = ["ConversionError"]


class ConversionError(ValueError):
    """An input cannot be converted. The message names the file, the topic, column or
    field, the message index or row where there is one, and what to do.

    A ValueError, so that ``callibench`` prints it as one line (exit status 2).
    """

    def __init__(self, path: str | os.PathLike, what: str, fix: str) -> None:
        self.path = str(path)
        self.what = what
        self.fix = fix
        super().__init__(f"{path}: {what}. {fix}")
