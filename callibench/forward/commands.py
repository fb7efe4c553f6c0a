"""``callibench train surrogate`` (Stage I), registered by cli.py.

Top-level imports stay light: torch and the simulator load inside the command.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["register", "cmd_train_surrogate"]


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add ``train surrogate`` to the ``train`` group."""
    p = groups["train"].add_parser(
        "surrogate",
        help="Stage I: simulate the train split with the particle brush, cache the contact states, train S_psi",
        description="Stage I: drive the particle simulator with the train-split trajectories (resampled to the "
        "surrogate's rate, plus seeded variants), cache the contact states under ROOT/cache/surrogate/, train the "
        "neural contact surrogate with eq. (4), save model.safetensors + config.json (config, normalisation, data "
        "hash, brush parameters) + train_log.jsonl, and report its ink fidelity on the collected split.",
    )
    p.add_argument("--data", type=Path, default=None,
                   help="dataset root (default: the built-in synthetic demo root, written to OUT/demo-data)")
    p.add_argument("--config", choices=["small", "paper"], default="small", help="model size (default small: CPU)")
    p.add_argument("--out", type=Path, default=Path("runs/surrogate"), help="checkpoint folder (default runs/surrogate)")
    p.add_argument("--epochs", type=int, default=150)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--augment", type=int, default=12, help="simulated variants per train trajectory besides itself")
    p.add_argument("--rate", type=float, default=120.0, help="surrogate frame rate, Hz")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="teacher-state cache folder (default ROOT/cache/surrogate); sequences are cached one file each")
    p.add_argument("--init", type=Path, default=None,
                   help="continue from this checkpoint folder (its config and normalisation; --config is then ignored)")
    p.add_argument("--data-note", default="", help="a note on the data recorded in the checkpoint (e.g. how the root was made)")
    p.add_argument("--val-split", default="val", help="split whose teacher loss is logged every 10 epochs ('' to skip)")
    p.add_argument("--eval-split", default="collected", help="split for the ink fidelity report ('' to skip)")
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="training device (default cpu)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many optimiser steps (a later run on the same --out resumes)")
    p.add_argument("--checkpoint-every", type=int, default=200, help="steps between resumable checkpoints OUT/last.safetensors")
    p.add_argument("--fresh", action="store_true",
                   help="start over even if OUT/last.safetensors exists (default: resume from it; a checkpoint written "
                   "under other settings is refused, naming the differing fields)")
    p.add_argument("--quiet", "--no-progress", dest="no_progress", action="store_true",
                   help="no progress bar (--no-progress is an alias)")
    p.set_defaults(func=cmd_train_surrogate)


def _command_line(args: argparse.Namespace) -> str:
    """The reproducing command, the dataset root written as ROOT (its path is machine-local;
    the checkpoint's ``data`` field says what the root holds)."""
    parts = ["callibench train surrogate"]
    if args.data is not None:
        parts.append("--data ROOT")
    parts += [f"--config {args.config}", f"--out {args.out}", f"--epochs {args.epochs}", f"--batch-size {args.batch_size}",
              f"--lr {args.lr:g}", f"--augment {args.augment}", f"--rate {args.rate:g}", f"--seed {args.seed}"]
    if args.val_split != "val":
        parts.append(f"--val-split '{args.val_split}'")
    if args.eval_split != "collected":
        parts.append(f"--eval-split '{args.eval_split}'")
    if args.init is not None:
        parts.append(f"--init {args.init}")
    if args.data_note:
        parts.append("--data-note NOTE")
    if args.device != "cpu":
        parts.append(f"--device {args.device}")
    return " ".join(parts)


def cmd_train_surrogate(args: argparse.Namespace) -> int:
    """Run Stage I; returns 0."""
    import dataclasses

    import torch

    from ..data.demo import write_demo_root
    from .fidelity import fidelity_report
    from .stage1 import TrainSettings, build_teacher_data, data_description, save_trained, train_surrogate
    from .surrogate import CONFIGS

    torch.set_num_threads(max(1, args.threads))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    root = args.data
    if root is None:
        root = out / "demo-data"
        if not (root / "splits.json").is_file():
            write_demo_root(root)
        print(f"no --data: using the synthetic demo root at {root}")
    log_lines: list[str] = []

    def log(msg: str) -> None:
        print(msg, flush=True)
        log_lines.append(msg)

    config = dataclasses.replace(CONFIGS[args.config], rate_hz=float(args.rate))
    data = build_teacher_data(root, "train", rate_hz=config.rate_hz, n_aug=args.augment, seed=args.seed,
                              cache_dir=args.cache_dir, log=log)
    val = None
    if args.val_split:
        try:
            from ..data.dataset import CalliTrajDataset

            if len(CalliTrajDataset(root, args.val_split)) > 0:
                val = build_teacher_data(root, args.val_split, rate_hz=config.rate_hz, n_aug=0, seed=args.seed,
                                         cache_dir=args.cache_dir, log=log)
        except ValueError:
            val = None
    settings = TrainSettings(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed, device=args.device,
                             checkpoint_every=args.checkpoint_every, max_steps=args.max_steps)
    log(f"training S_psi config={config.name} d_model={config.d_model} blocks={config.n_blocks} on "
        f"{len(data.pos)} sequences ({int(data.mask.sum())} frames, {int((data.states[..., 0] > 0.5).sum())} in contact)")
    init = init_info = None
    if args.init is not None:
        from .surrogate import load_checkpoint

        init, init_cfg = load_checkpoint(args.init)
        config = init.config
        init_info = {"command": init_cfg.get("command"), "train": init_cfg.get("train"),
                     "data_hash": init_cfg.get("data_hash"), "simulator_version": init_cfg.get("simulator_version")}
        log(f"continuing from {args.init} (trained by: {init_info['command']})")
    model, rows = train_surrogate(data, config, settings, val=val, init=init, log=log, out=out, resume=not args.fresh,
                                  command=_command_line(args), progress=not args.no_progress)
    done = rows[-1]["epoch"] if rows else 0
    if done < settings.epochs:
        print(f"stopped at epoch {done}/{settings.epochs} (--max-steps {args.max_steps}); run the same command again to "
              f"continue from {out}/last.safetensors")
        return 0
    from ..training import dist_env

    if dist_env()[0] != 0:  # under torchrun only rank 0 reports and saves
        return 0
    model = model.cpu()
    desc = data_description(root)
    if args.data_note:
        desc["note"] = args.data_note
    extra: dict[str, Any] = {"data": desc, "command": _command_line(args)}
    if init_info is not None:
        extra["init"] = init_info
    if args.eval_split:
        rep = fidelity_report(model, str(root), args.eval_split, seed=args.seed)
        summary = {k: rep[k] for k in ("split", "n", "mean") if k in rep}
        summary.update({k: rep[k] for k in ("miou_drop", "cldice_drop") if k in rep})
        log("fidelity " + json.dumps(summary, sort_keys=True))
        extra["fidelity"] = summary
        (out / "fidelity.json").write_text(json.dumps(rep, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    save_trained(out, model, data, settings, rows, extra)
    with open(out / "train_log.jsonl", "w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    (out / "train_log.txt").write_text("\n".join(log_lines) + "\n", encoding="utf-8")
    print(f"saved checkpoint to {out}/ (model.safetensors, config.json, train_log.jsonl)")
    return 0
