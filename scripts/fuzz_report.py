#!/usr/bin/env python
"""Outcomes of hostile inputs by category, for the crafted corpus and fuzzed inputs per reader.

    nice -n 10 python scripts/fuzz_report.py --n 1000 --out fuzz-report.md

Sets: ``crafted`` (one case per defect class of issue 14: logs, CSV, bags, archives, batches),
``mcap`` (the log reader: bit flips, truncation, splices, message/metadata mutations),
``csv`` (the CSV converter: hostile cells, rows, headers, options, byte flips), ``bag`` (the
bag converter: ROS 2 sqlite3/mcap and ROS 1 bags with hostile values, images, byte damage);
the evaluation side (``tests/fuzzkit_eval.py``, not in the default sets): ``eval-crafted`` (one
case per results/prediction defect class), ``results`` (mutated result rows through
check-results and the leaderboard), ``predictions`` (mutated ``--predictions`` files).
Cases come from ``tests/fuzzkit.py`` with a verdict from the documented rules.

Categories: *clean error* (the package's own error), *traceback* (any other exception),
*hang* (no answer after --timeout s, default 10; every input here is under 1 MB), *silent
wrong* (accepted although the verdict is "error", accepted without the warning a "warn" case
needs, or read content that differs from the original or breaks a documented bound), *ok*
(accepted and right), *refused valid* (a valid input refused). Each case runs in a worker
process with an address-space limit (--mem-gib), killed and restarted on a hang.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

CATS = ["clean error", "traceback", "hang", "silent wrong", "ok", "refused valid"]


def _cases(kind: str, n: int, seed: int, tmp: Path) -> list:
    import fuzzkit as fk

    if kind == "crafted":
        return fk.crafted_cases(tmp)
    if kind == "mcap":
        return fk.mcap_cases(n, seed, tmp)
    if kind == "csv":
        return fk.csv_cases(n, seed)
    if kind == "bag":
        return fk.bag_cases(n, seed, tmp)
    if kind in ("results", "predictions", "eval-crafted"):  # the evaluation side (tests/fuzzkit_eval.py)
        import fuzzkit_eval as fe

        return {"results": fe.results_cases, "predictions": fe.prediction_cases}[kind](n, seed, tmp) \
            if kind != "eval-crafted" else fe.eval_crafted_cases(tmp)
    raise SystemExit(f"unknown set {kind!r}")


def _worker(conn, kind: str, n: int, seed: int, mem_gib: float) -> None:
    lim = int(mem_gib * (1 << 30))
    resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    import warnings

    warnings.simplefilter("ignore")
    import fuzzkit as fk

    with tempfile.TemporaryDirectory(prefix="fuzz-") as t:
        tmp = Path(t)
        cases = _cases(kind, n, seed, tmp)
        conn.send(len(cases))
        while True:
            i = conn.recv()
            if i is None:
                return
            d = tmp / f"case{i}"
            d.mkdir()
            try:
                cat, detail = fk.outcome(cases[i], d)
            except MemoryError:
                cat, detail = "traceback", "MemoryError"
            conn.send((i, cases[i].name, cases[i].verdict, cat, detail))
            import shutil

            shutil.rmtree(d, ignore_errors=True)


class Runner:
    def __init__(self, kind: str, n: int, seed: int, mem_gib: float) -> None:
        self.args = (kind, n, seed, mem_gib)
        self.ctx = mp.get_context("fork")
        self.proc = None
        self.count = self._start()

    def _start(self) -> int:
        a, b = self.ctx.Pipe()
        self.conn = a
        self.proc = self.ctx.Process(target=_worker, args=(b, *self.args), daemon=True)
        self.proc.start()
        if not a.poll(600):
            raise SystemExit("worker did not build its cases in 600 s")
        return a.recv()

    def run(self, i: int, timeout: float) -> tuple:
        self.conn.send(i)
        if self.conn.poll(timeout):
            try:
                return self.conn.recv()
            except EOFError:
                pass
        else:
            self.proc.kill()
            self.proc.join()
            self._start()
            return (i, "?", "?", "hang", f"no answer after {timeout:g} s")
        # the worker died (killed by the OS for memory, or a crash in C code)
        self.proc.join()
        code = self.proc.exitcode
        self._start()
        return (i, "?", "?", "traceback", f"worker died (exit {code})")

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", nargs="+", default=["crafted", "mcap", "csv", "bag"])
    ap.add_argument("--n", type=int, default=1000, help="fuzzed cases per reader (default 1000)")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds before a case counts as a hang (default 10)")
    ap.add_argument("--mem-gib", type=float, default=3.0, help="address-space limit of the worker (default 3 GiB)")
    ap.add_argument("--out", type=Path, help="also write the table and every non-ok case here (Markdown)")
    args = ap.parse_args(argv)
    rows, details = [], []
    for kind in args.sets:
        t0 = time.time()
        r = Runner(kind, args.n, args.seed, args.mem_gib)
        counts: Counter = Counter()
        by_class: dict = defaultdict(Counter)
        for i in range(r.count):
            idx, name, verdict, cat, detail = r.run(i, args.timeout)
            counts[cat] += 1
            by_class[name][cat] += 1
            if cat not in ("ok", "clean error"):
                details.append(f"| {kind} | {idx} | {name} | {verdict} | {cat} | {detail.replace('|', '/')} |")
        r.close()
        rows.append((kind, r.count, counts, time.time() - t0))
        print(f"{kind}: {r.count} cases in {time.time() - t0:.0f} s: " + ", ".join(f"{c} {counts[c]}" for c in CATS), flush=True)
    head = "| set | cases | " + " | ".join(CATS) + " |\n|---|---:|" + "---:|" * len(CATS)
    table = "\n".join([head] + [f"| {k} | {n} | " + " | ".join(str(c[x]) for x in CATS) + " |" for k, n, c, _ in rows])
    print(table)
    if args.out:
        cmd = "python scripts/fuzz_report.py " + " ".join(argv if argv is not None else sys.argv[1:])
        text = f"# Fuzz report\n\n`{cmd}`\n\n{table}\n\n## Cases not ok or clean error\n\n| set | case | class | verdict | outcome | detail |\n|---|---:|---|---|---|---|\n"
        args.out.write_text(text + "\n".join(details) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
