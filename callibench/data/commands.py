"""`callibench data info|validate|index` and `callibench demo` (registered by cli.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SEG_HELP = "contact hysteresis for stroke segmentation: enter below --z-down mm, leave above --z-up mm"


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the data subcommands and the top-level demo command."""
    data = groups["data"]
    p = data.add_parser("info", help="summarise CalliTraj logs or a dataset root (units: mm, s)",
                        description="Summarise CalliTraj logs or dataset roots: per root its logs, calligraphers, "
                        "characters, scripts, splits and whether it is synthetic; per log its character, pose count, "
                        "duration and rate, height range, pen-down segments (found by contact hysteresis) and scan. "
                        "A root lists its first five logs. Units: mm, s.")
    p.add_argument("paths", nargs="+", type=Path, help="dataset roots or .mcap logs")
    p.add_argument("--z-down", type=float, default=-0.2, help=SEG_HELP)
    p.add_argument("--z-up", type=float, default=0.2, help=SEG_HELP)
    p.set_defaults(func=cmd_info)

    p = data.add_parser("validate", help="check every log and table of a root (or single logs); lists every bad file",
                        description="Check every MCAP log of a dataset root (or the logs given) against the CalliTraj "
                        "profile and the documented bounds, and the root's index.csv and splits.json against its logs. "
                        "Every bad file is listed (BAD), then the warnings (WARN); exit 1 if any file is bad.")
    p.add_argument("paths", nargs="+", type=Path, help="dataset roots or .mcap logs")
    p.add_argument("--max-duration-s", type=float, default=None, help="bound on a log's duration, s (default 3600)")
    p.add_argument("--max-frames", type=int, default=None, help="bound on a log's pose count (default 1,000,000)")
    p.set_defaults(func=cmd_validate)

    p = data.add_parser("index", help="(re)build index.csv and splits.json of a dataset root from its logs",
                        description="Read every log under ROOT/logs/ and (re)write ROOT/index.csv (one row per log) and "
                        "ROOT/splits.json (calligrapher-disjoint train/val/test and collected splits drawn with --seed), "
                        "then summarise the root.")
    p.add_argument("root", type=Path, help="dataset root (the folder holding logs/)")
    p.add_argument("--seed", type=int, default=0, help="seed of the calligrapher-disjoint splits")
    p.set_defaults(func=cmd_index)

    p = groups["root"].add_parser("demo", help="write the built-in demo logs (synthetic) and summarise them",
                                  description="Write the built-in demo dataset root: a few synthetic CalliTraj logs "
                                  "(labelled synthetic, dataset callibench-demo) with index.csv and splits.json, then "
                                  "summarise it. A quick way to try `evaluate`, `replay` and `view` without the font data.")
    p.add_argument("--out", type=Path, default=Path("demo-data"), help="dataset root to write (default demo-data/)")
    p.set_defaults(func=cmd_demo)


def _segmentation(args: argparse.Namespace):
    from ..trajectory import SegmentationParams

    return SegmentationParams(z_down_mm=args.z_down, z_up_mm=args.z_up)


def _describe_log(path: Path, params) -> str:
    from ..trajectory import segment_strokes
    from .mcap_io import read_sample

    s = read_sample(path)
    tr, m = s.trajectory, s.meta
    rate = (len(tr) - 1) / tr.duration if tr.duration > 0 else float("nan")
    segs = segment_strokes(tr, params)
    intended = "?" if m.n_segments is None else str(m.n_segments)
    label = "SYNTHETIC" if m.synthetic else "recorded"
    z = tr.pos[:, 2]
    return (
        f"{path}: {m.sample_id} '{m.character}' script={m.script or '?'} calligrapher={m.calligrapher} [{label}]\n"
        f"  {len(tr)} poses, {tr.duration:.2f} s at {rate:.1f} Hz; z from {z.min():.2f} to {z.max():.2f} mm; "
        f"pen-down segments: {len(segs)} found, {intended} intended; "
        f"scan: {'%dx%d' % s.image.shape[::-1] if s.image is not None else 'none'}; canvas {m.canvas.size_mm:g} mm / {m.canvas.px} px"
    )


def _describe_root(root: Path) -> str:
    from .dataset import load_index, load_splits

    idx = load_index(root)
    lines = [f"{root}: {len(idx)} logs, {idx['calligrapher'].nunique()} calligraphers, {idx['character'].nunique()} characters"]
    synth = int(idx["synthetic"].astype(str).str.lower().eq("true").sum())
    if synth:
        gens = ", ".join(sorted(set(idx["generator"])))
        lines.append(f"  SYNTHETIC: {synth} of {len(idx)} logs (generator: {gens}); not the real CalliTraj-1k")
    lines.append("  scripts: " + ", ".join(f"{k or '?'}={v}" for k, v in idx["script"].value_counts().sort_index().items()))
    try:
        s = load_splits(root)
        for name, ids in s["splits"].items():
            lines.append(f"  split {name}: {len(ids)} samples from calligraphers {', '.join(s['calligraphers'][name]) or '-'}")
        if s.get("unused"):
            lines.append(f"  unused (collected calligraphers beyond the held-out count): {len(s['unused'])}")
    except FileNotFoundError as e:
        lines.append(f"  no splits: {e}")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    params = _segmentation(args)
    for p in args.paths:
        if p.is_dir():
            print(_describe_root(p))
            for log in sorted((p / "logs").glob("*/*.mcap"))[:5]:
                print(_describe_log(log, params))
            n = len(list((p / "logs").glob("*/*.mcap")))
            if n > 5:
                print(f"  ... and {n - 5} more logs")
        else:
            print(_describe_log(p, params))
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..errors import CliError
    from .bounds import DEFAULT_LIMITS, Limits
    from .dataset import validate_root
    from .mcap_io import read_sample

    kw = {k: v for k, v in (("max_duration_s", args.max_duration_s), ("max_frames", args.max_frames)) if v is not None}
    try:
        limits = Limits(**{**DEFAULT_LIMITS.__dict__, **kw})
    except ValueError as e:
        raise CliError(str(e)) from None
    problems: list[tuple[str, str]] = []
    warns: list[tuple[str, str]] = []
    n_files = 0
    for p in tqdm(args.paths, desc="validate", unit="path", disable=len(args.paths) < 5, file=sys.stderr):
        if p.is_dir():
            n_files += len(list((p / "logs").glob("*/*.mcap")))
            problems += validate_root(p, limits=limits, warnings=warns)
            continue
        n_files += 1
        try:
            warns += [(str(p), w) for w in read_sample(p, limits=limits).warnings]
        except (ValueError, OSError) as e:
            problems.append((str(p), str(e)))
        except Exception as e:  # noqa: BLE001 - one file must not hide the others
            problems.append((str(p), f"unexpected {type(e).__name__} while reading ({e}); please report this as a bug"))
    for where, what in problems:
        print(f"BAD {where}: {what}" if not what.startswith(where) else f"BAD {what}")
    for where, what in warns:
        print(f"WARN {where}: {what}")
    print(f"{n_files} logs checked, {len(problems)} problems, {len(warns)} warnings")
    return 1 if problems else 0


def cmd_index(args: argparse.Namespace) -> int:
    from .dataset import write_dataset_tables

    write_dataset_tables(args.root, seed=args.seed)
    print(_describe_root(args.root))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import write_demo_root

    root = write_demo_root(args.out)
    print(f"wrote synthetic demo logs to {root}/")
    args.paths, args.z_down, args.z_up = [root], -0.2, 0.2
    return cmd_info(args)
