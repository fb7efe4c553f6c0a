"""``callibench convert rosbag`` and ``callibench convert csv`` (registered by cli.py).

Top-level imports stay light: the converters (numpy, scipy, rosbags) load inside the commands.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable

__all__ = ["register"]

_UNITS = (
    "Units: positions in the output are mm in the paper frame (origin lower-left of the character cell, "
    "x right, y up, z out of the paper), times s; calibration translations and tip offsets are mm."
)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "-o",
        "--out",
        "--output",  # the old spelling, kept as an alias; --out is the name every command uses
        dest="output",
        required=True,
        type=Path,
        help="output: a .mcap file (one input only) or a directory that receives <sample-id>.mcap per input "
        "(--output is an alias)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        help='JSON file {"paper_from_source": {"rotation_xyzw": [x,y,z,w], "translation_mm": [x,y,z]}, '
        '"tip_offset_mm": [x,y,z]}: source frame -> paper frame (mm) and the vector from the tracked body '
        "origin to the brush tip in the body's axes (mm). Default: identity and zero offset, i.e. the source "
        "already tracks the tip in the paper frame. See docs/conversion.md",
    )
    p.add_argument(
        "--tip-offset-mm",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="tip offset in mm in the tracked body's axes; overrides the calibration file's tip_offset_mm",
    )
    p.add_argument("--sample-id", help="sample id (default: the input's file name without suffix; one input only)")
    p.add_argument("--character", default="", help="the character written (default: empty = unknown)")
    p.add_argument("--script", default="", choices=["", "regular", "running", "cursive", "clerical"], help="script style (default: unknown)")
    p.add_argument("--calligrapher", default="unknown", help="writer id, the key of calligrapher-disjoint splits (default: 'unknown')")
    p.add_argument("--canvas-size-mm", type=float, default=None, help="edge of the character cell in mm (default 80)")
    p.add_argument("--canvas-px", type=int, default=None, help="pixels per edge of the scan's cell (default 256)")
    p.add_argument("--quat-tol", type=float, default=None, help="tolerance on |q| - 1 before a quaternion is rejected (default 1e-3)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--max-duration-s", type=float, default=None, help="bound on a recording's duration, s (default 3600)")
    p.add_argument("--max-frames", type=int, default=None, help="bound on a recording's pose count (default 1,000,000)")


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add ``rosbag`` and ``csv`` to the ``convert`` group."""
    conv = groups["convert"]
    d = (
        "Convert ROS bags with geometry_msgs/PoseStamped poses (positions in metres, ROS REP 103, converted to mm) "
        "and an optional sensor_msgs/CompressedImage scan (the last image; re-encoded as 8-bit grayscale PNG if it "
        "is not one) into CalliTraj logs. Accepts ROS 2 bag directories (sqlite3 or mcap storage), bare .db3/.mcap "
        "files and ROS 1 .bag files. " + _UNITS
    )
    p = conv.add_parser("rosbag", help="ROS 1/2 bags (PoseStamped in m) -> CalliTraj logs (mm)", description=d)
    p.add_argument("inputs", nargs="+", type=Path, metavar="BAG", help="bag directory or file")
    p.add_argument("--pose-topic", help="geometry_msgs/PoseStamped topic (default: the only PoseStamped topic in the bag)")
    p.add_argument(
        "--image-topic", default="auto", help="sensor_msgs/CompressedImage topic with the scan (default 'auto': the only such topic, if any)"
    )
    p.add_argument("--no-image", action="store_true", help="write no scan even if the bag has an image topic")
    p.add_argument(
        "--time",
        choices=["header", "receive"],
        default="header",
        help="timestamps from header.stamp (default) or from the bag's receive time; both in ns, must increase",
    )
    _add_common(p)
    p.set_defaults(func=_cmd_rosbag)

    d = (
        "Convert motion-capture CSV exports (one header row of column names, then one row per frame: time, "
        "position, quaternion xyzw) into CalliTraj logs. The time and position units must be given. " + _UNITS
    )
    p = conv.add_parser("csv", help="motion-capture CSV (units stated) -> CalliTraj logs (mm)", description=d)
    p.add_argument("inputs", nargs="+", type=Path, metavar="CSV", help="CSV file")
    p.add_argument("--time-unit", required=True, choices=["s", "ms", "us", "ns"], help="unit of the time column")
    p.add_argument("--position-unit", required=True, choices=["m", "mm"], help="unit of the position columns")
    p.add_argument("--time-col", default="t", help="time column name (default t)")
    p.add_argument("--pos-cols", nargs=3, default=["x", "y", "z"], metavar=("X", "Y", "Z"), help="position column names (default x y z)")
    p.add_argument(
        "--quat-cols", nargs=4, default=["qx", "qy", "qz", "qw"], metavar=("QX", "QY", "QZ", "QW"), help="quaternion column names in x y z w order (default qx qy qz qw)"
    )
    p.add_argument("--delimiter", default=",", help="field separator (default ','; use '\\t' for tab)")
    p.add_argument("--skip-rows", type=int, default=0, help="lines before the header row to ignore (default 0)")
    p.add_argument("--drop-nonfinite", action="store_true", help="drop rows with blank, NaN or infinite values and count them, instead of failing")
    _add_common(p)
    p.set_defaults(func=_cmd_csv)


def _limits(args: argparse.Namespace) -> Any:
    from ..cli import CliError
    from .bounds import DEFAULT_LIMITS, Limits

    kw = {k: v for k, v in (("max_duration_s", args.max_duration_s), ("max_frames", args.max_frames)) if v is not None}
    try:
        return Limits(**{**DEFAULT_LIMITS.__dict__, **kw})
    except ValueError as e:
        raise CliError(str(e).replace("Limits.max_", "--max-").replace("_", "-")) from None


