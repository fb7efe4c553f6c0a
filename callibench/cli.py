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
import importlib
import sys
from typing import Sequence

from . import __version__
from .errors import CliError, ResultsBusyError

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 a check failed, 2 a usage or input error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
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
