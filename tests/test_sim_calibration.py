"""Width-depth calibration and the width -> tip-height maps."""

from __future__ import annotations

import numpy as np
import pytest

from callibench.sim import BrushParams
from callibench.sim.calibration import (
    DEFAULT_SIM_TABLE,
    WidthDepthMap,
    callirewrite_map,
    fit_width_map,
    measure_width_depth,
    width_map,
)


def test_fit_is_monotone_even_with_noisy_widths() -> None:
    m = fit_width_map([0.5, 1.0, 2.0, 3.0, 4.0], [1.0, 1.5, 1.4, 2.5, 3.0])
    assert np.all(np.diff(m.width_mm) > 0) and np.all(np.diff(m.z_mm) <= 0)
    w = np.linspace(0.0, 4.0, 50)
    assert np.all(np.diff(m(w)) <= 1e-12)
    assert m(0.0) == 0.0 and m(0.5) == pytest.approx(-0.25) and m(10.0) == pytest.approx(-4.0)
    assert WidthDepthMap.from_dict(m.to_dict()) == m


def test_stored_sim_map_is_monotone_and_matches_its_table() -> None:
    m = width_map("sim")
    assert len(DEFAULT_SIM_TABLE["depth_mm"]) == len(DEFAULT_SIM_TABLE["width_mm"]) >= 8
    assert np.all(np.diff(m.width_mm) > 0)
    i = DEFAULT_SIM_TABLE["depth_mm"].index(2.0)
    assert m(DEFAULT_SIM_TABLE["width_mm"][i]) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="unknown width map"):
        width_map("nope")


def test_callirewrite_curve_rescaled() -> None:
    m = callirewrite_map(9.0)  # scale 1: their radii, zero at r = 0.125 mm
    z0 = 4.350 + 5.970 * (0.773 - 0.125)  # their z at first contact
    assert m(2 * 0.125) == pytest.approx(0.0)
    assert m(2 * 0.773) == pytest.approx(4.350 - z0, abs=1e-9)
    assert m(2 * 1.781) == pytest.approx(2.798 - z0, abs=5e-3)
    assert m(2 * 2.459) == pytest.approx(-1.285 - z0, abs=5e-3)
    assert m(2 * 4.5) == pytest.approx(-1.285 - 2.378 * (4.5 - 2.459) - z0, abs=5e-3)
    big = callirewrite_map(18.0)
    assert big(2 * 2 * 0.773) == pytest.approx(m(2 * 0.773))
    assert width_map("callirewrite").width_mm[-1] == pytest.approx(max(DEFAULT_SIM_TABLE["width_mm"]))


def test_measured_width_grows_with_depth_small_brush() -> None:
    w = measure_width_depth([0.75, 2.0, 4.0], BrushParams(n_bristles=60, n_particles=20), speed_mm_s=40.0)
    assert np.all(np.diff(w) > 0) and w[0] > 0
