"""The ``callibench`` command line.

Each part of the package registers its own subcommands in a module listed in
``COMMAND_MODULES``; the module exposes ``register(groups)`` where ``groups`` maps
a group name ("root", "data", "convert", "train") to the argparse subparsers
object it adds to. Each subcommand sets ``func(args) -> int`` as its default.
Modules are imported when the parser is built; keep their top-level imports light
(heavy imports go inside the command functions).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

from . import __version__
from .errors import CliError, ResultsBusyError, suggest

COMMAND_MODULES: list[str] = [
    "callibench.data.commands",
    "callibench.data.font_commands",
    "callibench.data.convert_commands",
    "callibench.data.synth_commands",
    "callibench.data.export_commands",
    "callibench.robot.commands",
    "callibench.eval_commands",
    "callibench.sim_commands",
    "callibench.forward.commands",
]


class _Parser(argparse.ArgumentParser):
    """argparse with "did you mean" on a bad choice (``callibench evalute`` -> ``'evaluate'``).

    Subparsers are made with the parent's class, so every group and every ``choices=``
    option gets the same wording as the rest of the package (:func:`errors.suggest`).
    """

    def _check_value(self, action: argparse.Action, value: object) -> None:
        if action.choices is not None and value not in action.choices:
            choices = [str(c) for c in action.choices]
            raise argparse.ArgumentError(
                action, f"invalid choice: {value!r}{suggest(str(value), choices) or ''} (choose from {', '.join(choices)})")


# The command line of the running main() (recorded in run summaries, callibench.eval.summary).
INVOKED: list[str] | None = None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="callibench",
        description="Dataset, brush simulator and benchmark for 6-DoF brush trajectories "
        "from calligraphy images. Units: mm, s; degrees only in reports.",
    )
    parser.add_argument("--version", action="version", version=f"callibench {__version__}")
    root = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups = {"root": root}
    for name, help_text in (
        ("data", "CalliTraj data: info, validate, synthesis, font data"),
        ("convert", "convert ROS bags and motion-capture CSV into the CalliTraj MCAP profile"),
        ("train", "train models (surrogate, predictors, encoder)"),
    ):
        p = root.add_parser(name, help=help_text, description=help_text)
        groups[name] = p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
        p.set_defaults(func=lambda args, p=p: (p.print_help(), 2)[1])
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).register(groups)
    return parser


@contextlib.contextmanager
def _plain_warnings() -> Iterator[None]:
    """Show the package's own warnings as one line each (``callibench: warning: ...``).

    A library warning (e.g. "2 of 5 samples have rows") is meant for the user of the command,
    not as a Python ``UserWarning`` with a file and line; other packages' warnings are shown
    as Python shows them.
    """
    package = str(Path(__file__).resolve().parent)
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                 file: Any = None, line: str | None = None) -> None:
            if str(Path(filename).resolve()).startswith(package) and issubclass(category, UserWarning):
                print(f"callibench: warning: {message}", file=sys.stderr)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 a check failed, 2 a usage or input error)."""
    global INVOKED
    INVOKED = ["callibench", *(sys.argv[1:] if argv is None else argv)]
    try:
        return _run(argv)
    finally:
        INVOKED = None


def _run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with _plain_warnings():
            return int(args.func(args) or 0)
    except CliError as e:
        print(f"callibench: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, ResultsBusyError) as e:
        # Library errors already name the file, field and fix; show them without a traceback.
        print(f"callibench: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
