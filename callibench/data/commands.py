"""`callibench data ...` and `callibench convert ...` subcommands (registered by cli.py)."""

from __future__ import annotations

import argparse


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the data and convert subcommands."""
