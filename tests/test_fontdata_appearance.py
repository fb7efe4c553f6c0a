"""Appearance treatment and the X = [I, S, D] features (callibench.data.fontdata)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy import ndimage

from callibench.data.fontdata.appearance import DEFAULT_APPEARANCE, AppearanceConfig, apply_appearance, sample_appearance
from callibench.data.fontdata.features import D_NORM_FRACTION, image_features


def _glyph(px: int = 128) -> np.ndarray:
    """A hand-made character-like coverage image: a cross of two bars and a ring, anti-aliased."""
    big = np.zeros((px * 4, px * 4), np.uint8)
    s = px * 4
    cv2.line(big, (s // 5, s // 2), (4 * s // 5, s // 2), 255, s // 14)
    cv2.line(big, (s // 2, s // 5), (s // 2, 4 * s // 5), 255, s // 20)
    cv2.circle(big, (s // 2, s // 2), s // 4, 255, s // 24)
    return cv2.resize(big.astype(np.float32) / 255.0, (px, px), interpolation=cv2.INTER_AREA)


# --- appearance ------------------------------------------------------------------------------


def test_appearance_is_deterministic_and_seeded() -> None:
    img = _glyph()
    a, b = apply_appearance(img, 7), apply_appearance(img, 7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, apply_appearance(img, 8))
    assert sample_appearance(7) == sample_appearance(7)
    assert sample_appearance(7) != sample_appearance(8)


@pytest.mark.parametrize("seed", range(6))
def test_appearance_range_dtype_shape_and_quantisation(seed: int) -> None:
    img = _glyph()
    out = apply_appearance(img, seed)
    assert out.dtype == np.float32 and out.shape == img.shape
    assert out.min() >= 0.0 and out.max() <= 1.0
    assert np.allclose(out * 255.0, np.round(out * 255.0), atol=1e-3)  # 8-bit levels
    # the character is still there: ink stays mostly ink, paper mostly paper
    ink, paper = img > 0.9, img < 0.05
    assert out[ink].mean() > 0.6
    assert out[paper].mean() < 0.15


def test_appearance_changes_look_not_geometry() -> None:
    img = _glyph()
    outs = [apply_appearance(img, s) for s in range(4)]
    for o in outs:
        inter = np.logical_and(o >= 0.5, img >= 0.5).sum()
        union = np.logical_or(o >= 0.5, img >= 0.5).sum()
        assert inter / union > 0.6  # affine jitter <= 1% shift, 2 deg, 3% scale
        assert np.abs(o - img).mean() > 0.005  # but it does change the image


def test_appearance_strengths_off_is_nearly_identity() -> None:
    off = AppearanceConfig(rotate_deg=0, scale_frac=0, shift_frac=0, width_px=0, bleed_sigma_px=(0.1, 0.1),
                           gain=(30.0, 30.0), midpoint=(0.5, 0.5), dry_prob=0.0, density=0.0, paper_tone=0.0,
                           paper_texture=0.0, scan_noise=0.0)
    img = (_glyph() >= 0.5).astype(np.float32)
    out = apply_appearance(img, 3, off)
    assert np.mean(np.abs(out - img) > 0.5) < 0.001


def test_appearance_record_is_json() -> None:
    d = sample_appearance(11).to_dict()
    assert json.loads(json.dumps(d))["seed"] == 11
    assert json.loads(json.dumps(DEFAULT_APPEARANCE.to_dict()))["width_px"] == 1


@pytest.mark.parametrize(
    "bad, match",
    [(np.zeros((4, 4), np.float32), "8 x 8"), (np.zeros((16, 16), np.uint8), "floating"),
     (np.full((16, 16), np.nan, np.float32), "finite"), (np.full((16, 16), 1.5, np.float32), r"\[0, 1\]"),
     (np.zeros((2, 16, 16), np.float32), "2-D")],
)
def test_appearance_bad_input(bad: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        apply_appearance(bad, 0)


# --- features X = [I, S, D] ------------------------------------------------------------------


@pytest.mark.parametrize("px", [64, 128])
def test_features_shape_ranges_and_channels(px: int) -> None:
    img = _glyph(px)
    X = image_features(img)
    assert X.shape == (3, px, px) and X.dtype == np.float32
    I, S, D = X
    assert set(np.unique(I)) <= {0.0, 1.0} and set(np.unique(S)) <= {0.0, 1.0}
    assert np.array_equal(I, (img >= 0.5).astype(np.float32))
    assert S.sum() > 0 and np.all(S <= I)  # skeleton lies inside the ink
    assert np.all(D >= 0) and np.all(D[I == 0] == 0)


def test_distance_field_equals_scipy_inside_ink() -> None:
    img = _glyph(128)
    X = image_features(img)
    ink = X[0] > 0
    ref = ndimage.distance_transform_edt(np.pad(ink, 1))[1:-1, 1:-1] / (D_NORM_FRACTION * 128)
    np.testing.assert_allclose(X[2][ink], ref[ink], rtol=0, atol=1e-5)


def test_distance_field_hand_checked_and_border_is_paper() -> None:
    img = np.zeros((32, 32), np.float32)
    img[10:15, 4:28] = 1.0  # a 5 px thick bar: centre row 12 is 3 px from the paper
    D = image_features(img)[2] * (D_NORM_FRACTION * 32)
    assert D[12, 16] == pytest.approx(3.0) and D[10, 16] == pytest.approx(1.0)
    full = image_features(np.ones((16, 16), np.float32))[2] * (D_NORM_FRACTION * 16)
    assert full[0, 8] == pytest.approx(1.0) and full[7, 7] == pytest.approx(8.0)


def test_features_of_blank_image_are_zero() -> None:
    X = image_features(np.zeros((16, 16), np.float32))
    assert not X.any()


@pytest.mark.parametrize("bad", [np.zeros((16, 16), np.uint8), np.full((8, 8), np.nan, np.float32),
                                 np.zeros((3, 8, 8), np.float32), np.zeros((0, 8), np.float32)])
def test_features_bad_input(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        image_features(bad)
