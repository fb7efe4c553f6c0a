"""Held-out font characters: ``ghtr`` against ``skeleton`` on /m ink and on stroke order.

    python -m callibench.baselines.ghtr.evaluate [--chars 40] [--weights FILE] [--out FILE.json]

Characters: the first ``--chars`` of the training config's held-out pool (never trained on,
never a test character), each rendered and treated as in training (held-out seed). For every
character both methods predict a Centerline from the treated ink; per character:

* ``iou`` and ``cldice`` of the /m rendering (:func:`callibench.protocols.render_centerline`)
  against the treated ink (the method's input, as the benchmark scores a scan);
* order: each method's points are mapped to the character graph's nearest skeleton nodes in
  the order the method draws them, and each true stroke gets the mean first-visit step of its
  nodes (:func:`.labels.stroke_times`; never reached = last). ``kendall_tau`` is
  ``scipy.stats.kendalltau`` of those times against the true order 0..S-1 (tau-b, ties
  allowed); ``pair_order`` the fraction of consecutive true strokes (k, k+1) reached in order;
* ``penup_f1``: the method's stroke ends (pen lifts) matched one-to-one to the true stroke
  ends (``scipy.optimize.linear_sum_assignment``) within 3 mm.

Paired differences (ghtr - skeleton) get a percentile bootstrap 95% interval of the mean
(10,000 resamples, seed 0); each method's means get the same interval.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.stats import kendalltau

from callibench.atomic import atomic_write_text
from callibench.canvas import DEFAULT_CANVAS, Canvas
from callibench.metrics.image import cldice, iou
from callibench.protocols import render_centerline
from callibench.trajectory import Centerline

from .data import FontSample, build_samples, character_pools
from .graph import GraphConfig
from .labels import stroke_times

__all__ = ["order_scores", "penup_f1", "paired_bootstrap", "mean_ci", "main"]


def order_scores(sample: FontSample, cl: Centerline, canvas: Canvas = DEFAULT_CANVAS) -> dict[str, float]:
    """Kendall tau and consecutive-pair accuracy of the order in which ``cl`` reaches the true strokes."""
    g, S = sample.graph, sample.n_strokes
    if len(cl) == 0 or S < 2:
        return {"kendall_tau": float("nan"), "pair_order": float("nan")}
    tree = cKDTree(g.pos[: g.n_skel])
    seq = []
    for s in cl.strokes:
        _, idx = tree.query(canvas.mm_to_px(s))
        seq.extend(np.atleast_1d(idx).tolist())
    t = stroke_times(sample.labels, np.asarray(seq), S)
    tau = kendalltau(np.arange(S), t).statistic
    pair = float(np.mean(t[1:] > t[:-1]))
    return {"kendall_tau": float(0.0 if np.isnan(tau) else tau), "pair_order": pair}


def penup_f1(true_ends_mm: np.ndarray, pred_ends_mm: np.ndarray, tol_mm: float = 3.0) -> float:
    """F1 of predicted stroke ends against true ones (one-to-one matches within ``tol_mm``)."""
    if len(true_ends_mm) == 0 or len(pred_ends_mm) == 0:
        return 0.0
    d = np.linalg.norm(true_ends_mm[:, None] - pred_ends_mm[None], axis=-1)
    r, c = linear_sum_assignment(d)
    tp = int(np.sum(d[r, c] <= tol_mm))
    prec, rec = tp / len(pred_ends_mm), tp / len(true_ends_mm)
    return 0.0 if tp == 0 else 2 * prec * rec / (prec + rec)


def paired_bootstrap(a: np.ndarray, b: np.ndarray, n: int = 10_000, seed: int = 0) -> dict:
    """Mean of b - a with a percentile bootstrap 95% interval and win/tie/loss counts of b over a
    (:func:`callibench.stats.paired_differences`)."""
    from callibench.stats import paired_differences

    return paired_differences(a, b, n_boot=n, seed=seed)


def mean_ci(v: np.ndarray, n: int = 10_000, seed: int = 0) -> list[float]:
    """[mean, lo, hi]: the mean with a percentile bootstrap 95% interval."""
    v = np.asarray(v, float)
    means = v[np.random.default_rng(seed).integers(0, len(v), size=(n, len(v)))].mean(axis=1)
    return [float(v.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def main(argv: list[str] | None = None) -> int:
    from callibench.data.fontdata import load_character

    from ..skeleton.method import skeleton_centerline
    from .method import CONFIG, GHTRMethod

    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.ghtr.evaluate", description=__doc__.split("\n")[0])
    ap.add_argument("--chars", type=int, default=40)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--cache", default=None, help="held-out sample cache (pickle)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    tc = CONFIG["configs"][CONFIG["config"]]["train"]
    _, held = character_pools(int(tc["n_train_chars"]), int(tc["n_held_chars"]), seed=int(tc["pool_seed"]))
    gcfg = GraphConfig.from_dict(CONFIG["graph"])
    samples, skipped = build_samples(held, seed=1, gcfg=gcfg, cache=Path(args.cache) if args.cache else None)
    samples = samples[: args.chars]
    method = GHTRMethod(args.weights)
    method.setup()
    canvas = DEFAULT_CANVAS
    rows = {"ghtr": [], "skeleton": []}
    t0 = time.time()
    for s in samples:
        ink = s.image.astype(np.float32) / 255.0
        fc = load_character(s.char, canvas)
        true_ends = np.asarray([st[-1] for st in fc.centerline.strokes])
        for name in rows:
            tp = time.perf_counter()
            cl = method.predict(ink, canvas, sample_id=s.char) if name == "ghtr" else skeleton_centerline(ink, canvas)
            dt = time.perf_counter() - tp
            pred = render_centerline(cl, canvas)
            ends = np.asarray([st[-1] for st in cl.strokes]) if len(cl) else np.zeros((0, 2))
            r = {"char": s.char, "iou": iou(pred, ink), "cldice": cldice(pred, ink), "penup_f1": penup_f1(true_ends, ends),
                 "n_strokes_pred": len(cl), "n_strokes_true": s.n_strokes, "seconds": dt, **order_scores(s, cl, canvas)}
            if name == "ghtr":
                r["capped"] = bool(method.last_info.get("capped"))
                r["covered"] = float(method.last_info.get("covered", float("nan")))
            rows[name].append(r)
    keys = ["iou", "cldice", "kendall_tau", "pair_order", "penup_f1"]
    report: dict = {"n_chars": len(samples), "skipped": dict(skipped), "seconds": round(time.time() - t0, 1),
                    "weights": str(method.weights_path), "per_method": {}, "paired_ghtr_minus_skeleton": {}}
    for name, rs in rows.items():
        report["per_method"][name] = {k: mean_ci(np.array([r[k] for r in rs])) for k in keys}
        report["per_method"][name]["strokes_pred_per_true"] = float(np.mean([r["n_strokes_pred"] / r["n_strokes_true"] for r in rs]))
        report["per_method"][name]["seconds_per_char"] = float(np.mean([r["seconds"] for r in rs]))
    report["per_method"]["ghtr"]["capped"] = int(sum(r["capped"] for r in rows["ghtr"]))
    report["per_method"]["ghtr"]["skeleton_nodes_covered"] = mean_ci(np.array([r["covered"] for r in rows["ghtr"]]))
    report["per_method"]["ghtr"]["all_covered"] = int(sum(r["covered"] >= 1.0 for r in rows["ghtr"]))
    for k in keys:
        report["paired_ghtr_minus_skeleton"][k] = paired_bootstrap(np.array([r[k] for r in rows["skeleton"]]),
                                                                   np.array([r[k] for r in rows["ghtr"]]))
    text = json.dumps(report, indent=1, ensure_ascii=False)
    print(text)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
