#!/usr/bin/env python3
"""Cost of one f_theta training step (Stage IV's L_sup, forward + backward + AdamW) per config,
on this machine's CPU, as a ratio to the small config measured in the same run.

Usage: python benchmarks/callimaster_step.py [--batch 4] [--repeat 3] [--threads 1]

Prints seconds per step (best of --repeat after one warm-up) for the `small` and `paper` configs of
baselines/callimaster/config.json at the same batch, their ratio, and parameter counts. With the
steps each config's stages take (config.json: epochs x images / batch), this is what training
the paper config on a CPU would cost; on a GPU it is far less (not measured here: no GPU lent).
"""
from __future__ import annotations

import argparse
import json

import torch

from callibench.baselines.callimaster.character import CharacterPredictor, CharConfig, count_parameters
from callibench.baselines.callimaster.train_char import load_char_settings

from _timing import best_seconds


def step_seconds(cfg: CharConfig, batch: int, repeat: int) -> float:
    """Best wall seconds of one forward + backward + optimiser step on random input (B, C, P, P)."""
    torch.manual_seed(0)
    model = CharacterPredictor(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    x = torch.rand(batch, cfg.in_channels, cfg.image_px, cfg.image_px)

    def step() -> None:
        out = model(x)
        loss = out["u"].square().mean() + out["contact_logit"].square().mean() + out["phase_logit"].square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    return best_seconds(step, repeat, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    res = {}
    for name in ("small", "paper"):
        st = load_char_settings(name)
        cfg = CharConfig.from_dict(st["model"])
        s = step_seconds(cfg, args.batch, args.repeat)
        res[name] = {"s_per_step": s, "s_per_sample": s / args.batch, "parameters": count_parameters(CharacterPredictor(cfg))}
    res["paper_over_small"] = res["paper"]["s_per_sample"] / res["small"]["s_per_sample"]
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
