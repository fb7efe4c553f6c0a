#!/usr/bin/env python3
"""Cost of one S_psi training step (Stage I's eq. 4 loss, forward + backward + AdamW) per
config, on this machine's CPU, as a ratio to the small config measured in the same run.

Usage: python benchmarks/surrogate_step.py [--batch 8] [--frames 1536] [--repeat 2] [--threads 1]
    [--configs small,paper]

Input: a batch of random-walk tip paths (mm) with unit quaternions and random packed teacher
states (B, T, 68), half the frames in contact; the step's cost does not depend on the values.
Prints seconds per step (best of --repeat after one warm-up) per config at the same batch and
length, the ratio to small, and parameter counts. With the steps a training run takes
(epochs x sequences / batch) this is what training a config here would cost.
"""
from __future__ import annotations

import argparse
import json

import torch

from callibench.contact import STATE_DIM
from callibench.forward.surrogate import CONFIGS, ContactSurrogate, surrogate_loss

from _timing import best_seconds


def make_batch(batch: int, frames: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """(pos (B, T, 3) mm, quat (B, T, 4), states (B, T, 68), mask (B, T)) of random teacher-shaped data."""
    g = torch.Generator().manual_seed(seed)
    pos = 40.0 + torch.cumsum(0.3 * torch.randn(batch, frames, 3, generator=g), dim=1)
    quat = torch.nn.functional.normalize(torch.randn(batch, frames, 4, generator=g), dim=-1)
    states = torch.rand(batch, frames, STATE_DIM, generator=g)
    states[..., 0] = (states[..., 0] > 0.5).float()
    return pos, quat, states, torch.ones(batch, frames, dtype=torch.bool)


def step_seconds(name: str, batch: tuple[torch.Tensor, ...], repeat: int) -> float:
    """Best wall seconds of one forward + backward + AdamW step of config ``name`` on ``batch``."""
    torch.manual_seed(0)
    model = ContactSurrogate(CONFIGS[name])
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    pos, quat, states, mask = batch

    def step() -> None:
        loss = surrogate_loss(model(pos, quat), states, mask)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    return best_seconds(step, repeat, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--frames", type=int, default=1536, help="frames per sequence (v2 characters: up to ~1,530 at 120 Hz)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--configs", default="small,paper")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    batch = make_batch(args.batch, args.frames)
    res: dict[str, object] = {"batch": args.batch, "frames": args.frames, "threads": args.threads}
    names = [n.strip() for n in args.configs.split(",") if n.strip()]
    for name in names:
        s = step_seconds(name, batch, args.repeat)
        n_par = sum(p.numel() for p in ContactSurrogate(CONFIGS[name]).parameters())
        res[name] = {"s_per_step": s, "parameters": n_par}
        print(f"{name}: {s:.3f} s per step ({n_par} parameters)", flush=True)
    if "small" in res:
        for name in names:
            if name != "small":
                res[f"{name}_over_small"] = res[name]["s_per_step"] / res["small"]["s_per_step"]  # type: ignore[index]
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
