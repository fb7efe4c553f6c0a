"""Canvas mapping: closed forms derived by hand for the default 80 mm / 256 px cell."""

import numpy as np
import pytest

from callibench.canvas import Canvas, DEFAULT_CANVAS, from_coverage, to_coverage


def test_corners_and_centre():
    c = DEFAULT_CANVAS  # 0.3125 mm per pixel
    np.testing.assert_allclose(c.mm_to_px([[0, 0], [80, 80], [40, 40]]), [[0, 256], [256, 0], [128, 128]])
    # The centre of the top-left pixel (0.5, 0.5) is at x = 0.15625 mm, y = 80 - 0.15625 mm.
    np.testing.assert_allclose(c.px_to_mm([0.5, 0.5]), [0.15625, 79.84375])


def test_round_trip_and_pixel_centres():
    c = Canvas(size_mm=50.0, px=100)
    xy = np.random.default_rng(0).uniform(0, 50, size=(20, 2))
    np.testing.assert_allclose(c.px_to_mm(c.mm_to_px(xy)), xy, atol=1e-12)
    X, Y = c.pixel_centers_mm()
    uv = c.mm_to_px(np.stack([X, Y], -1))
    np.testing.assert_allclose(uv[..., 0] - np.arange(100)[None, :], 0.5, atol=1e-12)
    np.testing.assert_allclose(uv[..., 1] - np.arange(100)[:, None], 0.5, atol=1e-12)


def test_coverage_conversion():
    gray = np.array([[0, 255], [128, 51]], np.uint8)
    cov = to_coverage(gray)
    np.testing.assert_allclose(cov, [[1, 0], [1 - 128 / 255, 0.8]], atol=1e-6)
    np.testing.assert_array_equal(from_coverage(cov), gray)
    with pytest.raises(ValueError, match="uint8"):
        to_coverage(gray.astype(np.float32))


def test_bad_canvas():
    with pytest.raises(ValueError, match="size_mm"):
        Canvas(size_mm=-1)
    with pytest.raises(ValueError, match="px"):
        Canvas(px=0)
