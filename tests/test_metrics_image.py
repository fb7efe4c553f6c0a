"""Image metrics against independent references and hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import jaccard
from skimage.metrics import peak_signal_noise_ratio
from skimage.morphology import skeletonize

from callibench.metrics import METRICS, PSNR_CAP_DB, binarize, cldice, get_metric, iou, metrics_of_kind, psnr


def _blank(h: int = 16, w: int = 24) -> np.ndarray:
    return np.zeros((h, w), dtype=np.float32)


def _hline(row: int, c0: int, c1: int, shape: tuple[int, int] = (16, 24)) -> np.ndarray:
    """A 1-pixel horizontal line of ink on columns c0..c1 inclusive."""
    im = np.zeros(shape, dtype=np.float32)
    im[row, c0 : c1 + 1] = 1.0
    return im


def _random_pair(seed: int, shape: tuple[int, int] = (64, 64)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.random(shape, dtype=np.float32)
    b = np.clip(a + rng.normal(0.0, 0.2, shape), 0.0, 1.0).astype(np.float32)
    return a, b


# --- PSNR -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("data_range", [1.0, 0.5, 2.0])
def test_psnr_matches_skimage(seed: int, data_range: float) -> None:
    a, b = _random_pair(seed)
    expected = peak_signal_noise_ratio(b.astype(np.float64), a.astype(np.float64), data_range=data_range)
    assert psnr(a, b, data_range=data_range) == pytest.approx(expected, rel=1e-12)


def test_psnr_identical_is_cap_and_near_identical_is_capped() -> None:
    a, _ = _random_pair(3)
    assert psnr(a, a) == PSNR_CAP_DB == 100.0
    b = a.astype(np.float64).copy()
    b[0, 0] = a[0, 0] + 1e-9 if a[0, 0] < 0.5 else a[0, 0] - 1e-9  # MSE ~ 2e-22 -> 216 dB uncapped
    assert psnr(a, b) == 100.0


def test_psnr_known_value() -> None:
    # One pixel of 4 differs by 1: MSE = 1/4, PSNR = 10 log10(4) dB.
    a = np.zeros((2, 2), np.float32)
    b = a.copy()
    b[0, 0] = 1.0
    assert psnr(a, b) == pytest.approx(10.0 * np.log10(4.0))


# --- IoU --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("threshold", [0.5, 0.2, 0.9])
def test_iou_matches_scipy_jaccard(seed: int, threshold: float) -> None:
    a, b = _random_pair(seed)
    expected = 1.0 - jaccard((a >= threshold).ravel(), (b >= threshold).ravel())
    assert iou(a, b, threshold=threshold) == pytest.approx(expected, rel=1e-12)


def test_iou_hand_case() -> None:
    # Lines of 10 px shifted by 3 columns: overlap 7, union 13.
    assert iou(_hline(5, 2, 11), _hline(5, 5, 14)) == pytest.approx(7 / 13)


def test_threshold_is_inclusive_and_changes_the_mask() -> None:
    im = np.array([[0.3, 0.5, 0.7]], np.float32)
    assert binarize(im).tolist() == [[False, True, True]]
    assert binarize(im, 0.7).tolist() == [[False, False, True]]
    ref = np.array([[0.0, 1.0, 1.0]], np.float32)
    assert iou(im, ref) == 1.0
    assert iou(im, ref, threshold=0.6) == 0.5


# --- clDice -----------------------------------------------------------------------------


def test_one_pixel_lines_are_their_own_skeleton() -> None:
    # The hand-worked clDice values below rely on this: skeleton(1-px line) = line.
    for im in (_hline(5, 2, 11), _hline(5, 5, 14), _hline(5, 2, 21)):
        m = im > 0
        assert np.array_equal(skeletonize(m), m)
    v = np.zeros((16, 24), bool)
    v[2:13, 10] = True
    assert np.array_equal(skeletonize(v), v)


def test_cldice_line_against_itself() -> None:
    line = _hline(5, 2, 11)
    assert cldice(line, line) == 1.0


def test_cldice_shifted_copy() -> None:
    # pred: row 5, columns 2..11 (10 px); ref: the same line shifted right by 3 -> 5..14.
    # S(pred) = pred, S(ref) = ref; they overlap on columns 5..11 = 7 px.
    # Tprec = 7/10, Tsens = 7/10, clDice = 2 * 0.7 * 0.7 / 1.4 = 0.7.
    assert cldice(_hline(5, 2, 11), _hline(5, 5, 14)) == pytest.approx(0.7)


def test_cldice_broken_copy() -> None:
    # ref: row 5, columns 2..21 (20 px). pred: ref with columns 10..13 erased (16 px).
    # S(pred) = pred lies inside ref -> Tprec = 16/16 = 1.
    # S(ref) = ref, 16 of its 20 px are in pred -> Tsens = 0.8.
    # clDice = 2 * 1 * 0.8 / 1.8 = 8/9.  (IoU is 16/20 = 0.8.)
    ref = _hline(5, 2, 21)
    pred = ref.copy()
    pred[5, 10:14] = 0.0
    assert cldice(pred, ref) == pytest.approx(8 / 9)
    assert cldice(ref, pred) == pytest.approx(8 / 9)  # roles swap Tprec and Tsens
    assert iou(pred, ref) == pytest.approx(0.8)


def test_cldice_crossing_lines() -> None:
    # pred: column 10, rows 2..12 (11 px); ref: row 7, columns 5..15 (11 px).
    # They share one pixel (7, 10): Tprec = Tsens = 1/11 -> clDice = 1/11.
    pred = _blank()
    pred[2:13, 10] = 1.0
    ref = _hline(7, 5, 15)
    assert cldice(pred, ref) == pytest.approx(1 / 11)


def test_cldice_thin_prediction_inside_thick_reference_beats_iou() -> None:
    # A 1-px line along the middle of a 5-px-thick bar: all of S(pred) lies in ref
    # (Tprec = 1), and the bar's skeleton runs near its middle row, inside pred for
    # most of its length; IoU only counts pixels: 20 / 100 = 0.2.
    ref = _blank()
    ref[3:8, 2:22] = 1.0
    pred = _hline(5, 2, 21)
    assert iou(pred, ref) == pytest.approx(0.2)
    assert cldice(pred, ref) > 0.8


def test_cldice_disjoint_is_zero() -> None:
    assert cldice(_hline(2, 2, 10), _hline(9, 2, 10)) == 0.0


# --- shared: empty masks, best values, bad input ---------------------------------------


@pytest.mark.parametrize("fn", [iou, cldice])
def test_empty_masks(fn) -> None:
    empty, line = _blank(), _hline(5, 2, 11)
    assert fn(empty, empty) == 1.0
    assert fn(empty, line) == 0.0
    assert fn(line, empty) == 0.0
    faint = np.full((16, 24), 0.2, np.float32)  # all below threshold -> empty mask
    assert fn(faint, empty) == 1.0


@pytest.mark.parametrize("spec", metrics_of_kind("image"), ids=lambda s: s.name)
@pytest.mark.parametrize("seed", [0, 1])
def test_identical_images_give_best_value(spec, seed: int) -> None:
    a, _ = _random_pair(seed)
    v = spec(a, a.copy())
    assert v == spec.best
    assert np.isfinite(v)


@pytest.mark.parametrize("spec", metrics_of_kind("image"), ids=lambda s: s.name)
def test_values_in_declared_range_and_finite(spec) -> None:
    for seed in range(3):
        a, b = _random_pair(seed)
        for x, y in ((a, b), (a, np.zeros_like(a)), (np.ones_like(a), np.zeros_like(a))):
            v = spec(x, y)
            assert spec.range[0] <= v <= spec.range[1]
            assert np.isfinite(v)


@pytest.mark.parametrize("fn", [iou, cldice, psnr])
@pytest.mark.parametrize(
    "pred, ref, match",
    [
        (np.zeros((8, 8), np.float32), np.zeros((8, 9), np.float32), "same shape"),
        (np.zeros((8, 8, 1), np.float32), np.zeros((8, 8), np.float32), "pred must have shape"),
        (np.zeros((8, 8), np.float32), np.zeros(8, np.float32), "ref must have shape"),
        (np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.float32), "pred must have a floating dtype.*to_coverage"),
        (np.zeros((8, 8), np.float32), np.zeros((8, 8), bool), "ref must have a floating dtype.*astype"),
        (np.full((8, 8), np.nan, np.float32), np.zeros((8, 8), np.float32), "pred has a non-finite"),
        (np.zeros((8, 8), np.float32), np.full((8, 8), 1.5, np.float32), r"ref must lie in \[0, 1\]"),
        (np.zeros((0, 8), np.float32), np.zeros((0, 8), np.float32), "pred must have at least one pixel"),
        ([[0.0]], np.zeros((1, 1), np.float32), "pred must be a numpy array"),
    ],
)
def test_bad_images_raise_naming_the_argument(fn, pred, ref, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fn(pred, ref)


@pytest.mark.parametrize("fn", [iou, cldice])
@pytest.mark.parametrize("threshold", [0.0, 1.5, -0.1, float("nan"), True])
def test_bad_threshold_raises(fn, threshold) -> None:
    a = _hline(5, 2, 11)
    with pytest.raises(ValueError, match="threshold"):
        fn(a, a, threshold=threshold)


@pytest.mark.parametrize("data_range", [0.0, -1.0, float("inf"), float("nan")])
def test_bad_data_range_raises(data_range: float) -> None:
    a = _hline(5, 2, 11)
    with pytest.raises(ValueError, match="data_range"):
        psnr(a, a, data_range=data_range)


# --- registry ---------------------------------------------------------------------------


def test_registry_lookup_and_suggestion() -> None:
    assert get_metric("cldice") is METRICS["cldice"]
    assert get_metric("psnr").unit == "dB"
    with pytest.raises(ValueError, match="did you mean 'cldice'"):
        get_metric("clDice")
    with pytest.raises(ValueError, match="did you mean 'frechet'"):
        get_metric("frechet_mm")
    with pytest.raises(ValueError, match="unknown metric 'zzz' \\(registered"):
        get_metric("zzz")


def test_registry_specs_are_consistent() -> None:
    for name, spec in METRICS.items():
        assert spec.name == name
        assert spec.kind in ("image", "trajectory")
        assert spec.range[0] < spec.range[1]
        assert spec.version
        d = spec.to_dict()
        assert d["name"] == name and d["version"] == spec.version
    assert [s.name for s in metrics_of_kind("image", extras=False)] == ["iou", "cldice", "psnr", "enc"]
    assert [s.name for s in metrics_of_kind("image")] == ["iou", "cldice", "psnr", "enc", "boundary_f", "width_profile"]
    assert METRICS["rmse"].to_dict()["range"] == [0.0, None]
    assert METRICS["orientation_mae"].optional and not METRICS["rmse"].optional
    with pytest.raises(ValueError, match="kind"):
        metrics_of_kind("video")  # type: ignore[arg-type]
