"""Held-out /m probe of f_theta-trunk checkpoints on non-test font characters (session 5, issue 19).

    python -m callibench.baselines.baseline.probe --weights A [--weights B ...] [--n-extra 200]

The held-out characters are never a test character and never trained on here: Stage IV's 5 %
(:func:`callibench.baselines.callimaster.train_char.split_pseudo` of the 1,000
:func:`~callibench.baselines.callimaster.pseudo.pseudo_characters`, seed 0) plus ``n_extra`` more
from the same non-test pool order starting at index 4,000 (past every character a committed
checkpoint saw). Inputs are made exactly as Stage IV's appearance inputs
(:func:`~callibench.baselines.callimaster.pseudo.restyle_inputs`: the appearance treatment without
its affine jitter, seed :func:`~callibench.baselines.callimaster.pseudo.input_seed`), at 128 px.

Each Baseline checkpoint (:func:`.model.load_baseline`) predicts, :func:`.model.to_centerline`
decodes, :func:`callibench.protocols.render_centerline` draws under /m on the default 80 mm canvas,
and the IoU (coverage 0.5, :func:`callibench.metrics.image.iou`) is taken against the character's
font ink; a prediction with no stroke scores 0. The first checkpoint is the reference: every other
one gets the paired bootstrap interval of the per-character differences
(:func:`callibench.stats.bootstrap_ci`). Synthetic appearance on font data; not a leaderboard row.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["held_out_characters", "held_out_images", "held_out_inputs", "probe_ious", "paired_summary", "main"]

EXTRA_START = 4000


def held_out_characters(n_extra: int = 200, seed: int = 0) -> list[str]:
    """Stage IV's held-out characters, then ``n_extra`` non-test characters of pool order 4000 onward."""
    from callibench.baselines.callimaster.pseudo import pseudo_characters
    from callibench.baselines.callimaster.train_char import split_pseudo

    stage4 = pseudo_characters(1000, seed)
    _, va = split_pseudo(len(stage4), seed)
    extra = pseudo_characters(EXTRA_START + n_extra, seed)[EXTRA_START:] if n_extra else []
    return [stage4[i] for i in va] + list(extra)


def held_out_images(chars: list[str], seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(input image, clean font ink) per character, both (H, W) float32 coverage on the default canvas: the
    appearance treatment without its affine jitter, seed :func:`~callibench.baselines.callimaster.pseudo.input_seed`."""
    from callibench.baselines.callimaster.data import no_jitter_appearance
    from callibench.baselines.callimaster.pseudo import input_seed
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import apply_appearance, load_character

    cfg = no_jitter_appearance()
    images, inks = [], []
    for ch in chars:
        ink = np.clip(load_character(ch, DEFAULT_CANVAS).ink, 0.0, 1.0).astype(np.float32)
        images.append(np.clip(apply_appearance(ink, seed=input_seed(ch, seed), config=cfg), 0.0, 1.0).astype(np.float32))
        inks.append(ink)
    return images, inks


def held_out_inputs(chars: list[str], image_px: int = 128, seed: int = 0) -> tuple[np.ndarray, list[np.ndarray]]:
    """(X (N, 3, P, P) float32 as Stage IV's appearance inputs, the clean font ink (H, W) per character)."""
    from callibench.baselines.callimaster.data import resize_area
    from callibench.data.fontdata.features import image_features

    images, inks = held_out_images(chars, seed)
    xs = [image_features(np.clip(resize_area(img, image_px), 0.0, 1.0)).astype(np.float32) for img in images]
    return np.stack(xs), inks


def probe_ious(model, x: np.ndarray, inks: list[np.ndarray], batch: int = 25) -> np.ndarray:
    """/m IoU per character of a :class:`.model.BaselinePredictor` (eval mode) on inputs ``x`` against ``inks``."""
    import torch

    from callibench.canvas import DEFAULT_CANVAS
    from callibench.metrics.image import iou
    from callibench.protocols import render_centerline

    from .model import to_centerline

    out = []
    x = x[:, : model.config.in_channels]
    with torch.no_grad():
        for k in range(0, len(x), batch):
            o = model(torch.from_numpy(np.ascontiguousarray(x[k : k + batch])))
            pen = torch.sigmoid(o["pen_logit"]).numpy()
            for j in range(len(pen)):
                cl = to_centerline(o["xy"][j].numpy(), o["width"][j].numpy(), pen[j], DEFAULT_CANVAS.size_mm)
                out.append(iou(render_centerline(cl, DEFAULT_CANVAS), inks[k + j]) if len(cl) else 0.0)
    return np.asarray(out, np.float64)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.baseline.probe", description=__doc__.split("\n")[0])
    ap.add_argument("--weights", action="append", required=True, help="Baseline checkpoint folder (repeat; the first is the reference)")
    ap.add_argument("--n-extra", type=int, default=200, help="held-out characters beyond Stage IV's 50")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    import torch

    from .model import load_baseline

    torch.set_num_threads(max(1, args.threads))
    chars = held_out_characters(args.n_extra)
    x, inks = held_out_inputs(chars)
    ref = None
    for w in args.weights:
        vals = probe_ious(load_baseline(Path(w))[0], x, inks)
        print(f"{w}: n {len(vals)}, " + paired_summary(vals, ref, "/m IoU", args.weights[0]), flush=True)
        ref = vals if ref is None else ref
    return 0


def paired_summary(vals: np.ndarray, ref: np.ndarray | None, metric: str, ref_label: str) -> str:
    """"METRIC mean [lo, hi]" of per-character ``vals``, plus "; minus REF_LABEL: d [lo, hi]" (paired
    bootstrap of ``vals - ref``) when a reference checkpoint's values ``ref`` are given."""
    from callibench.stats import bootstrap_ci

    m = bootstrap_ci(vals)
    line = f"{metric} {m[0]:.4f} [{m[1]:.4f}, {m[2]:.4f}]"
    if ref is not None:
        d = bootstrap_ci(vals - ref)
        line += f"; minus {ref_label}: {d[0]:+.4f} [{d[1]:+.4f}, {d[2]:+.4f}]"
    return line


if __name__ == "__main__":
    raise SystemExit(main())
