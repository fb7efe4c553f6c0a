"""The paper's Table I on a split (default ``collected``): Centerline, Particle simulator and
Neural surrogate + differentiable renderer, driven by the recorded trajectories and compared
with the scans by every registered image metric (mIoU, clDice, PSNR; Enc where registered).

Writes one JSONL of result rows per model (protocol ``forward``, method = the model) to
``--out`` (default ``leaderboard/results``), so ``callibench leaderboard`` renders Table I;
prints the table, the surrogate's drops against its teacher and its ink IoU / clDice against
the particle simulator's; ``--summary`` also writes those numbers as JSON.

    .venv/bin/python scripts/table1_forward_models.py --data ROOT [--split collected]
        [--models centerline,particle,surrogate] [--checkpoint DIR] [--out leaderboard/results] [--limit N]
        [--shard i/n] [--workers N]

One surrogate line per committed checkpoint (``callibench.eval.table1.SURROGATE_CHECKPOINTS``):
``surrogate`` (``assets/surrogate/small``, the checkpoint CalliMaster was trained through),
``surrogate-small`` (``assets/surrogate/small-v2``, retrained on the v2 1,000-character root),
``surrogate-paper`` (the paper config, where trained). E.g. the ``surrogate-small`` line with its
pairs against the teacher: ``--models particle,surrogate-small``. ``--checkpoint`` replaces the
default folder of every surrogate line named in ``--models``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    """Run Table I; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: the built-in data root)")
    ap.add_argument("--split", default="collected")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="surrogate checkpoint folder of the surrogate line(s) in --models (default: each line's own "
                    "committed folder, callibench.eval.table1.SURROGATE_CHECKPOINTS)")
    ap.add_argument("--out", type=Path, default=REPO / "leaderboard/results", help="folder of the result rows")
    ap.add_argument("--models", default="centerline,particle,surrogate",
                    help="comma-separated forward models (centerline, particle, surrogate, surrogate-small, surrogate-paper)")
    ap.add_argument("--seed", type=int, default=0, help="particle simulator seed")
    ap.add_argument("--limit", type=int, default=None, help="first N samples of the split only")
    ap.add_argument("--shard", default="0/1", help="i/n: every n-th sample starting at i, into its own files "
                    "(merge them with `callibench merge-results`)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--workers", default="1", help="worker processes per model (default 1: this process); the "
                    "files equal a one-process run's except timings")
    ap.add_argument("--summary", type=Path, default=None, help="also write the means and drops as JSON here")
    args = ap.parse_args(argv)
    from callibench.eval.pool import check_workers
    from callibench.eval.results import parse_shard

    try:
        shard = parse_shard(args.shard)
        workers = check_workers(args.workers)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    import torch

    torch.set_num_threads(max(1, args.threads))
    from callibench.eval.splits import default_data_root
    from callibench.forward.stage1 import data_description
    from callibench.eval.fidelity import fidelity_summary
    from callibench.eval.table1 import make_models, run_table1
    from callibench.leaderboard import summarize, to_markdown
    from callibench.metrics import METRICS

    root = args.data if args.data is not None else default_data_root()
    try:
        models = make_models(args.checkpoint, seed=args.seed, names=[m.strip() for m in args.models.split(",") if m.strip()])
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if "enc" not in METRICS:
        print("note: no 'enc' metric is registered in callibench.metrics; Table I has no Enc column", file=sys.stderr)
    res = run_table1(root, models, args.out, split=args.split, seed=args.seed, limit=args.limit, shard=shard,
                     log=lambda s: print(s, file=sys.stderr, flush=True), workers=workers)
    rows = [r for rs in res["rows"].values() for r in rs]
    print(to_markdown(summarize(rows)))
    summ = fidelity_summary(res)
    files = {k: os.path.relpath(v, REPO) if Path(v).resolve().is_relative_to(REPO) else v for k, v in res["files"].items()}
    summ.update({"dataset": res["dataset"], "split": res["split"], "n": res["n"], "files": files,
                 "data": data_description(root), "pairs": res["pairs"],
                 "command": "scripts/table1_forward_models.py " + " ".join(a if not Path(a).is_absolute() else "PATH"
                                                                           for a in (argv if argv is not None else sys.argv[1:]))})
    if summ["miou_drop"] is not None:
        print(f"{summ['surrogate']} vs particle simulator, both against the scans: mIoU drop {summ['miou_drop']:+.4f}, "
              f"clDice drop {summ['cldice_drop']:+.4f} (paper: 0.0054 / 0.0095)")
    if summ["sur_vs_particle"] is not None:
        sp = summ["sur_vs_particle"]
        print(f"{summ['surrogate']} ink vs particle ink on the same trajectories: IoU {sp['iou']:.4f}, clDice {sp['cldice']:.4f} "
              f"(n={sp['n']})")
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summ, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
