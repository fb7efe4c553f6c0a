"""Physical behaviour of the particle bristle simulator, one test per behaviour.

Most tests use a small brush (60 bristles x 20 particles) so the suite stays fast; the
band test runs the default brush once.
"""

from __future__ import annotations

import numpy as np
import pytest

from callibench.canvas import Canvas
from callibench.sim import BrushParams, simulate
from callibench.sim.ink import polygon_coverage
from callibench.sim.scenes import static_press, straight_stroke

SMALL = BrushParams(n_bristles=60, n_particles=20)


def _width_across(contour: np.ndarray, axis: int = 1) -> float:
    """Extent of a footprint contour (128, 2) along paper axis ``axis`` (mm)."""
    return float(np.ptp(contour[:, axis]))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """Area IoU of two polygons (M, 2) in mm, rasterised on a fine canvas."""
    cv = Canvas(size_mm=80.0, px=1024)

    def mask(p: np.ndarray) -> np.ndarray:
        m = np.zeros(cv.shape, np.float32)
        r0, c0, al = polygon_coverage(p, cv)
        m[r0 : r0 + al.shape[0], c0 : c0 + al.shape[1]] = al
        return m

    ma, mb = mask(a), mask(b)
    return float(np.minimum(ma, mb).sum() / np.maximum(ma, mb).sum())


def _rot(p: np.ndarray, about: np.ndarray, ang: float) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    return (p - about) @ np.array([[c, s], [-s, c]]) + about


def test_lifted_brush_has_no_contact_and_is_a_tapered_cone() -> None:
    tr = static_press(-3.0)  # "depth" -3 mm: the tip descends from 2 mm to 3 mm above the paper
    res = simulate(tr, SMALL)
    assert not res.in_contact.any()
    assert np.all(res.chi == 0.0)
    assert res.ink.max() == 0.0
    assert np.all(np.isnan(res.contours))
    X = res.final_particles  # (N_h, N_p, 3)
    axis_xy = res.pos[-1, :2]
    radius = np.linalg.norm(X[..., :2] - axis_xy, axis=-1).max(axis=0)  # (N_p,) outer radius per level
    assert np.all(np.diff(radius) <= 1e-4), "the bundle narrows from root to tip"
    assert radius[0] == pytest.approx(SMALL.root_radius_mm, rel=0.15)
    assert radius[-1] < 0.1 * radius[0]
    # Heights run from the root (L above the tip) down to the tip.
    z = X[..., 2].mean(axis=0)
    assert np.all(np.diff(z) < 0)
    assert z[0] - z[-1] == pytest.approx(SMALL.length_mm, rel=0.02)


def test_light_press_keeps_a_compact_tip() -> None:
    res = simulate(static_press(0.5), SMALL)
    assert res.in_contact[-1]
    c = res.contours[-1]
    assert max(_width_across(c, 0), _width_across(c, 1)) < 2.0  # mm, against a 7 mm root
    assert np.linalg.norm(c.mean(axis=0) - res.pos[-1, :2]) < 0.3  # under the tip
    assert res.chi[-1] < 0.1


def test_deeper_press_gives_wider_footprint() -> None:
    depths = [0.5, 1.0, 2.0, 3.5, 5.0]
    widths = []
    for d in depths:
        res = simulate(straight_stroke(d, n_frames=160), SMALL)
        widths.append(_width_across(res.contours[80], axis=1))  # across the +x stroke
    assert np.all(np.diff(widths) > 0), widths
    assert widths[-1] > 3 * widths[0]


@pytest.mark.parametrize("direction", [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0)])
def test_weak_contact_trails_opposite_to_motion(direction: tuple[float, float]) -> None:
    d = np.array(direction)
    start = np.array([40.0, 40.0]) - 15 * d
    tr = straight_stroke(1.0, n_frames=120, start_mm=tuple(start), end_mm=tuple(start + 30 * d))
    res = simulate(tr, SMALL)
    t = 60
    assert res.chi[t] < 0.7 * 0.3  # weak contact: w_t well below 1
    lag = float(np.dot(res.contours[t].mean(axis=0) - res.pos[t, :2], d))
    assert lag < -0.2, f"footprint centroid should trail the tip, got {lag:+.2f} mm along the motion"


def test_rotating_the_handle_rotates_the_footprint() -> None:
    ang = np.radians(50.0)
    # A tilted brush swivelled about the vertical through its tip (its bristles turn with it:
    # lean toward ang after a roll of ang is R_z(ang) times the unswivelled pose).
    a = simulate(static_press(2.0, tilt=np.radians(45.0), tilt_dir=0.0), SMALL)
    b = simulate(static_press(2.0, tilt=np.radians(45.0), tilt_dir=ang, roll=ang), SMALL)
    tip = a.pos[-1, :2]
    ca, cb = a.contours[-1], b.contours[-1]
    assert _iou(_rot(ca, tip, ang), cb) > 0.9
    assert _iou(ca, cb) < 0.7
    # A vertical brush rolled about its own axis: the bristle pattern rotates with it.
    c = simulate(static_press(3.0, roll=0.0), SMALL)
    e = simulate(static_press(3.0, roll=ang), SMALL)
    assert _iou(_rot(c.contours[-1], tip, ang), e.contours[-1]) > 0.95


def test_tilt_moves_footprint_away_from_tip_projection() -> None:
    offsets = []
    for tilt_deg in (0.0, 45.0, 60.0):
        res = simulate(static_press(2.0, tilt=np.radians(tilt_deg)), SMALL)
        offsets.append(res.contours[-1].mean(axis=0) - res.pos[-1, :2])
    assert np.linalg.norm(offsets[0]) < 0.2
    # The handle leans toward +x: the pressed belly lies on that side of the tip.
    assert offsets[1][0] > 0.3 and offsets[2][0] > offsets[1][0] + 0.5
    assert abs(offsets[2][1]) < 0.5


def test_straight_stroke_at_constant_depth_leaves_a_band_of_constant_width() -> None:
    res = simulate(straight_stroke(2.0), BrushParams())  # the default brush, 384 frames
    cv = res.canvas
    # Columns well inside the constant-depth part (x from 35 to 45 mm of the 20-60 mm stroke).
    cols = np.arange(int(35 / cv.mm_per_px), int(45 / cv.mm_per_px))
    widths = (res.ink[:, cols] > 0.5).sum(axis=0) * cv.mm_per_px
    assert widths.mean() > 1.0
    assert widths.std() / widths.mean() < 0.08
    held = slice(int(0.35 * 384), int(0.65 * 384))
    fw = np.array([_width_across(c) for c in res.contours[held]])
    assert fw.std() / fw.mean() < 0.08
    assert res.n_clamped == 0


def test_orthogonal_projection_for_nearly_parallel_axis() -> None:
    # 80 degrees from vertical: the axis is 10 degrees from the paper (< parallel_angle).
    res = simulate(static_press(0.4, tilt=np.radians(80.0)), SMALL)
    X = res.final_particles
    assert np.all(np.isfinite(X)) and X[..., 2].min() >= 0.0
    assert res.in_contact[-1]
    assert np.linalg.norm(res.contours[-1].mean(axis=0) - res.pos[-1, :2]) < SMALL.length_mm
