"""The CalliTraj-synth v2 world-gap table: oracle under /s against the scans on `collected`,
one root per ``--world-gap`` setting (docs/synth.md, "The world gap").

Usage::

    nice .venv/bin/python scripts/synth_world_gap.py --n 200 --work /tmp/worldgap --workers 2
    nice .venv/bin/python scripts/synth_world_gap.py --work /tmp/worldgap --table-only

Steps (each resumable):

1. ``all`` and ``brush``: whole roots (``callibench data synth --n N --world-gap ...``; the
   footprint brush is cheap).
2. ``none`` and ``ink`` (particle brush, slow): only the ``collected`` samples, then the
   ``all`` root's ``index.csv`` and ``splits.json``. Sample i depends only on (seed, i) and the
   splits only on ids and writers, so these are the logs a whole root would hold.
3. ``measurement``: the ``none`` logs re-recorded with each sheet's measurement draws (same
   brush, plan, ink, scan: exactly what ``synth_log`` does after the world has written).
4. ``callibench evaluate --method oracle --protocol s --split collected`` on each root.
5. The Markdown table: mean and 95 % bootstrap interval per setting, and each setting minus
   ``none`` on the same samples (paired bootstrap).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

SETTINGS = ("none", "brush", "ink", "measurement", "all")
METRICS = (("iou", "mIoU", 3), ("cldice", "clDice", 3), ("psnr", "PSNR dB", 2), ("enc", "Enc", 3), ("boundary_f", "boundary-F", 3))


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "callibench.cli", *args], check=True)


def collected_only(gap: str, n: int, seed: int, ref: Path, out: Path, workers: int) -> None:
    """Build only the collected samples of setting ``gap`` into ``out`` (tables from ``ref``)."""
    from callibench.data.synth import SampleSpec, SynthConfig, build_dataset

    ids = set(json.loads((ref / "splits.json").read_text())["splits"]["collected"])
    specs = []
    for r in csv.DictReader(open(ref / "index.csv", encoding="utf-8")):
        if r["sample_id"] in ids:
            cal, idx, cp = r["sample_id"].rsplit("-", 2)
            specs.append(SampleSpec(int(idx), cal, chr(int(cp, 16))))
            assert specs[-1].sample_id == r["sample_id"]
    build_dataset(out, n, SynthConfig(seed=seed, world_gap=gap), workers=workers, specs=specs, progress=False)
    for f in ("index.csv", "splits.json"):
        shutil.copy(ref / f, out / f)


def derive_measurement(none_root: Path, out: Path) -> None:
    """The ``measurement`` setting's logs from the ``none`` ones (no simulation repeated)."""
    import numpy as np

    from callibench.data.mcap_io import read_sample
    from callibench.data.synth import read_true_trajectory
    from callibench.data.synth.truth import write_v2_log
    from callibench.data.synth.world.measure import draw_measurement_params, record

    for p in sorted((none_root / "logs").glob("*/*.mcap")):
        s = read_sample(p)
        true = read_true_trajectory(p)
        true.contact = s.trajectory.contact  # exact measurement: recorded contact = true contact
        e = s.meta.extra
        seed, idx = int(e["seed"]), int(e["sample_index"])
        m = draw_measurement_params(np.random.default_rng([seed, idx, 0x59]), s.meta.canvas.size_mm)
        rec = record(true, m, np.random.default_rng([seed, idx, 0x5A]))
        e["world_gap"] = "measurement"
        e["measurement"] = m.to_dict()
        e["stats"]["recorded_true_mm"] = round(float(np.mean(np.linalg.norm(rec.pos - true.pos, axis=1))), 5)
        s.trajectory = rec
        dst = out / p.relative_to(none_root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        write_v2_log(dst, s, true)
    for f in ("index.csv", "splits.json"):
        shutil.copy(none_root / f, out / f)


def _rows(path: Path) -> dict[str, dict]:
    if not path.exists():
        return {}
    rows = (json.loads(line) for line in path.read_text().splitlines() if line.strip())
    return {r["sample_id"]: r for r in rows if not r.get("failure")}


def table(work: Path) -> str:
    """The two Markdown tables from ``work/oracle-s-<setting>.jsonl``."""
    from callibench.compare import paired_bootstrap_ci
    from callibench.leaderboard import bootstrap_ci

    res = {g: _rows(work / f"oracle-s-{g}.jsonl") for g in SETTINGS}
    lines = ["| world gap | n | " + " | ".join(m[1] for m in METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
    for g in SETTINGS:
        if not res[g]:
            continue
        cells = []
        for k, _, d in METRICS:
            m, lo, hi = bootstrap_ci([r["metrics"][k] for r in res[g].values()])
            cells.append(f"{m:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]")
        lines.append(f"| `{g}` | {len(res[g])} | " + " | ".join(cells) + " |")
    if res["none"]:
        lines += ["", "| setting − none | pairs | " + " | ".join("Δ " + m[1] for m in METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
        for g in SETTINGS[1:]:
            ids = sorted(set(res["none"]) & set(res[g]))
            if not ids:
                continue
            cells = []
            for k, _, d in METRICS:
                m, lo, hi = paired_bootstrap_ci([res[g][i]["metrics"][k] for i in ids], [res["none"][i]["metrics"][k] for i in ids])
                cells.append(f"{m:+.{d}f} [{lo:+.{d}f}, {hi:+.{d}f}]")
            lines.append(f"| `{g}` | {len(ids)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="characters per root (collected = min(100, n/10))")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, required=True, help="folder for the roots and result files")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--table-only", action="store_true", help="only print the table from existing result files")
    args = ap.parse_args(argv)
    w = args.work
    if not args.table_only:
        for g in ("all", "brush"):
            _cli("data", "synth", "--n", str(args.n), "--out", str(w / g), "--seed", str(args.seed), "--workers",
                 str(args.workers), "--world-gap", g, "--no-progress")
        for g in ("none", "ink"):
            collected_only(g, args.n, args.seed, w / "all", w / g, args.workers)
        derive_measurement(w / "none", w / "measurement")
        for g in SETTINGS:
            _cli("evaluate", "--method", "oracle", "--protocol", "s", "--split", "collected", "--data", str(w / g),
                 "--out", str(w / f"oracle-s-{g}.jsonl"), "--quiet")
    print(table(w))
    return 0


if __name__ == "__main__":
    sys.exit(main())
