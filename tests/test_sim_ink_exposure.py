"""Ink deposition weighted by frame exposure: eq. (5) exactly at the reference rate, and the
same motion leaves the same ink at other frame rates."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.canvas import Canvas
from callibench.forward.raster import render_contours
from callibench.sim import INK_REFERENCE_RATE_HZ, BrushParams, InkAccumulator, frame_exposure, polygon_coverage, simulate
from callibench.sim.scenes import straight_stroke


def _disc(cx: float, cy: float, r: float, n: int = 128) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=-1)


def test_frame_exposure_golden_values():
    rate = INK_REFERENCE_RATE_HZ
    t = np.array([0.0, 1.0, 2.0, 4.0, 4.5]) / rate
    np.testing.assert_allclose(frame_exposure(t), [1.0, 1.0, 1.0, 2.0, 0.5], rtol=1e-12)
    # Regular timestamps with float noise give exactly 1 at the reference rate.
    e = frame_exposure(np.arange(500) / rate)
    assert np.all(e == 1.0)
    np.testing.assert_allclose(frame_exposure(np.arange(10) / 240.0), 0.5)
    assert frame_exposure(np.array([3.0])).tolist() == [1.0]
    with pytest.raises(ValueError, match="decrease at frame 2"):
        frame_exposure(np.array([0.0, 0.1, 0.05]))
    with pytest.raises(ValueError, match="finite"):
        frame_exposure(np.array([0.0, np.nan]))


def test_exposure_equals_repeated_deposits_in_closed_form():
    cv = Canvas(10.0, 40)
    poly = _disc(5.0, 5.0, 2.3)
    r0, c0, a = polygon_coverage(poly, cv)
    once, twice, weighted, none = (InkAccumulator(cv) for _ in range(4))
    once.add(poly)
    twice.add(poly)
    twice.add(poly)
    weighted.add(poly, exposure=2.0)
    none.add(poly, exposure=0.0)
    expect = np.zeros(cv.shape, np.float32)
    expect[r0 : r0 + a.shape[0], c0 : c0 + a.shape[1]] = 1.0 - (1.0 - a) ** 2
    np.testing.assert_allclose(weighted.image(), expect, atol=1e-6)
    np.testing.assert_allclose(weighted.image(), twice.image(), atol=1e-6)
    assert not np.any(none.image())
    # Exposure 1 is eq. (5) unchanged, bit for bit.
    ref = np.zeros(cv.shape, np.float32)
    ref[r0 : r0 + a.shape[0], c0 : c0 + a.shape[1]] = 1.0 - (np.float32(1.0) - a)
    np.testing.assert_array_equal(once.image(), ref)
    with pytest.raises(ValueError, match="exposure"):
        once.add(poly, exposure=-1.0)


def test_soft_rasterizer_exposure_equals_duplicated_frames():
    cv = Canvas(10.0, 32)
    a, b = _disc(4.0, 5.0, 1.8, 128), _disc(6.0, 5.0, 1.5, 128)
    gate = torch.tensor([[0.9, 0.7]], dtype=torch.float64)
    weighted = render_contours(torch.tensor(np.stack([a, b]))[None], gate, cv,
                               exposure=torch.tensor([[2.0, 1.0]], dtype=torch.float64))
    dup = render_contours(torch.tensor(np.stack([a, a, b]))[None], torch.tensor([[0.9, 0.9, 0.7]], dtype=torch.float64), cv)
    np.testing.assert_allclose(weighted.numpy(), dup.numpy(), atol=1e-10)
    with pytest.raises(ValueError, match="exposure must have shape"):
        render_contours(torch.tensor(np.stack([a, b]))[None], gate, cv, exposure=torch.ones(2))


@pytest.mark.parametrize("depth,tilt", [(1.0, 0.0), (3.0, 0.4)])
def test_same_motion_same_ink_at_other_frame_rates(depth, tilt):
    # A 40 mm stroke over 2 s sampled at 120, 240 and 480 Hz. Before exposure weighting the
    # 1 mm stroke's ink area grew by 20 % from 120 to 240 Hz (edge pixels darkened once per
    # frame); the footprints themselves change by about 2 % per doubling.
    cv = Canvas(80.0, 256)
    prm = BrushParams(n_bristles=200)
    areas = []
    for rate in (120, 240, 480):
        tr = straight_stroke(depth, n_frames=int(2.0 * rate), rate_hz=rate, tilt=tilt, tilt_dir=np.pi)
        areas.append(np.count_nonzero(simulate(tr, prm, cv, seed=0).ink >= 0.5))
    assert max(areas) / min(areas) < 1.03, areas
