"""The held-out probe (baselines/baseline/probe.py): its characters are non-test and unseen by the
Stage IV / Baseline training set, its inputs are Stage IV's appearance inputs, and the /m IoU of a
model whose output is a character's own path targets equals drawing those targets directly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.baselines.baseline.model import path_targets, to_centerline
from callibench.baselines.baseline.probe import held_out_characters, held_out_inputs, probe_ious
from callibench.baselines.callimaster.character import CharConfig
from callibench.baselines.callimaster.pseudo import pseudo_characters
from callibench.canvas import DEFAULT_CANVAS
from callibench.data.fontdata import load_character
from callibench.data.fontdata import test_characters as script_test_characters
from callibench.metrics.image import iou
from callibench.protocols import render_centerline

# Every test reads the stroke data and the script test sets (held-out characters must be non-test ones).
pytestmark = pytest.mark.usefixtures("prepared_font_data")


def test_held_out_characters_are_non_test_and_never_trained_on():
    chars = held_out_characters(20)
    assert len(chars) == 50 + 20 and len(set(chars)) == len(chars)
    assert not set(chars) & script_test_characters()
    trained = set(pseudo_characters(1000)) - set(chars[:50])  # Stage IV / Baseline training characters
    assert len(trained) == 950 and not set(chars) & trained


class _Oracle(torch.nn.Module):
    """Returns fixed per-query outputs (the characters' own path targets), whatever the input."""

    def __init__(self, xy, width, pen):
        super().__init__()
        self.config = CharConfig(name="oracle", image_px=32, widths=(8, 16), depths=(1, 1), d_model=16, detail_level=0,
                                 n_heads=2, n_layers=1, dim_ff=32)
        self.xy, self.width, self.logit = xy, width, torch.where(pen > 0.5, 20.0, -20.0)
        self.k = 0

    def forward(self, x):
        b = slice(self.k, self.k + len(x))
        self.k += len(x)
        return {"xy": self.xy[b], "width": self.width[b], "pen_logit": self.logit[b]}


def test_probe_iou_of_the_targets_equals_drawing_the_targets():
    chars = held_out_characters(2)[48:]
    x, inks = held_out_inputs(chars, image_px=32)
    assert x.shape == (4, 3, 32, 32) and x.dtype == np.float32
    tg = [path_targets(load_character(c, DEFAULT_CANVAS).centerline, DEFAULT_CANVAS.size_mm) for c in chars]
    st = lambda k: torch.from_numpy(np.stack([getattr(t, k) for t in tg]).astype(np.float32))  # noqa: E731
    got = probe_ious(_Oracle(st("xy"), st("width"), st("pen")), x, inks, batch=3)
    ref = [iou(render_centerline(to_centerline(t.xy, t.width, t.pen, DEFAULT_CANVAS.size_mm), DEFAULT_CANVAS), ink)
           for t, ink in zip(tg, inks)]
    np.testing.assert_allclose(got, ref, atol=1e-6)
    assert got.min() > 0.8  # the 384-point targets reach ~0.92 on font ink (README)
