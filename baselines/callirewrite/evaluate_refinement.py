"""Does the RL refinement help over its own coarse path? /m IoU on held-out font strokes, paired.

    python -m callibench.baselines.callirewrite.evaluate_refinement [--chars 60] [--out FILE.json]

Held-out characters: the first ``--chars`` of the training script's seeded draw (never trained
on, never a test character). For every font stroke (its own mask is the ink) and for every whole
character (the union of its masks, split between the coarse strokes as at inference), three
predictions are drawn with /m (:func:`callibench.protocols.render_centerline`) and scored by IoU
against that ink:

* ``coarse``: the coarse path with the zero action (stamps on the skeleton, r from the ink);
* ``policy``: one deterministic episode of the trained actor per coarse stroke;
* ``best3``: best of up to 3 chained episodes per stroke, by rec (the inference of version 1);
* ``refined``: the method's inference (version 2: ``best3`` with the coarse path as a further
  candidate of the same choice by rec, ``keep_coarse`` in config.json).

Paired differences get a percentile bootstrap 95% interval of the mean (10,000 resamples,
seed 0) and win/tie/loss counts. The env's own canvas error ``rec`` (droplet stamps, lower is
better) is paired the same way, to tell "the policy learned its reward" from "/m improved".
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from callibench.atomic import atomic_write_text
from callibench.canvas import DEFAULT_CANVAS, Canvas
from callibench.metrics.image import iou
from callibench.protocols import render_centerline
from callibench.trajectory import Centerline

from .coarse import CoarseError
from .env import tasks_from_image
from .method import CONFIG, HERE, refine_tasks
from .policy import load_actor
from .train import character_pools

__all__ = ["paired_bootstrap", "score_ink", "main"]


def paired_bootstrap(a: np.ndarray, b: np.ndarray, n: int = 10_000, seed: int = 0) -> dict:
    """Mean of b - a with a percentile bootstrap 95% interval and win/tie/loss counts of b over a
    (:func:`callibench.stats.paired_differences`)."""
    from callibench.stats import paired_differences

    return paired_differences(a, b, n_boot=n, seed=seed)


def _centerline(results: list[tuple[np.ndarray, np.ndarray, float]], canvas: Canvas) -> Centerline:
    return Centerline([canvas.px_to_mm(p) for p, _, _ in results], [2.0 * r * canvas.mm_per_px for _, r, _ in results])


def score_ink(ink: np.ndarray, actor, canvas: Canvas, episodes: int) -> dict[str, float] | None:
    """IoU under /m of coarse, one-episode policy and refined predictions of ``ink`` (H, W)."""
    try:
        tasks, _ = tasks_from_image(ink)
    except CoarseError:
        return None
    if not tasks:
        return None
    out = {}
    keep = bool(CONFIG["inference"]["keep_coarse"])
    for name, act, eps, kc in (("coarse", None, 1, False), ("policy", actor, 1, False),
                               ("best3", actor, episodes, False), ("refined", actor, episodes, keep)):
        res, _ = refine_tasks(tasks, act, episodes=eps, keep_coarse=kc)
        out[name] = iou(render_centerline(_centerline(res, canvas), canvas), ink)
        out[name + "_rec"] = float(np.mean([rec for _, _, rec in res]))  # the env's own canvas error
    return out


def main(argv: list[str] | None = None) -> int:
    from callibench.data.fontdata import load_character

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=HERE / CONFIG["policy"])
    ap.add_argument("--chars", type=int, default=60, help="held-out characters (the training draw's first N)")
    ap.add_argument("--train-chars", type=int, default=300, help="as given to train.py (same seeded draw)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--px", type=int, default=DEFAULT_CANVAS.px)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    actor = load_actor(a.policy)
    canvas = Canvas(DEFAULT_CANVAS.size_mm, a.px)
    held, _ = character_pools(a.train_chars, a.chars, a.seed)
    episodes = int(CONFIG["inference"]["max_episodes_per_stroke"])
    keys = ("coarse", "policy", "best3", "refined", "coarse_rec", "policy_rec", "best3_rec", "refined_rec")
    per_stroke: dict[str, list[float]] = {k: [] for k in keys}
    per_char: dict[str, list[float]] = {k: [] for k in keys}
    skipped = {"strokes": 0, "chars": 0}
    t0 = time.time()
    for ch in held:
        fc = load_character(ch, canvas)
        for m in fc.masks:
            s = score_ink(m, actor, canvas, episodes)
            if s is None:
                skipped["strokes"] += 1
                continue
            for k, v in s.items():
                per_stroke[k].append(v)
        s = score_ink(fc.ink, actor, canvas, episodes)
        if s is None:
            skipped["chars"] += 1
        else:
            for k, v in s.items():
                per_char[k].append(v)
    report = {
        "policy": str(a.policy), "canvas_px": a.px, "held_out_chars": len(held), "skipped": skipped,
        "seconds": round(time.time() - t0, 1), "episodes_per_stroke": episodes,
        "keep_coarse": bool(CONFIG["inference"]["keep_coarse"]),
    }
    for part, d in (("strokes", per_stroke), ("characters", per_char)):
        report[part] = {"iou_policy_vs_coarse": paired_bootstrap(d["coarse"], d["policy"]),
                        "iou_best3_vs_coarse": paired_bootstrap(d["coarse"], d["best3"]),
                        "iou_refined_vs_coarse": paired_bootstrap(d["coarse"], d["refined"]),
                        "iou_refined_vs_best3": paired_bootstrap(d["best3"], d["refined"]),
                        "rec_policy_vs_coarse": paired_bootstrap(d["coarse_rec"], d["policy_rec"]),
                        "rec_best3_vs_coarse": paired_bootstrap(d["coarse_rec"], d["best3_rec"]),
                        "rec_refined_vs_coarse": paired_bootstrap(d["coarse_rec"], d["refined_rec"])}
    text = json.dumps(report, indent=2) + "\n"
    if a.out:
        atomic_write_text(a.out, text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
