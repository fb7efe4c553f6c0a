"""The /m -> /s drop of a centerline method: macro clDice and PSNR over the test sets, paired.

    python -m callibench.baselines.callirewrite.drop [--results DIR] [--method callirewrite]
        [--set SPLIT=DATASET ...] [--n-boot 10000] [--seed 0] [--json FILE]

For every set (default: CalliTraj-synth v2 ``collected`` and the four script sets) the rows of
``<method>__<dataset>__<split>__m.jsonl``, ``...__s__sim.jsonl`` and ``...__s__callirewrite.jsonl``
are paired by sample id. The macro figure of an arm is the mean over the sets of the per-set
means (each set weighs the same, as in the paper's Table II macro average), over the samples
that have a finite value in both arms of a pair. Its interval is a paired percentile bootstrap:
each resample draws, within every set independently, that set's paired samples with
replacement (``numpy.random.default_rng(seed)``), and the macro difference /s - /m is the mean
over sets of the resampled per-set mean differences. Sets whose files are missing are listed,
never silently dropped; failed rows and unpaired samples are counted per set.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from callibench.atomic import atomic_write_text
from callibench.eval.results import is_finite_number, read_rows, result_filename

__all__ = ["ARMS", "DEFAULT_SETS", "SetRows", "macro_pair", "load_sets", "main"]

#: (label, protocol, calibration) of the three arms.
ARMS: tuple[tuple[str, str, str | None], ...] = (("m", "m", None), ("s_sim", "s", "sim"),
                                                 ("s_callirewrite", "s", "callirewrite"))
DEFAULT_SETS: tuple[tuple[str, str], ...] = (("collected", "callitraj-synth-n1000-seed0-v2.0"), ("regular", "fonts"),
                                             ("running", "fonts"), ("cursive", "fonts"), ("clerical", "fonts"))
METRICS = ("cldice", "psnr")


@dataclass
class SetRows:
    """One test set's rows per arm: ``rows[arm]`` is ``{sample_id: row}`` (absent arm: no file)."""

    split: str
    dataset: str
    rows: dict[str, dict[str, dict]]
    files: dict[str, str]


def _index(rows: Sequence[dict], where: str) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for r in rows:
        sid = r.get("sample_id")
        if sid in out:
            raise ValueError(f"{where}: sample {sid!r} appears twice (merge shards with `callibench merge-results` first)")
        out[sid] = r
    return out


def load_sets(results: Path, method: str, sets: Sequence[tuple[str, str]]) -> list[SetRows]:
    """Read every arm's result file of every set from ``results`` (missing files are left out)."""
    out = []
    for split, dataset in sets:
        rows, files = {}, {}
        for arm, protocol, cal in ARMS:
            f = results / result_filename(method, dataset, split, protocol, cal)
            if f.exists():
                rows[arm] = _index(read_rows(f), str(f))
                files[arm] = str(f)
        out.append(SetRows(split, dataset, rows, files))
    return out


def _pairs(s: SetRows, a: str, b: str, metric: str) -> tuple[np.ndarray, np.ndarray, dict]:
    ra, rb = s.rows[a], s.rows[b]
    common = sorted(set(ra) & set(rb))
    va = [(ra[i].get("metrics") or {}).get(metric) for i in common]
    vb = [(rb[i].get("metrics") or {}).get(metric) for i in common]
    ok = [k for k in range(len(common)) if is_finite_number(va[k]) and is_finite_number(vb[k])]
    counts = {"n_a": len(ra), "n_b": len(rb), "paired": len(ok), "unpaired": len(set(ra) ^ set(rb)),
              "failed_a": sum(bool(r.get("failure")) for r in ra.values()),
              "failed_b": sum(bool(r.get("failure")) for r in rb.values()),
              "no_value": len(common) - len(ok)}
    return np.array([va[k] for k in ok], float), np.array([vb[k] for k in ok], float), counts


