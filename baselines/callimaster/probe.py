"""Held-out /s probe of f_theta checkpoints (CalliMaster's character predictor) on non-test font characters.

    python -m callibench.baselines.callimaster.probe --weights A [--weights B ...] [--n-extra 150]

The Baseline's probe (:mod:`callibench.baselines.baseline.probe`) for the 6-DoF model: the same held-out
characters (Stage IV's 50 held out plus ``n_extra`` from the non-test pool order 4,000 onward, never a test
character, never trained on) and the same inputs (the appearance treatment without affine jitter, seed
:func:`~callibench.baselines.callimaster.pseudo.input_seed`), but at the canvas resolution, as the leaderboard
passes images: each checkpoint is loaded as the registered method loads it
(:class:`.method.CallimasterMethod` with ``weights=``, so a checkpoint of another model config is refused),
predicts a trajectory, which is rendered under /s (:func:`callibench.protocols.render`, the default brush,
seed 0) and scored by IoU (coverage 0.5) against the character's clean font ink. A sample whose prediction
fails scores 0 and is counted. The first checkpoint is the reference: the others get paired bootstrap
intervals of the per-character differences. Synthetic appearance on font data; not a leaderboard row.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["probe_ious", "main"]


def probe_ious(method, images: list[np.ndarray], inks: list[np.ndarray], progress: bool = True) -> tuple[np.ndarray, int]:
    """(/s IoU per character, number of failed predictions) of a set-up :class:`.method.CallimasterMethod`."""
    from tqdm import tqdm

    from callibench.canvas import DEFAULT_CANVAS
    from callibench.metrics.image import iou
    from callibench.protocols import ProtocolS, render

    proto, out, failed = ProtocolS(), [], 0
    for k, (img, ink) in enumerate(tqdm(list(zip(images, inks)), desc="probe /s", unit="char", disable=not progress)):
        try:
            traj = method.predict(img, DEFAULT_CANVAS, sample_id=f"probe-{k:04d}")
            out.append(iou(render(traj, proto, DEFAULT_CANVAS, seed=0), ink))
        except ValueError:
            out.append(0.0)
            failed += 1
    return np.asarray(out, np.float64), failed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.probe", description=__doc__.split("\n")[0])
    ap.add_argument("--weights", action="append", required=True, help="f_theta checkpoint folder (repeat; the first is the reference)")
    ap.add_argument("--n-extra", type=int, default=150, help="held-out characters beyond Stage IV's 50")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from callibench.baselines.baseline.probe import held_out_characters, held_out_images, paired_summary

    from .method import CallimasterMethod

    torch.set_num_threads(max(1, args.threads))
    images, inks = held_out_images(held_out_characters(args.n_extra))
    ref = None
    for w in args.weights:
        method = CallimasterMethod(weights=Path(w))
        method.setup("cpu")
        vals, failed = probe_ious(method, images, inks, progress=not args.quiet)
        print(f"{w}: n {len(vals)} ({failed} failed, scored 0), " + paired_summary(vals, ref, "/s IoU", args.weights[0]), flush=True)
        ref = vals if ref is None else ref
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
