"""Train CalliRewrite's refinement policy: stable-baselines3 SAC on the droplet environment.

    python -m callibench.baselines.callirewrite.train --steps 200000 --max-minutes 40 \
        --chars 300 --held-out 60 --seed 0 --log /tmp/callirewrite_train.log

Episodes are font strokes (hanzi-writer-data) of characters drawn, seeded, from the stroke data
minus every script test set's characters (``fontdata.test_characters()``), on a 128 px canvas
(normalised units make the policy independent of the resolution). The first ``--held-out``
characters of the same seeded draw are kept out of training for ``evaluate_refinement.py``.

Why stable-baselines3 and not ``callibench.training``: that loop is supervised (a model, a loss,
a data source); SAC needs environment interaction, a replay buffer, twin critics with target
networks and entropy tuning, which SB3's ``SAC`` implements and tests. The issue asks for it.

The original trains 150 epochs x 10k steps = 1.5 M environment steps on a GPU; the budget here
is stated by ``--steps`` and ``--max-minutes`` (whichever ends first) and written to the log.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from callibench.atomic import atomic_write_text
from callibench.canvas import Canvas

from .env import DropletEnv, StrokeTask, tasks_from_font_strokes

__all__ = ["character_pools", "font_tasks", "learning_curve", "train", "main"]

TRAIN_CANVAS = Canvas(80.0, 128)


def character_pools(n_train: int, n_held_out: int, seed: int = 0, data: str | None = None) -> tuple[list[str], list[str]]:
    """(held_out, train) characters: a seeded draw from the stroke data minus every test character."""
    from callibench.data.fontdata import stroke_data_chars, test_characters

    banned = test_characters(data)
    if not banned:  # no built test sets: refuse rather than risk training on a test character
        raise RuntimeError("no script test sets found, so the test characters are unknown; run "
                           "`callibench data prepare` before drawing CalliRewrite's training characters")
    pool = [c for c in stroke_data_chars(data) if c not in banned]
    rng = np.random.default_rng(seed)
    pick = [pool[i] for i in rng.permutation(len(pool))[: n_train + n_held_out]]
    return pick[:n_held_out], pick[n_held_out:]


def font_tasks(chars: list[str], canvas: Canvas = TRAIN_CANVAS) -> tuple[list[StrokeTask], dict]:
    """Episodes (one per coarse stroke of each font stroke's mask) for ``chars``; counts skips."""
    from callibench.data.fontdata import load_character

    tasks: list[StrokeTask] = []
    stats = {"chars": 0, "strokes": 0, "skipped_strokes": 0, "skipped_chars": 0}
    for ch in chars:
        try:
            fc = load_character(ch, canvas)
        except (KeyError, ValueError):
            stats["skipped_chars"] += 1
            continue
        ts, skipped = tasks_from_font_strokes(fc.masks, ch)
        tasks.extend(ts)
        stats["chars"] += 1
        stats["strokes"] += len(fc.masks)
        stats["skipped_strokes"] += skipped
    return tasks, stats


def train(
    out: Path,
    *,
    steps: int,
    max_minutes: float,
    n_chars: int,
    held_out: int,
    seed: int,
    log: Path,
    export: Path | None = None,
) -> dict:
    """Train SAC and save the SB3 zip to ``out`` (atomically); with ``export``, write the actor
    there as safetensors (:func:`.policy.export_policy`) with its reference batch and the run's
    summary beside it. Returns the run's summary."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)  # a small MLP: threads only add contention on a shared CPU
    t0 = time.time()
    logf = open(log, "a", encoding="utf-8")

    def say(msg: str) -> None:
        logf.write(f"[{time.time() - t0:7.1f}s] {msg}\n")
        logf.flush()

    _, train_chars = character_pools(n_chars, held_out, seed)
    tasks, stats = font_tasks(train_chars)
    say(f"tasks {len(tasks)} from {stats}")
    env = Monitor(DropletEnv(tasks), filename=str(log.with_suffix(".monitor.csv")), info_keywords=("rec",))
    model = SAC(
        "MlpPolicy", env, seed=seed, learning_rate=3e-4, buffer_size=200_000, learning_starts=2_000,
        batch_size=128, gamma=0.99, tau=0.005, train_freq=2, gradient_steps=1,
        policy_kwargs={"net_arch": [128, 128]}, device="cpu", verbose=0,
    )

    recs: list[float] = []

    class Budget(BaseCallback):
        """Keeps each episode's terminal rec, logs every 2k steps, saves every 10k, stops at the budget."""

        def _on_step(self) -> bool:
            for info, done in zip(self.locals.get("infos", []), self.locals.get("dones", [])):
                if done and "rec" in info:
                    recs.append(float(info["rec"]))
            n = self.num_timesteps
            if n % 2000 == 0:
                eps = env.get_episode_rewards()[-200:]
                say(f"step {n} episodes {len(env.get_episode_rewards())} mean return(last 200) "
                    f"{np.mean(eps) if eps else float('nan'):.2f} rec {np.mean(recs[-200:]) if recs else float('nan'):.3f}")
            if n % 10_000 == 0:
                _save(self.model, out)
            return (time.time() - t0) < max_minutes * 60.0

    model.learn(total_timesteps=steps, callback=Budget(), progress_bar=False)
    _save(model, out)
    summary = {
        "steps": int(model.num_timesteps), "wall_s": round(time.time() - t0, 1), "seed": seed,
        "train_chars": stats["chars"], "episodes_pool": len(tasks), "held_out_chars": held_out,
        "original_steps": 1_500_000, "ratio_to_original": round(model.num_timesteps / 1_500_000, 4),
        "sb3_sac": {"net_arch": [128, 128], "batch_size": 128, "buffer_size": 200_000, "learning_starts": 2000,
                    "train_freq": 2, "gradient_steps": 1},
    }
    say("done " + json.dumps(summary))
    if export is not None:
        from .policy import export_policy

        export_policy(out, export, export.with_name("policy_reference.safetensors"),
                      extra={"steps": summary["steps"], "seed": seed, "wall_s": summary["wall_s"]})
        atomic_write_text(export.with_name("train_summary.json"), json.dumps(summary, indent=2) + "\n")
        learning_curve(log.with_suffix(".monitor.csv"), export.with_name("learning_curve.csv"))
        say(f"exported the actor to {export}")
    logf.close()
    return summary


def learning_curve(monitor_csv: Path, out_csv: Path, bin_steps: int = 10_000) -> list[dict]:
    """Bin SB3's Monitor file (one row per episode: return r, length l, time t, rec) by
    environment steps -> rows {steps_end, episodes, mean_return, mean_rec}, written as CSV."""
    import csv

    with open(monitor_csv, encoding="utf-8") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    out, steps, cur = [], 0, []
    for r in rows:
        steps += int(r["l"])
        cur.append(r)
        if steps >= (len(out) + 1) * bin_steps:
            out.append({"steps_end": steps, "episodes": len(cur),
                        "mean_return": round(float(np.mean([float(c["r"]) for c in cur])), 3),
                        "mean_rec": round(float(np.mean([float(c["rec"]) for c in cur])), 4)})
            cur = []
    lines = ["steps_end,episodes,mean_return,mean_rec"] + [
        f"{o['steps_end']},{o['episodes']},{o['mean_return']},{o['mean_rec']}" for o in out]
    atomic_write_text(out_csv, "\n".join(lines) + "\n")
    return out


def _save(model, out: Path) -> None:
    tmp = out.with_name(out.stem + ".partial.zip")  # SB3 keeps a name that already ends in .zip
    model.save(str(tmp))
    os.replace(tmp, out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/callirewrite_sac.zip"), help="full SB3 SAC zip (not committed)")
    ap.add_argument("--export", type=Path, default=Path(__file__).with_name("policy.safetensors"),
                    help="the small actor file the method loads")
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--max-minutes", type=float, default=40.0)
    ap.add_argument("--chars", type=int, default=400, help="training characters")
    ap.add_argument("--held-out", type=int, default=60, help="characters kept out for evaluation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log", type=Path, default=Path("/tmp/callirewrite_train.log"))
    a = ap.parse_args(argv)
    train(a.out, steps=a.steps, max_minutes=a.max_minutes, n_chars=a.chars, held_out=a.held_out, seed=a.seed,
          log=a.log, export=a.export)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
