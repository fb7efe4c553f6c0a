#!/usr/bin/env python3
"""Surrogate checkpoints against their teacher on held-out trajectories, in one run.

    .venv/bin/python scripts/surrogate_heldout.py --data ROOT [--split val] [--limit N]
        [--checkpoints callibench/assets/surrogate/small,callibench/assets/surrogate/small-v2]
        [--cache-dir DIR] [--json OUT]

For every trajectory of ``--split`` (resampled to the surrogate's rate, 120 Hz), the particle
simulator with the default brush and seed 0 gives the teacher's contact states and ink, once;
each checkpoint is scored against them:

* its own training objective: eq. (4) (BCE + Smooth L1 of F, mu, sigma on contact frames) and
  the per-frame contact accuracy over the teacher sequences of the split (the loop's
  validation metric, :func:`callibench.forward.stage1._evaluate`);
* its ink (S_psi + soft renderer) against the teacher's ink: IoU and clDice (threshold 0.5),
  per sample, with the mean's bootstrap 95% interval, and the paired difference of each later
  checkpoint minus the first.

The split must be held out from every checkpoint's training (the script refuses a checkpoint
whose recorded data hash is that of ``--split``). Synthetic data are labelled by the dataset
description printed with the report.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--checkpoints", default="callibench/assets/surrogate/small,callibench/assets/surrogate/small-v2")
    ap.add_argument("--limit", type=int, default=None, help="first N samples of the split only")
    ap.add_argument("--cache-dir", type=Path, default=None, help="teacher-state cache (default ROOT/cache/surrogate)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from callibench.atomic import atomic_write_text
    from callibench.data.dataset import CalliTrajDataset
    from callibench.forward.fidelity import surrogate_ink
    from callibench.forward.stage1 import _evaluate, build_teacher_data, data_description, data_hash, simulator_version
    from callibench.forward.surrogate import load_checkpoint
    from callibench.metrics.image import cldice, iou
    from callibench.sim import BrushParams, simulate
    from callibench.stats import bootstrap_ci, paired_differences

    paths = [Path(p.strip()) for p in args.checkpoints.split(",") if p.strip()]
    held = data_hash(args.data, args.split)
    models = {}
    for p in paths:
        m, cfg = load_checkpoint(p)
        if cfg.get("data_hash") == held:
            print(f"error: {p} was trained on the {args.split} split of this root; it is not held out", file=sys.stderr)
            return 2
        models[str(p)] = (m, cfg)
    rates = {float(m.config.rate_hz) for m, _ in models.values()}
    if len(rates) != 1:
        print(f"error: the checkpoints work at different rates {sorted(rates)}", file=sys.stderr)
        return 2
    rate = rates.pop()
    t0 = time.perf_counter()
    teacher = build_teacher_data(args.data, args.split, rate_hz=rate, n_aug=0, seed=0, cache_dir=args.cache_dir,
                                 log=lambda s: print(s, file=sys.stderr, flush=True))
    if args.limit is not None:
        from dataclasses import replace

        k = args.limit
        teacher = replace(teacher, pos=teacher.pos[:k], quat=teacher.quat[:k], states=teacher.states[:k],
                          lengths=teacher.lengths[:k], source=teacher.source[:k])
    report: dict = {"data": data_description(args.data), "split": args.split, "rate_hz": rate,
                    "simulator_version": simulator_version(), "checkpoints": {}}
    for name, (m, cfg) in models.items():
        report["checkpoints"][name] = {"objective": _evaluate(m, teacher), "trained_on": cfg.get("data"),
                                       "data_hash": cfg.get("data_hash"), "simulator_version": cfg.get("simulator_version")}
    params = BrushParams()
    per: dict[str, dict[str, list[float]]] = {n: {"iou": [], "cldice": []} for n in models}
    ids = []
    ds = CalliTrajDataset(args.data, args.split)
    for k, s in enumerate(ds):
        if args.limit is not None and k >= args.limit:
            break
        tr = s.trajectory.resample_time(rate)
        sim = simulate(tr, params, s.meta.canvas, 0)
        ids.append(s.meta.sample_id)
        for name, (m, _) in models.items():
            ink = surrogate_ink(m, tr.pos, tr.quat, s.meta.canvas)
            per[name]["iou"].append(iou(ink, sim.ink))
            per[name]["cldice"].append(cldice(ink, sim.ink))
        if (k + 1) % 10 == 0:
            print(f"[{k + 1}/{len(ds)}] {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    first = str(paths[0])
    for name in models:
        ink = {}
        for metric in ("iou", "cldice"):
            mean, lo, hi = bootstrap_ci(per[name][metric])
            ink[metric] = {"mean": mean, "ci95": [lo, hi]}
            if name != first:
                ink[metric]["minus_first"] = paired_differences(per[first][metric], per[name][metric])
        report["checkpoints"][name]["ink_vs_teacher"] = ink
        report["checkpoints"][name]["per_sample"] = {"sample_id": ids, **per[name]}
    report["n"] = len(ids)
    report["wall_s"] = time.perf_counter() - t0
    for name, r in report["checkpoints"].items():
        o, ink = r["objective"], r["ink_vs_teacher"]
        line = (f"{name}: eq.4 loss {o['loss']:.4f} (bce {o['bce']:.4f}, F {o['F']:.4f}, mu {o['mu']:.4f}, "
                f"sigma {o['sigma']:.4f}), contact acc {o['contact_acc']:.4f}; ink vs teacher IoU "
                f"{ink['iou']['mean']:.4f} [{ink['iou']['ci95'][0]:.4f}, {ink['iou']['ci95'][1]:.4f}], clDice "
                f"{ink['cldice']['mean']:.4f} [{ink['cldice']['ci95'][0]:.4f}, {ink['cldice']['ci95'][1]:.4f}]")
        for metric in ("iou", "cldice"):
            d = ink[metric].get("minus_first")
            if d:
                line += (f"; {metric} minus {Path(first).name}: {d['mean_diff']:+.4f} [{d['ci95'][0]:+.4f}, "
                         f"{d['ci95'][1]:+.4f}] ({d['wins']}/{d['ties']}/{d['losses']})")
        print(line)
    print(f"{report['n']} {args.split} trajectories of {report['data'].get('dataset')} ({report['data'].get('generator')}, "
          f"synthetic), {report['wall_s']:.0f} s")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(report, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
