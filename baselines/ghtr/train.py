"""Train the ``ghtr`` network on font characters (teacher forcing, the shared training loop).

    python -m callibench.baselines.ghtr.train --config small --run-dir RUNS [--out FILE] [--device cpu|cuda]

Data (:mod:`.data`): ``n_train_chars`` non-test characters of the stroke data, each rendered and
treated, its graph built and its medians mapped onto the graph in writing order; never a test
character (the pool is the stroke data minus every script test set) and never one of the
``n_held_chars`` held-out characters used by :mod:`.evaluate`. Loss per batch: cross-entropy of
the pointer over each graph's unvisited skeleton nodes + stop (targets: :func:`.labels.coverage_labels`,
every skeleton node once in writing order), L1 of the width (in units of 32 px, the width
feature's unit) weighted by ``lambda_width``, pen-up BCE weighted by ``lambda_penup``, and a
coverage term weighted by ``lambda_coverage``: the probability of choosing *stop* at a step times
the fraction of the skeleton mass (node widths) still unvisited then, averaged over the steps —
stopping early costs in proportion to the ink it would leave undrawn.
Training is :func:`callibench.training.fit` (seeded, resumable from ``RUN_DIR/<config>``,
progress, torchrun DDP). The final weights go to ``--out`` (default
``baselines/ghtr/weights/<config>.safetensors``) with the model and graph configs, the
data hash and the command in the file's metadata.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F
from callibench.training import add_runner_arguments, parse_runner_args

from .data import FontSample, build_samples, character_pools
from .graph import GraphConfig
from .model import GHTRNet, GraphBatch, ModelConfig, collate

GRAPH_FIELDS = ("x", "pos", "edge_index", "edge_type", "graph", "cand", "cand_mask", "cand_pos", "cand_kind", "cand_adj", "cand_width")
from .weights import save_weights

__all__ = ["load_settings", "VisitData", "make_loss", "main"]

HERE = Path(__file__).resolve().parent
SETTINGS = HERE / "config.json"


def load_settings(name: str, path: Path = SETTINGS) -> dict[str, Any]:
    """The named training config of ``config.json`` ({"model": ..., "train": ...}) plus its graph config."""
    allc = json.loads(path.read_text("utf-8"))
    if name not in allc["configs"]:
        raise ValueError(f"{path}: no config {name!r}; have {sorted(allc['configs'])}")
    return {**allc["configs"][name], "graph": allc["graph"]}


class VisitData:
    """Batches of samples for :func:`callibench.training.fit`: a GraphBatch plus the padded
    coverage targets (``FontSample.targets``).

    ``width_target``: "ink" (default) trains the width head on the local full width of the ink
    the network sees (the graph's ``2 dt - 1`` px at the node: what /m draws against); "median"
    on the font stroke's own width at the median (measured on the clean stroke masks, before the
    appearance treatment: on 16 held-out characters 2.5 px wider than the treated ink on average).
    """

    def __init__(self, samples: list[FontSample], width_target: str = "ink") -> None:
        if width_target not in ("ink", "median"):
            raise ValueError(f"width_target must be 'ink' or 'median', got {width_target!r}")
        self.samples = samples
        self.width_target = width_target

    def __len__(self) -> int:
        return len(self.samples)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, Any]:
        ss = [self.samples[int(i)] for i in indices]
        T = max(len(s.targets) for s in ss)
        B = len(ss)
        tgt = np.full((B, T), -1, np.int64)
        w = np.zeros((B, T), np.float32)
        pu = np.zeros((B, T), np.float32)
        for b, s in enumerate(ss):
            lab = s.targets
            n = len(lab)
            if len(np.unique(lab.nodes)) != n:
                raise ValueError(f"ghtr training sample {s.char!r}: its targets repeat a node, which the visited-node mask forbids")
            tgt[b, :n] = lab.nodes
            w[b, :n] = s.graph.width[lab.nodes] if self.width_target == "ink" else lab.widths
            pu[b, :n] = lab.penup
        gb = collate([s.graph for s in ss])
        # a plain dict of tensors, so the loop moves it to the device
        return {"graph": {f: getattr(gb, f) for f in GRAPH_FIELDS}, "tgt": torch.from_numpy(tgt), "width": torch.from_numpy(w), "penup": torch.from_numpy(pu)}


def make_loss(lambda_width: float, lambda_penup: float, width_scale_px: float = 32.0, lambda_coverage: float = 1.0):
    """loss(model, batch) -> {"loss", "ce", "width", "penup", "coverage"} (means over valid steps)."""

    def loss(model: torch.nn.Module, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        tgt = batch["tgt"]
        out = model(GraphBatch(**batch["graph"]), tgt, batch["width"], batch["penup"])
        B, T = tgt.shape
        valid = tgt >= 0
        n = valid.sum(1)
        C1 = out["logits"].shape[-1]
        full = torch.full((B, T + 1), -1, dtype=torch.long, device=tgt.device)
        full[:, :T] = torch.where(valid, tgt, torch.full_like(tgt, -1))
        full[torch.arange(B), n] = C1 - 1  # stop after the last step
        ce = F.cross_entropy(out["logits"].reshape(-1, C1), full.reshape(-1), ignore_index=-1)
        vm = valid.float()
        wl = ((out["width"] - batch["width"]).abs() / width_scale_px * vm).sum() / vm.sum()
        pl = (F.binary_cross_entropy_with_logits(out["penup"], batch["penup"], reduction="none") * vm).sum() / vm.sum()
        p_stop = torch.softmax(out["logits"][:, :T], dim=-1)[..., -1]  # (B, T): stop chosen before a target node
        cov = (p_stop * out["unvisited"][:, :T] * vm).sum() / vm.sum()
        return {"loss": ce + lambda_width * wl + lambda_penup * pl + lambda_coverage * cov, "ce": ce, "width": wl,
                "penup": pl, "coverage": cov}

    return loss


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.ghtr.train", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small")
    ap.add_argument("--out", default=None, help="weights file (default baselines/ghtr/weights/<config>.safetensors)")
    add_runner_arguments(ap, run_dir_help="resumable training state and the sample cache (not committed)")
    args = parse_runner_args(ap, argv)
    command = args.command
    conf = load_settings(args.config)
    mc, tc, gc = ModelConfig.from_dict(conf["model"]), conf["train"], GraphConfig.from_dict(conf["graph"])
    from callibench.training import line_logger

    log = line_logger(args.log)

    from callibench.training import LoopConfig, code_version, fit

    run = Path(args.run_dir)
    train_chars, held = character_pools(int(tc["n_train_chars"]), int(tc["n_held_chars"]), seed=int(tc["pool_seed"]))
    t0 = time.time()
    samples, skipped = build_samples(train_chars, seed=args.seed, gcfg=gc,
                                     cache=run / f"cache_train_{len(train_chars)}.pkl", log=log)
    log(f"data: {len(samples)} characters ({dict(skipped)} skipped) in {time.time() - t0:.0f} s; "
        f"mean steps {np.mean([len(s.targets) for s in samples]):.0f}")
    import hashlib

    data_hash = hashlib.sha256(("".join(train_chars) + repr(sorted(conf.items()))).encode()).hexdigest()[:16]
    torch.manual_seed(args.seed)
    model = GHTRNet(mc)
    loop = LoopConfig(epochs=int(tc["epochs"]), batch_size=int(tc["batch_size"]), lr=float(tc["lr"]),
                      weight_decay=float(tc.get("weight_decay", 0.0)), seed=args.seed, device=args.device,
                      checkpoint_every=int(tc.get("checkpoint_every", 100)), max_steps=args.max_steps,
                      progress=not args.quiet)
    res = fit(model, make_loss(float(tc["lambda_width"]), float(tc["lambda_penup"]), mc.width_scale_px,
                               float(tc.get("lambda_coverage", 1.0))),
              VisitData(samples, tc.get("width_target", "ink")), loop, run / mc.name, run_info={"model": mc.to_dict(), "graph": conf["graph"], "train": tc},
              data_hash=data_hash, command=command, log=log, log_every=1)
    if res.finished:
        out = Path(args.out) if args.out else HERE / "weights" / f"{mc.name}.safetensors"
        info = {"data": {"dataset": "hanzi-writer-data characters (non-test), appearance-treated", "n_chars": len(samples),
                         "chars_hash": data_hash, "pool_seed": tc["pool_seed"], "n_held_chars": tc["n_held_chars"]},
                "train": tc, "command": command, "code_version": code_version(), "steps": res.step,
                "seconds": round(time.time() - t0, 1), "last_rows": res.rows[-2:]}
        save_weights(out, res.model, gc, info)
        log(f"weights -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
