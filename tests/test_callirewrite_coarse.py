"""CalliRewrite's coarse stage (baselines/callirewrite/coarse.py) on synthetic shapes whose answer
is known in closed form: a bar, an L, a ring (closed loop), a dot, an empty image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from callibench.baselines.callirewrite.coarse import (
    CoarseError,
    coarse_centerline,
    coarse_strokes,
    fit_quadratic,
    radius_field,
    sample_beziers,
)
from callibench.canvas import Canvas


def _inside(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    rc = np.floor(uv[:, ::-1]).astype(int)
    return img[rc[:, 0], rc[:, 1]] >= 0.5


def test_fit_quadratic_recovers_a_known_curve():
    p = np.array([[0.0, 0.0], [10.0, 20.0], [30.0, 0.0]])
    t = np.linspace(0, 1, 9)[:, None]
    # Uniform-speed sampling is not needed: the fit uses chord length, so compare the curve.
    pts = (1 - t) ** 2 * p[0] + 2 * t * (1 - t) * p[1] + t**2 * p[2]
    fit = fit_quadratic(pts)
    assert np.allclose(fit[[0, 2]], p[[0, 2]])
    dense = sample_beziers(fit[None], 0.05)
    # Every sample of the true curve lies within 0.5 px of the fitted one.
    d = np.linalg.norm(pts[:, None] - dense[None], axis=2).min(axis=1)
    assert d.max() < 0.5


def test_bar_is_one_left_to_right_stroke_with_a_hook():
    img = np.zeros((64, 64), np.float32)
    img[28:37, 8:56] = 1.0  # 9 px tall: centre row 32, half-width 4.5 px
    (st,) = coarse_strokes(img)
    assert not st.closed and st.component == 0
    assert st.points[0, 0] < st.points[-1, 0]  # left to right
    assert np.allclose(st.points[:, 1], 32.5, atol=2.0)  # the thinning bends its last pixels
    assert _inside(img, st.points).all()
    # The skeleton stops short of the bar's ends; the hooks carry it to within 2 px of them.
    assert st.points[0, 0] < 8 + 2 and st.points[-1, 0] > 56 - 2
    assert max(st.hooks) > 0 and max(st.hooks) <= 10.0


def test_hook_capped_at_10_px():
    img = np.zeros((96, 160), np.float32)
    img[18:78, 10:150] = 1.0  # 60 px tall: the skeleton stops ~30 px inside each end
    sts = coarse_strokes(img)
    main = max(sts, key=lambda s: np.ptp(s.points[:, 0]))
    assert 0 < max(main.hooks) <= 10.0 + 1e-9


def test_l_shape_runs_top_then_right():
    img = np.zeros((64, 64), np.float32)
    img[8:52, 10:17] = 1.0
    img[45:52, 10:54] = 1.0
    sts = coarse_strokes(img)
    assert len(sts) == 1
    st = sts[0]
    assert st.points[0, 1] < 20  # starts at the top of the vertical
    assert st.points[-1, 0] > 45  # ends at the right of the horizontal
    assert _inside(img, st.points).all()


def test_ring_is_one_closed_stroke_on_the_circle():
    img = np.zeros((96, 96), np.uint8)
    cv2.circle(img, (48, 48), 30, 1, 7)
    sts = coarse_strokes(img.astype(np.float32))
    assert len(sts) == 1 and sts[0].closed
    st = sts[0]
    assert np.allclose(st.points[0], st.points[-1])
    r = np.hypot(st.points[:, 0] - 48.5, st.points[:, 1] - 48.5)
    assert np.abs(r - 30).max() < 2.0
    assert st.hooks == (0.0, 0.0)


def test_dot_only_and_empty_images_are_refused_by_name():
    dot = np.zeros((64, 64), np.uint8)
    cv2.circle(dot, (32, 32), 2, 1, -1)
    with pytest.raises(CoarseError, match="isolated dots"):
        coarse_strokes(dot.astype(np.float32))
    with pytest.raises(CoarseError, match="no ink"):
        coarse_strokes(np.zeros((64, 64), np.float32))
    with pytest.raises(CoarseError, match="shape"):
        coarse_strokes(np.zeros((4, 4, 3), np.float32))


def test_components_ordered_top_to_bottom_then_left_to_right():
    img = np.zeros((128, 128), np.float32)
    img[90:97, 10:60] = 1.0  # bottom
    img[10:17, 70:120] = 1.0  # top right
    img[10:17, 5:50] = 1.0  # top left
    sts = coarse_strokes(img)
    starts = np.array([s.points[0] for s in sts])
    assert [s.component for s in sts] == [0, 1, 2]
    assert starts[0, 0] < starts[1, 0] and starts[2, 1] > 80


def test_radius_field_matches_half_width_and_coarse_widths():
    img = np.zeros((64, 64), np.float32)
    img[20:31, 4:60] = 1.0  # 11 px tall: half-width 5.5 px at the centre row
    rad = radius_field(img >= 0.5)
    assert rad[25, 30] == pytest.approx(5.5)
    cl = coarse_centerline(img, Canvas(64.0, 64))  # 1 mm per px
    mid = cl.widths[0][len(cl.widths[0]) // 2]
    assert mid == pytest.approx(11.0, abs=1.0)
