"""`callibench export lerobot|hf` and `callibench convert lerobot` (registered by cli.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

BRIDGES_HINT = "install the bridges extra: pip install 'callibench[bridges]'"


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the export group and the LeRobot converter."""
    p = groups["root"].add_parser(
        "export", help="export a CalliTraj root for robot-learning code (LeRobot v3.0, Hugging Face datasets)",
        description="Export a CalliTraj root. The output folder appears only when complete.",
    )
    sub = p.add_subparsers(dest="export_command", metavar="FORMAT")
    p.set_defaults(func=lambda args, p=p: (p.print_help(), 2)[1])

    e = sub.add_parser("lerobot", help="a LeRobot dataset folder (v3.0 layout: parquet episodes, meta/info.json)",
                       description="One episode per log; observation.state = brush pose (m, xyzw), action = next pose, "
                       "observation.images.scan = the scan. See docs/conversion.md.")
    e.add_argument("root", type=Path, help="CalliTraj dataset root")
    e.add_argument("out", type=Path, help="folder to write (must be new or empty unless --overwrite)")
    e.add_argument("--fps", type=float, default=None, help="resample every trajectory at this rate (Hz); default: the logs' own rate")
    e.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    e.set_defaults(func=cmd_export_lerobot)

    h = sub.add_parser("hf", help="a Hugging Face datasets DatasetDict (Arrow, datasets.load_from_disk)",
                       description="One row per log, one split per split of the root. See docs/conversion.md.")
    h.add_argument("root", type=Path, help="CalliTraj dataset root")
    h.add_argument("out", type=Path, help="folder to write (must be new or empty unless --overwrite)")
    h.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    h.set_defaults(func=cmd_export_hf)

    c = groups["convert"].add_parser("lerobot", help="a LeRobot v3.0 folder written by `export lerobot` -> a CalliTraj root",
                                     description="The way back from `callibench export lerobot`: logs, index.csv, splits.json.")
    c.add_argument("src", type=Path, help="LeRobot dataset folder")
    c.add_argument("out", type=Path, help="CalliTraj root to write (must be new or empty unless --overwrite)")
    c.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    c.set_defaults(func=cmd_convert_lerobot)


def _bridges():
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        from ..errors import CliError

        raise CliError(f"the export needs pyarrow; {BRIDGES_HINT}") from None


def cmd_export_lerobot(args: argparse.Namespace) -> int:
    _bridges()
    from .export.lerobot import export_lerobot

    info = export_lerobot(args.root, args.out, fps=args.fps, overwrite=args.overwrite)
    print(f"{args.out}: LeRobot {info['codebase_version']} dataset, {info['total_episodes']} episodes, "
          f"{info['total_frames']} frames at {info['fps']:g} Hz, splits {info['splits']}")
    return 0


def cmd_export_hf(args: argparse.Namespace) -> int:
    _bridges()
    try:
        import datasets  # noqa: F401
    except ImportError:
        from ..errors import CliError

        raise CliError(f"the export needs the datasets package; {BRIDGES_HINT}") from None
    from .export.hf import export_hf

    counts = export_hf(args.root, args.out, overwrite=args.overwrite)
    print(f"{args.out}: Hugging Face DatasetDict, " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def cmd_convert_lerobot(args: argparse.Namespace) -> int:
    _bridges()
    from .export.lerobot import import_lerobot

    n = import_lerobot(args.src, args.out, overwrite=args.overwrite)
    print(f"{args.out}: {n} CalliTraj logs, index.csv and splits.json")
    return 0
