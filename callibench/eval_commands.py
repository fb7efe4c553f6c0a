"""CLI: ``callibench evaluate``, ``callibench leaderboard``, ``callibench compare``, ``callibench check-results``,
``callibench methods``, ``callibench merge-results``.

Top-level imports are kept light; the commands import the harness when they run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]

DEFAULT_RUNS = "runs"
DEFAULT_RESULTS = "leaderboard/results"


def _evaluate(args: argparse.Namespace) -> int:
    from .errors import CliError
    from .eval.predictions import PredictionDirMethod
    from .eval.results import parse_shard, result_filename
    from .eval.runner import evaluate, summarize_rows
    from .eval.splits import load_split
    from .methods import get_method
    from .protocols import PROTOCOL_REGISTRY, get_protocol

    if (args.method is None) == (args.predictions is None):
        raise CliError("give exactly one of --method NAME or --predictions DIR")
    method = get_method(args.method) if args.method else PredictionDirMethod(args.predictions)
    protocol = get_protocol(args.protocol, calibration=args.calibration)
    if protocol.name not in ("m", "s"):
        raise CliError(f"protocol {protocol.name!r} rows are made by `{PROTOCOL_REGISTRY[protocol.name].run_by}`, "
                       f"not by `callibench evaluate` (which takes m or s)")
    if not protocol.accepts(method.output):
        raise ValueError(f"method {method.name!r} outputs 6-DoF trajectories; it is scored under --protocol s only")
    shard = parse_shard(args.shard)
    workers = parse_workers(args.workers)
    source = load_split(args.split, args.data)
    cal = getattr(protocol, "calibration", None) if method.output == "centerline" else None
    out = Path(args.out)
    if out.suffix != ".jsonl":
        out = out / result_filename(method.name, source.dataset, source.split, protocol, cal, shard)
    rows = evaluate(method, source, protocol, out, seed=args.seed, limit=args.limit, shard=shard,
                    device=args.device, progress=not args.quiet, workers=workers)
    print(f"{method.name} /{protocol.name} on {source.dataset} {source.split}"
          f"{' (synthetic)' if source.synthetic else ''}: {out}")
    print(summarize_rows(rows))
    return 0


def parse_workers(text: str | None) -> int:
    """``--workers`` -> a count >= 1; None -> the default (:func:`callibench.eval.pool.default_workers`)."""
    from .errors import CliError
    from .eval.pool import check_workers, default_workers

    try:
        return default_workers() if text is None else check_workers(text)
    except ValueError as e:
        raise CliError(str(e)) from None


def add_workers_arg(p: argparse.ArgumentParser) -> None:
    """The shared ``--workers N`` option."""
    p.add_argument("--workers", default=None, metavar="N",
                   help="worker processes the samples are mapped over (default: min(4, CPU count), or "
                   "$CALLIBENCH_WORKERS; 1 = in this process); the rows are the same except timings")


def _merge_results(args: argparse.Namespace) -> int:
    from .eval.merge import merge_result_files

    got = merge_result_files(args.out, args.inputs, copy_predictions=not args.no_predictions)
    print(f"wrote {args.out}: {got['rows']} rows from {got['files']} file(s)"
          f"{_preds_note(got)}")
    return 0


def _preds_note(got: dict[str, int]) -> str:
    return f", {got['preds']} prediction file(s) into its .predictions folder" if got["preds"] else ""


def _leaderboard(args: argparse.Namespace) -> int:
    from .errors import CliError
    from .leaderboard import load_result_rows, markdown_preamble, plot_bars, render_tables, result_files, summarize, write_all

    given = [Path(p) for p in list(args.results) + list(args.results_dir or [])]
    files = result_files(given or [Path(DEFAULT_RESULTS)])
    if not files:
        raise CliError(f"no result files under {', '.join(map(str, given or [DEFAULT_RESULTS]))}")
    if args.pack:
        from .eval.budget import pack_predictions

        got = pack_predictions(files, args.pack)
        note = f"; {got['missing']} row(s) have no prediction file here" if got["missing"] else ""
        print(f"wrote {args.pack}: {got['files']} prediction files, {got['bytes'] / 2**20:.1f} MiB{note}")
        return 0
    rows = load_result_rows(files)
    if args.scale:
        from .eval.scale import run_scale_command

        return run_scale_command(rows, args.scale, args.scale_root, n_boot=args.n_boot, seed=args.seed)
    summary = summarize(rows, n_boot=args.n_boot, seed=args.seed)
    preamble = markdown_preamble(files, len(rows), Path.cwd())
    if args.write:
        from .atomic import atomic_write_text
        from .compare import reference_comparisons

        for p in write_all(summary, args.write, preamble=preamble, scale_csv=_scale_csv(args, given)):
            print(f"wrote {p}")
        text = reference_comparisons(rows, n_boot=args.n_boot, seed=args.seed)
        if text:
            atomic_write_text(Path(args.write) / "comparisons.md", text)
            print(f"wrote {Path(args.write) / 'comparisons.md'}")
    elif args.out:
        from .atomic import atomic_write_text

        kw = {"md": {"preamble": preamble}, "html": {"scale_csv": _scale_csv(args, given)}}.get(args.format, {})
        atomic_write_text(args.out, render_tables(summary, args.format, **kw))
    else:
        print(render_tables(summary, args.format, **({"scale_csv": _scale_csv(args, given)} if args.format == "html" else {})),
              end="")
    if args.plot:
        plot_bars(summary, args.metric, args.plot)
    if args.figures:
        from .viz.figures import plot_figures

        by_dir: dict[Path, list[Path]] = {}
        for f in files:
            by_dir.setdefault(f.parent, []).append(f)
        out = []
        for d, fs in sorted(by_dir.items()):
            out += plot_figures(load_result_rows(fs), d, args.figures)
        for p in out:
            print(f"wrote {p}")
        if not out:
            print("no /s predictions to draw figures from")
    return 0


def _scale_csv(args: argparse.Namespace, given: list[Path]) -> Path | None:
    """The scale cards the HTML page shows: --scale-card, else ``scale.csv`` beside the (first) results
    folder, where ``--scale`` writes it by default (leaderboard/results -> leaderboard/scale.csv)."""
    from .errors import CliError

    if args.scale_card is not None:
        if not Path(args.scale_card).is_file():
            raise CliError(f"--scale-card {args.scale_card}: no such file; write it with `callibench leaderboard --scale`")
        return Path(args.scale_card)
    first = (given or [Path(DEFAULT_RESULTS)])[0]
    beside = (first if first.is_dir() else first.parent).parent / "scale.csv"
    return beside if beside.is_file() else None


def _run_rows(spec: str) -> list[dict[str, Any]]:
    """Rows of one run given as a JSONL file, or a quoted glob of its shard files."""
    import glob

    from .errors import CliError
    from .leaderboard import load_result_rows

    paths = sorted(glob.glob(spec)) if any(ch in spec for ch in "*?[") else [spec]
    if not paths:
        raise CliError(f"{spec}: no result file matches")
    return load_result_rows(paths)


def _compare(args: argparse.Namespace) -> int:
    from .compare import compare_rows, plot_pairs, to_markdown

    rows_a, rows_b = _run_rows(args.a), _run_rows(args.b)
    c = compare_rows(rows_a, rows_b, metrics=args.metric or None, n_boot=args.n_boot, seed=args.seed)
    print(to_markdown(c), end="")
    if args.json:
        from .atomic import atomic_write_text

        atomic_write_text(args.json, c.to_json() + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        plot_pairs(rows_a, rows_b, c, args.plot, metrics=args.metric or None)
        print(f"wrote {args.plot}")
    return 0


def _split_ids_of(data: str) -> Any:
    """(dataset, split) -> the split's ids where ``data`` holds that dataset's split, else None."""
    from .eval.splits import load_split

    cache: dict[tuple[str, str], Any] = {}

    def ids(dataset: str, split: str) -> Any:
        if (dataset, split) not in cache:
            try:
                src = load_split(split, data)
                cache[dataset, split] = src.ids if src.dataset == dataset else None
            except (ValueError, FileNotFoundError):
                cache[dataset, split] = None
        return cache[dataset, split]

    return ids


def _check_results(args: argparse.Namespace) -> int:
    from .eval.check import check_results
    from .leaderboard import result_files

    files = result_files(args.files) if all(Path(f).exists() for f in args.files) else args.files
    problems, summary = check_results(files, check_names=not args.any_name,
                                      split_ids=_split_ids_of(args.data) if args.data else None)
    for label, s in summary["runs"].items():
        mf = f", {s['metric_failures']} metric failure(s)" if s.get("metric_failures") else ""
        print(f"{label}: {s['n']} of {s['expected']} samples, {s['failed']} failed{mf}")
    if problems:
        for p in problems:
            print(f"problem: {p}")
        print(f"{len(problems)} problem(s) in {summary['rows']} rows")
        return 1
    print(f"ok: {summary['rows']} rows, {len(summary['runs'])} run(s), every split fully covered, versions consistent")
    return 0


def _methods(args: argparse.Namespace) -> int:
    from .methods import available_methods, get_method

    for name, e in available_methods().items():
        try:
            m = get_method(name)
            desc = f"{m.output:10s} v{m.version}{'  reference' if getattr(m, 'uses_reference', False) else ''}"
        except Exception as ex:  # list a broken third-party method rather than hide it
            desc = f"(cannot load: {type(ex).__name__}: {ex})"
        print(f"{name:16s} {desc:28s} {e.source}  {e.target}")
    return 0


def register(groups: dict[str, Any]) -> None:
    """Add ``evaluate``, ``leaderboard``, ``check-results`` and ``methods`` to the top-level subcommands."""
    root = groups["root"]
    p = root.add_parser("evaluate", help="run a method on a split under a protocol -> JSONL result rows",
                        description="Run a method on a split under protocol /m or /s; one result row per sample is "
                        "appended to a JSONL file (a rerun resumes). Units: mm, s.")
    p.add_argument("--method", help="registered method name (see `callibench methods`)")
    p.add_argument("--predictions", metavar="DIR", help="score predictions made elsewhere: DIR/<sample id>.npz")
    p.add_argument("--split", required=True, help="train|val|test|collected, regular|running|cursive|clerical "
                   "(scans of the script sets), regular-clean etc. (their clean renders), or a folder of PNG/JPEG images")
    p.add_argument("--protocol", default="s", help="m (draw centerlines) or s (particle simulator; default)")
    p.add_argument("--calibration", default=None, help="width -> tip-height calibration of /s for centerline methods: sim (default) or callirewrite")
    p.add_argument("--data", default=None, help="dataset root (default: the built-in data) or font data dir")
    p.add_argument("--out", default=DEFAULT_RUNS, help="results .jsonl file, or a folder for an automatically "
                   f"named one (default: {DEFAULT_RUNS}/)")
    p.add_argument("--limit", type=int, default=None, help="only the first N samples of the split")
    p.add_argument("--shard", default="0/1", help="i/n: evaluate every n-th sample starting at i")
    p.add_argument("--seed", type=int, default=0, help="simulator seed of /s renders")
    p.add_argument("--device", default="cpu", help="passed to the method's setup()")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_workers_arg(p)
    p.set_defaults(func=_evaluate)

    p = root.add_parser("merge-results", help="merge the shard files of one run into one results file",
                        description="Merge the JSONL shard files of one run (e.g. the tasks of "
                        "scripts/slurm_leaderboard.sh) into OUT, rows in the split's order, as one unsharded run "
                        "writes them. Refuses rows of different settings, duplicate samples, and OUT existing.")
    p.add_argument("out", type=Path, help="the merged .jsonl file to write (must not exist)")
    p.add_argument("inputs", nargs="+", type=Path, help="the shard .jsonl files of one run")
    p.add_argument("--no-predictions", action="store_true",
                   help="do not copy the saved predictions into <OUT>.predictions (rows keep paths to the shards' own)")
    p.set_defaults(func=_merge_results)

    p = root.add_parser("leaderboard", help="result rows -> the paper's tables with bootstrap 95%% intervals",
                        description="Build the leaderboard tables (Tables I-IV and all metrics) from stored result rows; "
                        "never reruns methods. Shard files of one run merge here.")
    p.add_argument("results", nargs="*", help=f"JSONL files or folders (default: {DEFAULT_RESULTS}/)")
    p.add_argument("--results", dest="results_dir", action="append", metavar="DIR",
                   help=f"a results folder or file (repeatable; default: {DEFAULT_RESULTS}/)")
    p.add_argument("--format", choices=("md", "tex", "html", "csv"), default="md", help="format of --out / stdout")
    p.add_argument("--out", default=None, help="output file (default: stdout)")
    p.add_argument("--write", metavar="DIR", default=None,
                   help="write README.md, leaderboard.tex, index.html and leaderboard.csv into DIR")
    p.add_argument("--figures", nargs="?", const="leaderboard/figures", default=None, metavar="DIR",
                   help="also draw a Fig. 5-style PNG per split from the saved predictions (default DIR: leaderboard/figures)")
    p.add_argument("--pack", metavar="OUT.tar", default=None,
                   help="only write every saved prediction of the given runs that exists here into one tar "
                   "(outside git; unpack into the results folder to restore them)")
    p.add_argument("--plot", default=None, help="also write a bar plot with CIs (PNG/PDF/SVG)")
    p.add_argument("--metric", default="cldice", help="metric of the bar plot (default: cldice)")
    p.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--scale", nargs="?", const="leaderboard", default=None, metavar="DIR",
                   help="instead of tables, write the scale card of every split with rows (scale.md, scale.csv) "
                        "into DIR (default: leaderboard)")
    p.add_argument("--scale-card", default=None, metavar="FILE",
                   help="scale cards (scale.csv) shown beside the tables of the HTML page (default: scale.csv "
                   "beside the results folder, if there)")
    p.add_argument("--scale-root", action="append", default=[], metavar="DATASET=PATH",
                   help="with --scale: the CalliTraj root of a dataset (font sets and the demo need none)")
    p.set_defaults(func=_leaderboard)

    p = root.add_parser("compare", help="paired comparison of two result runs on the same samples",
                        description="Pair the rows of run A and run B by sample id and report, per metric, the means, "
                        "the mean difference A - B with a paired bootstrap 95% interval, wins/ties/losses and the "
                        "Wilcoxon signed-rank p-value. Failed and unpaired samples are counted, never dropped.")
    p.add_argument("a", help="run A: a JSONL result file (or a quoted glob of its shard files)")
    p.add_argument("b", help="run B: a JSONL result file (or a quoted glob of its shard files)")
    p.add_argument("--metric", action="append", help="metric to compare (repeatable; default: all with values)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the comparison as JSON")
    p.add_argument("--plot", default=None, metavar="FILE", help="also write per-sample A-vs-B scatter plots (PNG/PDF/SVG)")
    p.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.set_defaults(func=_compare)

    p = root.add_parser("check-results", help="check result files: schema, coverage, duplicates, versions",
                        description="Check JSONL result files (the shards of a run may be given together): schema, "
                        "full coverage of the split, no duplicates, versions and hashes consistent. Exit 1 with "
                        "every problem listed.")
    p.add_argument("files", nargs="+", help="JSONL result files or folders of them")
    p.add_argument("--any-name", action="store_true",
                   help="do not hold file names to the <method>__<dataset>__<split>__<protocol>... pattern")
    p.add_argument("--data", default=None, metavar="ROOT",
                   help="data root (or font data dir) holding the rows' splits: name every sample id that is not "
                        "in its split (without it a foreign id shows as a split_ids_hash mismatch)")
    p.set_defaults(func=_check_results)

    p = root.add_parser("methods", help="list registered methods", description="List built-in and entry-point methods.")
    p.set_defaults(func=_methods)
