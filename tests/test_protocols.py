"""Protocols /m and /s: centerline drawing, centerline -> trajectory, resampling, calibration."""

import warnings

import numpy as np
import pytest

from callibench.canvas import Canvas
from callibench.protocols import (
    ProtocolM,
    ProtocolS,
    CALIBRATIONS,
    brush_hash,
    calibration_hash,
    centerline_to_trajectory,
    get_protocol,
    load_calibration,
    render,
    render_centerline,
    resample_for_simulation,
)
from callibench.sim import BrushParams
from callibench.sim.calibration import WidthDepthMap, width_map
from callibench.trajectory import Centerline, Trajectory

CANVAS = Canvas(80.0, 256)
TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)
CAL = WidthDepthMap("sim", (0.0, 1.0, 2.0, 4.0), (0.0, -1.0, -2.0, -4.0))  # width w -> z = -w


@pytest.mark.parametrize("w", [1.0, 2.5, 4.0, 7.3])
def test_m_straight_stroke_has_its_width_within_a_pixel(w):
    cl = Centerline([np.array([[10.0, 40.3], [70.0, 40.3]])], [np.array([w, w])])
    img = render_centerline(cl, CANVAS)
    mid = img[:, 96:160]  # columns well inside the stroke, away from the round caps
    assert np.allclose(mid.sum(axis=0) * CANVAS.mm_per_px, w, atol=0.02)  # summed coverage = width
    n_ink = (mid >= 0.5).sum(axis=0) * CANVAS.mm_per_px
    assert np.all(np.abs(n_ink - w) <= CANVAS.mm_per_px)
    assert img.dtype == np.float32 and img.max() <= 1.0 and img.min() >= 0.0


def test_m_overlap_saturates_and_tapers():
    a = Centerline([np.array([[10.0, 40.0], [70.0, 40.0]]), np.array([[40.0, 10.0], [40.0, 70.0]])],
                   [np.array([3.0, 3.0]), np.array([6.0, 1.0])])
    img = render_centerline(a, CANVAS)
    assert img.max() == 1.0
    col = lambda y: (img[int((80 - y) / CANVAS.mm_per_px), :] >= 0.5).sum() * CANVAS.mm_per_px
    assert col(15.0) > col(65.0) + 2.0  # the vertical stroke thins from 6 mm to 1 mm


def test_m_refuses_a_trajectory_and_protocol_names():
    tr = Trajectory([0.0, 1.0], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(ValueError, match="/s only"):
        render(tr, ProtocolM(), CANVAS)
    with pytest.raises(ValueError, match="did you mean 's'"):
        get_protocol("ss")
    with pytest.raises(ValueError, match="unknown calibration"):
        get_protocol("s", calibration="robotic")
    with pytest.raises(ValueError, match="/s only"):
        get_protocol("m", calibration="sim")
    assert get_protocol("/s").to_dict()["version"] == "3"


def test_centerline_becomes_a_vertical_brush_trajectory():
    p = ProtocolS(brush=TINY)
    cl = Centerline([np.array([[10.0, 50.0], [30.0, 50.0]]), np.array([[20.0, 20.0], [20.0, 5.0]])],
                    [np.array([2.0, 2.0]), np.array([1.0, 3.0])])
    tr = centerline_to_trajectory(cl, p, CAL)
    assert np.allclose(tr.quat, [0, 0, 0, 1])
    step = np.linalg.norm(np.diff(tr.pos, axis=0), axis=1)
    assert step.max() <= p.speed_mm_s / p.rate_hz + 1e-9
    assert np.allclose(step / np.diff(tr.t), p.speed_mm_s)  # constant writing speed
    assert tr.pos[0, 2] == pytest.approx(p.lift_mm) and tr.pos[-1, 2] == pytest.approx(p.lift_mm)
    down = tr.pos[:, 2] < 0
    assert np.array_equal(tr.contact, down)
    along = down & (tr.pos[:, 1] > 40) & (tr.pos[:, 0] > 10.01) & (tr.pos[:, 0] < 29.99)
    assert along.sum() > 100 and np.allclose(tr.pos[along, 2], -2.0)  # width 2 mm -> depth 2 mm by the table
    # Between the strokes the tip travels at the lift height.
    air = np.isclose(tr.pos[:, 2], p.lift_mm) & (tr.pos[:, 1] < 49.99) & (tr.pos[:, 1] > 20.01)
    assert air.sum() > 10


def test_calibrations_delegate_to_the_simulator_maps():
    assert CALIBRATIONS == ("sim", "callirewrite")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default brush uses the stored table: no fit, no warning
        for name in CALIBRATIONS:
            cal = load_calibration(name, BrushParams())
            assert cal.to_dict() == width_map(name).to_dict()
            z = cal(np.array([0.0, 1.0, 2.0, 4.0, 8.0]))
            assert z[0] == 0.0 and np.all(np.diff(z) < 0)  # wider strokes press deeper
    assert calibration_hash(load_calibration("sim")) != calibration_hash(load_calibration("callirewrite"))
    p = get_protocol("s", calibration="callirewrite")
    assert p.to_dict()["calibration"] == "callirewrite" and p.settings_hash() != get_protocol("s").settings_hash()
    with pytest.raises(ValueError, match="did you mean 'callirewrite'"):
        load_calibration("calirewrite")


def test_resample_for_simulation_rate_and_substeps():
    t = np.array([0.0, 0.1, 0.2])
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [21.0, 0.0, 1.0]])  # second interval is fast
    tr = Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (3, 1)))
    r = resample_for_simulation(tr, 240.0, 0.3)
    assert np.linalg.norm(np.diff(r.pos, axis=0), axis=1).max() <= 0.3 + 1e-9
    assert r.t[0] == 0.0 and r.t[-1] == pytest.approx(0.2)
    assert np.diff(r.t).max() <= 1 / 240 + 1e-12


def test_s_renders_ink_along_the_stroke():
    p = ProtocolS(brush=TINY)
    cl = Centerline([np.array([[30.0, 40.0], [50.0, 40.0]])], [np.array([2.0, 2.0])])
    img = render(cl, p, CANVAS, seed=0, calibration=CAL)
    assert img.shape == CANVAS.shape and img.dtype == np.float32
    v = int((80 - 40) / CANVAS.mm_per_px)
    assert img[v - 3:v + 4, 110:140].max() > 0.5  # ink under the middle of the stroke
    assert img[:, :60].max() == 0.0  # nothing far from it
