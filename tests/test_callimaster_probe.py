"""The f_theta held-out probe (baselines/callimaster/probe.py): the Baseline probe's inputs at canvas
resolution, /s IoU per character, and a failed prediction scored 0 and counted."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("prepared_font_data")


def test_inputs_are_the_baseline_probes_inputs_at_canvas_resolution():
    """The canvas-resolution images (f_theta probe) reduce to the Baseline probe's 128 px inputs, and both
    are Stage IV's appearance inputs built here step by step (treatment without jitter, area resize, features)."""
    from callibench.baselines.baseline.probe import held_out_characters, held_out_images, held_out_inputs
    from callibench.baselines.callimaster.data import no_jitter_appearance, resize_area
    from callibench.baselines.callimaster.pseudo import input_seed
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import apply_appearance, load_character
    from callibench.data.fontdata.features import image_features

    chars = held_out_characters(2)[48:52]  # two of Stage IV's held-out 50 and two extra ones
    images, inks = held_out_images(chars)
    x, inks_b = held_out_inputs(chars)
    for ch, img, ink, xb, ib in zip(chars, images, inks, x, inks_b):
        font = np.clip(load_character(ch, DEFAULT_CANVAS).ink, 0.0, 1.0).astype(np.float32)
        treated = apply_appearance(font, seed=input_seed(ch, 0), config=no_jitter_appearance())
        assert np.array_equal(ink, font) and np.array_equal(ib, font)
        assert np.array_equal(img, np.clip(treated, 0.0, 1.0).astype(np.float32))
        assert np.array_equal(image_features(np.clip(resize_area(treated, 128), 0.0, 1.0)).astype(np.float32), xb)


def test_probe_scores_the_s_render_and_counts_failures():
    from callibench.baselines.callimaster.probe import probe_ious
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.metrics.image import iou
    from callibench.protocols import ProtocolS, render
    from callibench.trajectory import Trajectory

    t = np.linspace(0.0, 1.0, 121)
    pos = np.stack([20 + 40 * t, 40 + 0 * t, -1.5 + 0 * t], axis=1)
    traj = Trajectory(t, pos, np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)))

    class Fake:
        def __init__(self):
            self.calls = 0

        def predict(self, image, canvas, *, sample_id):
            self.calls += 1
            if self.calls == 2:
                raise ValueError("no ink")
            return traj

    ink = np.zeros((256, 256), np.float32)
    ink[120:136, 60:190] = 1.0
    vals, failed = probe_ious(Fake(), [ink, ink], [ink, ink], progress=False)
    expect = iou(render(traj, ProtocolS(), DEFAULT_CANVAS, seed=0), ink)
    assert failed == 1 and vals[1] == 0.0 and vals[0] == pytest.approx(expect, abs=0) and 0.0 < expect < 1.0