def _setup(args: argparse.Namespace) -> tuple[Any, Any, float | None]:
    from ..canvas import DEFAULT_CANVAS, Canvas
    from ..cli import CliError
    from ..geometry import check_quat_tol
    from .convert import Calibration, MetaOptions

    if args.quat_tol is not None:
        try:
            check_quat_tol(args.quat_tol)
        except ValueError as e:
            raise CliError(f"--quat-tol: {e}") from None
    if getattr(args, "skip_rows", 0) < 0:
        raise CliError(f"--skip-rows must be >= 0, got {args.skip_rows}")

    calib = Calibration.load(args.calibration) if args.calibration else Calibration()
    if args.tip_offset_mm is not None:
        calib = calib.with_tip_offset(args.tip_offset_mm)
    canvas = Canvas(
        size_mm=DEFAULT_CANVAS.size_mm if args.canvas_size_mm is None else args.canvas_size_mm,
        px=DEFAULT_CANVAS.px if args.canvas_px is None else args.canvas_px,
    )
    try:
        meta = MetaOptions(
            sample_id=args.sample_id, character=args.character, script=args.script, calligrapher=args.calligrapher, canvas=canvas
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    return calib, meta, args.quat_tol


def _outputs(args: argparse.Namespace, meta: Any) -> list[tuple[Path, Any]]:
    """(output path, metadata) per input."""
    from dataclasses import replace

    from ..errors import CliError

    ins: list[Path] = args.inputs
    out: Path = args.output
    if len(ins) > 1 and args.sample_id:
        raise CliError("--sample-id names one sample; give one input, or leave it out to use each input's name")
    if out.suffix == ".mcap":
        if len(ins) > 1:
            raise CliError(f"--out {out} is a file but {len(ins)} inputs were given; give a directory")
        if out.is_dir():
            raise CliError(f"--out {out} is a directory; give a file name or a directory without the .mcap suffix")
        return [(out, meta)]
    from .bounds import check_sample_id

    res = []
    for p in ins:
        sid = meta.sample_id or (p.name if p.is_dir() else p.stem)
        why = check_sample_id(sid)
        if why:
            raise CliError(f"{p}: {why}; pass --sample-id with a plain name (it becomes the output file name)")
        res.append((out / f"{sid}.mcap", replace(meta, sample_id=sid)))
    names = [o for o, _ in res]
    if len(set(names)) != len(names):
        raise CliError("two inputs have the same name, so their outputs would collide; convert them separately with --sample-id")
    return res


def _run_all(args: argparse.Namespace, meta: Any, convert: Callable[[Path, Path, Any], Any]) -> int:
    """Convert every input; report each failure and go on, so one bad file does not hide the others."""
    from .convert import ConversionError

    failed = 0
    for src, (dst, m) in zip(args.inputs, _outputs(args, meta)):
        try:
            r = convert(src, dst, m)
        except (ConversionError, ValueError, OSError) as e:
            failed += 1
            print(f"callibench: error: {e if str(src) in str(e) else f'{src}: {e}'}", file=sys.stderr)
            continue
        except Exception as e:  # noqa: BLE001 - a bug must not stop the batch either; it is named as one
            failed += 1
            print(f"callibench: error: {src}: unexpected {type(e).__name__} ({e}); please report this as a bug", file=sys.stderr)
            continue
        extra = f", {r.n_dropped} rows dropped" if r.n_dropped else ""
        print(f"wrote {r.path} ({r.n_poses} poses{extra}; {'; '.join(r.notes)})")
        for w in r.warnings:
            print(f"callibench: warning: {r.path}: {w}", file=sys.stderr)
    if failed:
        print(f"callibench: {failed} of {len(args.inputs)} inputs failed; nothing was written for them", file=sys.stderr)
        return 2
    return 0


def _cmd_rosbag(args: argparse.Namespace) -> int:
    from ..trajectory import UNIT_QUAT_TOL
    from .convert import convert_rosbag

    calib, meta, tol = _setup(args)
    limits = _limits(args)
    image_topic = None if args.no_image else args.image_topic
    return _run_all(
        args,
        meta,
        lambda src, dst, m: convert_rosbag(
            src,
            dst,
            pose_topic=args.pose_topic,
            image_topic=image_topic,
            time_source=args.time,
            calibration=calib,
            meta=m,
            quat_tol=UNIT_QUAT_TOL if tol is None else tol,
            overwrite=args.overwrite,
            limits=limits,
        ),
    )


def _cmd_csv(args: argparse.Namespace) -> int:
    from ..trajectory import UNIT_QUAT_TOL
    from .convert import CsvColumns, convert_mocap_csv

    calib, meta, tol = _setup(args)
    limits = _limits(args)
    cols = CsvColumns(args.time_col, *args.pos_cols, *args.quat_cols)
    delim = "\t" if args.delimiter in ("\\t", "tab") else args.delimiter
    return _run_all(
        args,
        meta,
        lambda src, dst, m: convert_mocap_csv(
            src,
            dst,
            time_unit=args.time_unit,
            position_unit=args.position_unit,
            columns=cols,
            calibration=calib,
            meta=m,
            delimiter=delim,
            skip_rows=args.skip_rows,
            drop_nonfinite=args.drop_nonfinite,
            quat_tol=UNIT_QUAT_TOL if tol is None else tol,
            overwrite=args.overwrite,
            limits=limits,
        ),
    )
