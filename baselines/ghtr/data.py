"""Font training samples for ``ghtr``: non-test characters, treated ink, graphs and visit labels.

A sample is one character of the stroke data (hanzi-writer-data, via
:mod:`callibench.data.fontdata`): its strokes' union rendered on the 256 px cell, passed
through the appearance treatment without its affine jitter (so the medians stay on the ink),
its :func:`.graph.build_graph` graph, the :func:`.labels.visit_labels` of its medians in
writing order (the order metrics' truth) and their :func:`.labels.coverage_labels` (the
decoder's training targets: every skeleton node once). Characters come from the stroke data minus every script test set (refused if no
test set is built: the test characters would be unknown), drawn by a seeded permutation into
disjoint train and held-out pools.
"""

from __future__ import annotations

import hashlib
import pickle
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from callibench.atomic import atomic_write_bytes
from callibench.canvas import DEFAULT_CANVAS, Canvas

from .graph import CharGraph, GraphConfig, GraphError, build_graph
from .labels import VisitLabels, coverage_labels, visit_labels

__all__ = ["FontSample", "character_pools", "font_sample", "build_samples", "SAMPLE_VERSION"]

SAMPLE_VERSION = 2  # 2: samples carry coverage targets


@dataclass
class FontSample:
    """One character: ``image`` uint8 (H, W) treated ink (x 255), its graph, its medians' visit
    labels (metrics) and coverage targets (training; None only for hand-made test samples)."""

    char: str
    image: np.ndarray
    graph: CharGraph
    labels: VisitLabels
    n_strokes: int
    targets: VisitLabels | None = None


def character_pools(n_train: int, n_held: int, seed: int = 0) -> tuple[list[str], list[str]]:
    """Disjoint (train, held-out) lists of non-test characters (seeded draw from the stroke data)."""
    from callibench.data.fontdata import stroke_data_chars, test_characters

    test = test_characters()
    if not test:
        raise FileNotFoundError("no script test sets are built, so test characters cannot be kept out; run `callibench data prepare`")
    pool = [c for c in stroke_data_chars() if c not in test]
    if n_train + n_held > len(pool):
        raise ValueError(f"asked for {n_train} + {n_held} characters, the non-test pool holds {len(pool)}")
    order = np.random.default_rng(seed).permutation(len(pool))
    held = [pool[i] for i in order[:n_held]]
    train = [pool[i] for i in order[n_held : n_held + n_train]]
    return train, held


def font_sample(char: str, seed: int, gcfg: GraphConfig, canvas: Canvas = DEFAULT_CANVAS) -> FontSample:
    """The sample of one character (raises KeyError / ValueError / GraphError when unusable)."""
    from callibench.data.fontdata import AppearanceConfig, apply_appearance, load_character

    fc = load_character(char, canvas)
    if len(fc.masks) == 0:
        raise ValueError(f"{char!r} has no strokes")
    cfg = AppearanceConfig(rotate_deg=0.0, scale_frac=0.0, shift_frac=0.0)
    img = apply_appearance(fc.ink, seed=seed, config=cfg)
    g = build_graph(img, gcfg)
    strokes = [canvas.mm_to_px(s) for s in fc.centerline.strokes]
    widths = [np.asarray(w) / canvas.mm_per_px for w in fc.centerline.widths]
    lab = visit_labels(g, strokes, widths)
    return FontSample(char, np.round(img * 255).astype(np.uint8), g, lab, len(strokes), coverage_labels(g, strokes, widths))


def build_samples(chars: list[str], *, seed: int, gcfg: GraphConfig, cache: Path | None = None,
                  log=print) -> tuple[list[FontSample], Counter]:
    """Samples of ``chars`` (cached as a pickle at ``cache`` keyed by the chars, seed and graph config)."""
    from dataclasses import asdict

    key = hashlib.sha256(repr((chars, seed, asdict(gcfg), SAMPLE_VERSION)).encode()).hexdigest()[:16]
    if cache is not None and cache.is_file():
        blob = pickle.loads(cache.read_bytes())
        if blob.get("key") == key:
            return blob["samples"], blob["skipped"]
    out, skipped = [], Counter()
    for i, ch in enumerate(chars):
        try:
            out.append(font_sample(ch, seed=seed * 1_000_003 + i, gcfg=gcfg))
        except (KeyError, ValueError, GraphError) as e:
            skipped[type(e).__name__] += 1
        if (i + 1) % 100 == 0:
            log(f"  samples {i + 1}/{len(chars)}")
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(cache, pickle.dumps({"key": key, "samples": out, "skipped": skipped}))
    return out, skipped