def macro_pair(per_set: Sequence[tuple[np.ndarray, np.ndarray]], *, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Macro means of arm A and B over sets, and B - A with a paired within-set bootstrap.

    ``per_set``: one (a, b) pair of equal-length 1-D arrays per set (the same samples in the
    same order). Returns {"macro_a", "macro_b", "diff", "ci95": [lo, hi], "ci95_a", "ci95_b"}.
    Raises ValueError for no sets, an empty set or arrays of unequal length.
    """
    if not per_set:
        raise ValueError("macro_pair needs at least one set")
    for k, (a, b) in enumerate(per_set):
        if len(a) == 0 or len(a) != len(b):
            raise ValueError(f"set {k}: needs equal, non-zero numbers of paired values (got {len(a)} and {len(b)})")
    rng = np.random.default_rng(seed)
    boot_a = np.zeros(n_boot)
    boot_b = np.zeros(n_boot)
    for a, b in per_set:
        idx = rng.integers(0, len(a), size=(n_boot, len(a)))
        boot_a += a[idx].mean(axis=1)
        boot_b += b[idx].mean(axis=1)
    boot_a /= len(per_set)
    boot_b /= len(per_set)
    macro_a = float(np.mean([a.mean() for a, _ in per_set]))
    macro_b = float(np.mean([b.mean() for _, b in per_set]))

    def ci(v: np.ndarray) -> list[float]:
        return [float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))]

    return {"macro_a": macro_a, "macro_b": macro_b, "diff": macro_b - macro_a, "ci95": ci(boot_b - boot_a),
            "ci95_a": ci(boot_a), "ci95_b": ci(boot_b)}


def drop_report(sets: Sequence[SetRows], *, n_boot: int = 10_000, seed: int = 0) -> dict:
    """/s - /m per metric and /s calibration, macro over the sets that have both arms."""
    report: dict = {"sets": {s.split: {"dataset": s.dataset, "files": s.files} for s in sets}, "drops": {}}
    for arm in ("s_sim", "s_callirewrite"):
        have = [s for s in sets if "m" in s.rows and arm in s.rows]
        missing = [s.split for s in sets if s not in have]
        for metric in METRICS:
            pairs, per = [], {}
            for s in have:
                a, b, counts = _pairs(s, "m", arm, metric)
                if len(a):
                    pairs.append((a, b))
                    per[s.split] = {**counts, "mean_m": float(a.mean()), f"mean_{arm}": float(b.mean()),
                                    "diff": float((b - a).mean())}
                else:
                    missing.append(s.split)
            entry: dict = {"sets": list(per), "missing": missing, "per_set": per}
            if pairs:
                entry.update(macro_pair(pairs, n_boot=n_boot, seed=seed))
            report["drops"][f"{metric}:{arm}"] = entry
    report["n_boot"], report["seed"] = n_boot, seed
    return report


def _markdown(rep: dict) -> str:
    lines = ["| metric | /s calibration | sets | macro /m | macro /s | /s - /m [95% CI] |", "|---|---|---|---:|---:|---|"]
    for key, e in rep["drops"].items():
        metric, arm = key.split(":")
        if "diff" not in e:
            lines.append(f"| {metric} | {arm[2:]} | none ({', '.join(e['missing'])} missing) | | | |")
            continue
        sets = ", ".join(f"{k} ({v['paired']})" for k, v in e["per_set"].items())
        if e["missing"]:
            sets += f"; missing: {', '.join(e['missing'])}"
        lines.append(f"| {metric} | {arm[2:]} | {sets} | {e['macro_a']:.4f} | {e['macro_b']:.4f} | "
                     f"{e['diff']:+.4f} [{e['ci95'][0]:+.4f}, {e['ci95'][1]:+.4f}] |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("leaderboard/results"))
    ap.add_argument("--method", default="callirewrite")
    ap.add_argument("--set", action="append", default=None, metavar="SPLIT=DATASET",
                    help="a test set (repeatable; default: collected on the v2 root and the four script sets)")
    ap.add_argument("--n-boot", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the report as JSON")
    a = ap.parse_args(argv)
    sets = DEFAULT_SETS
    if a.set:
        bad = [s for s in a.set if "=" not in s]
        if bad:
            ap.error(f"--set {bad[0]!r}: expected SPLIT=DATASET, e.g. regular=fonts")
        sets = tuple(tuple(s.split("=", 1)) for s in a.set)  # type: ignore[assignment]
    if not a.results.is_dir():
        ap.error(f"--results {a.results}: not a folder of result files")
    rep = drop_report(load_sets(a.results, a.method, sets), n_boot=a.n_boot, seed=a.seed)
    if a.json:
        atomic_write_text(a.json, json.dumps(rep, indent=1) + "\n")
    sys.stdout.write(_markdown(rep))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
