"""``callibench data prepare`` and ``callibench data show``: the character data commands.

Top-level imports stay light (the CLI imports every command module to build its parser);
the data code is imported inside the command functions.
"""

from __future__ import annotations

import argparse


def _prepare(args: argparse.Namespace) -> int:
    from ..errors import CliError
    from .fontdata import FetchError, data_dir, prepare_packages
    from .fontdata.sets import DEFAULT_SCRIPTS, SetSource, build_script_set

    if (args.font is None) != (args.script is None):
        raise CliError("--font PATH and --script NAME go together")
    if args.n < 1:
        raise CliError(f"--n must be a positive number of characters, got {args.n}")
    root = data_dir(args.data)
    try:
        done = prepare_packages(root, from_dir=args.from_dir, progress=not args.quiet)
    except FetchError as e:
        raise CliError(str(e)) from e
    for spec, rebuilt in done.items():
        print(f"{spec}: {'fetched and extracted' if rebuilt else 'cached, checksums ok'}")
    if args.no_sets:
        return 0
    plan: dict[str, list[SetSource] | None] = {s: None for s in DEFAULT_SCRIPTS}
    if args.font is not None:
        # A user font replaces (or adds) the set of the script it is given for.
        script = {s.lower(): s for s in DEFAULT_SCRIPTS}.get(args.script.lower(), args.script)
        plan[script] = [SetSource("file", 1.0, path=args.font, licence=args.licence)]
    for script, sources in plan.items():
        meta = build_script_set(script, sources, n=args.n, seed=args.seed, data=root, progress=not args.quiet)
        skipped = "; ".join(f"{f}: {c['missing']} missing, {c['blank']} blank, {c['tofu']} tofu"
                            for f, c in meta["skipped"].items())
        state = "built" if meta["rebuilt"] else "up to date"
        synth = " (synthetic)" if meta.get("synthetic") else ""
        print(f"set {script}{synth}: {meta['n']} characters, {state}; skipped {skipped}")
    print(f"data directory: {root}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from ..errors import CliError
    from .fontdata.show import show_characters

    script = args.script
    if len(args.chars) == 2 and args.chars[0].lower() in SET_NAMES and args.chars[1].lstrip("-").isdigit():
        # `data show SPLIT INDEX`: the INDEX-th character of a script test set, drawn from that set.
        from .fontdata.sets import load_script_set

        name, i = SET_NAMES[args.chars[0].lower()], int(args.chars[1])
        try:
            items = load_script_set(name, args.data)
        except FileNotFoundError as e:
            raise CliError(f"{e}; build the sets with `callibench data prepare`") from e
        if not -len(items) <= i < len(items):
            raise CliError(f"index {i} is out of range for the {name} set of {len(items)} characters")
        chars, script = [items[i][1]], name
    else:
        chars = [c for arg in args.chars for c in arg]  # "永和" and "永 和" both give two characters
    try:
        out = show_characters(chars, args.out, script=script, data=args.data)
    except KeyError as e:
        raise CliError(str(e).strip("'\"")) from e
    print(out)
    return 0


# Script test-set names accepted by `data show SPLIT INDEX` (lower case -> the sets' own names).
SET_NAMES = {"regular": "Regular", "running": "Running", "cursive": "Cursive", "clerical": "Clerical"}


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add ``data prepare`` and ``data show``."""
    data = groups["data"]
    p = data.add_parser(
        "prepare",
        help="fetch the character data (npm pack, pinned, checksummed) and build the script test sets",
        description="Fetch hanzi-writer-data and the @fontsource calligraphy fonts at pinned versions with "
        "`npm pack`, verify their sha512 integrity, extract them into the data directory, and build the "
        "Regular, Running, Cursive and Clerical (synthetic) test sets. Re-running does nothing.",
    )
    p.add_argument("--data", default=None, help="data directory (default $CALLIBENCH_DATA, else ~/.cache/callibench)")
    p.add_argument("--from", dest="from_dir", default=None, metavar="DIR",
                   help="take the package tarballs (as written by `npm pack NAME@VERSION`) from DIR instead of npm")
    p.add_argument("--n", type=int, default=200, help="characters per script set (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the character selection (default 0)")
    p.add_argument("--font", default=None, metavar="PATH", help="a font file (.ttf/.otf/.woff/.woff2) for --script")
    p.add_argument("--script", default=None, metavar="NAME", help="the script the --font set is built for")
    p.add_argument("--licence", default="unknown (user-supplied font)", help="licence recorded for --font")
    p.add_argument("--no-sets", action="store_true", help="only fetch and verify the packages")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_prepare)

    s = data.add_parser(
        "show",
        help="figure of characters: ink, stroke masks by order, medians with widths",
        description="Draw each CHAR: its ink (from --script's set or font, else the stroke data), the stroke "
        "masks coloured by writing order with numbered starts, and the medians with their local widths.",
    )
    s.add_argument("chars", nargs="+", metavar="CHAR",
                   help="characters to show, or SPLIT INDEX: a script set (regular, running, cursive, clerical) and "
                   "the 0-based index of its character")
    s.add_argument("--script", default=None, help="Regular, Running, Cursive or Clerical (default: stroke data ink)")
    s.add_argument("--out", required=True, help="output PNG file")
    s.add_argument("--data", default=None, help="data directory")
    s.set_defaults(func=_show)
