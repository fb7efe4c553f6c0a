"""The extra image metrics (boundary F-score, stroke-width profile error) against independent
references written here (brute-force pixel loops, skimage dilation, OpenCV's distance
transform) and hand-derived golden values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from skimage.morphology import dilation, disk, skeletonize
from skimage.segmentation import find_boundaries

from callibench.canvas import Canvas
from callibench.metrics import METRICS, boundary_f, metrics_of_kind, paper_metrics_of_kind, width_profile_error
from callibench.metrics.boundary import boundary_map, boundary_precision_recall, edt
from callibench.metrics.width_profile import local_width_px


def _blobs(seed: int, shape: tuple[int, int] = (40, 48), n: int = 5) -> np.ndarray:
    """Random union of discs and bars as float32 coverage with soft values around 0.5."""
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    cov = np.zeros(shape, np.float64)
    for _ in range(n):
        cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(2, 8)
        cov = np.maximum(cov, np.clip(r + 0.5 - np.hypot(yy - cy, xx - cx), 0, 1))
    r0 = rng.integers(0, h - 4)
    cov[r0:r0 + rng.integers(1, 4), rng.integers(0, w // 2):] = 1.0  # a bar reaching the image edge
    return cov.astype(np.float32)


# --- independent references ---------------------------------------------------------------


def _brute_boundary(mask: np.ndarray) -> np.ndarray:
    """Pixel loop: ink with a 4-neighbour that is paper or off the image."""
    h, w = mask.shape
    out = np.zeros_like(mask)
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                a, b = i + di, j + dj
                if not (0 <= a < h and 0 <= b < w) or not mask[a, b]:
                    out[i, j] = True
    return out


def _brute_f(pred: np.ndarray, ref: np.ndarray, tol: float) -> float:
    """All pairs of boundary pixels; DAVIS's empty-mask conventions."""
    bp, br = np.argwhere(_brute_boundary(pred >= 0.5)), np.argwhere(_brute_boundary(ref >= 0.5))
    if len(bp) == 0 and len(br) == 0:
        return 1.0
    if len(bp) == 0 or len(br) == 0:
        return 0.0
    d = np.sqrt(((bp[:, None, :] - br[None, :, :]) ** 2).sum(-1))
    p = float(np.mean(d.min(axis=1) <= tol))
    r = float(np.mean(d.min(axis=0) <= tol))
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def _skimage_f(pred: np.ndarray, ref: np.ndarray, radius: int) -> float:
    """The DAVIS recipe through skimage: boundaries from find_boundaries (inner, on a padded copy
    so the image edge is paper), matching by dilation with a disc."""

    def bmap(m: np.ndarray) -> np.ndarray:
        return find_boundaries(np.pad(m, 1), mode="inner", connectivity=1)[1:-1, 1:-1] & m

    bp, br = bmap(pred >= 0.5), bmap(ref >= 0.5)
    if not bp.any() or not br.any():
        return float(not bp.any() and not br.any())
    p = np.count_nonzero(bp & dilation(br, disk(radius))) / np.count_nonzero(bp)
    r = np.count_nonzero(br & dilation(bp, disk(radius))) / np.count_nonzero(br)
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def _brute_width(mask: np.ndarray) -> np.ndarray:
    """2 x distance from each ink pixel to the nearest paper pixel, the image framed by paper."""
    padded = np.pad(mask, 1)
    paper = np.argwhere(~padded)
    out = np.zeros(mask.shape)
    for i, j in np.argwhere(mask):
        out[i, j] = 2 * np.sqrt(((paper - (i + 1, j + 1)) ** 2).sum(1)).min()
    return out


def _scipy_width_error(pred: np.ndarray, ref: np.ndarray, mm_per_px: float) -> float:
    """The width error through scipy's Euclidean distance transform (the metric uses OpenCV's)."""

    def width(m: np.ndarray) -> np.ndarray:
        return 2.0 * ndimage.distance_transform_edt(np.pad(m, 1))[1:-1, 1:-1]

    pm, rm = pred >= 0.5, ref >= 0.5
    s = skeletonize(rm)
    return mm_per_px * float(np.abs(width(pm)[s] - width(rm)[s]).mean())


# --- boundary F -----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_boundary_map_matches_pixel_loop(seed: int) -> None:
    m = _blobs(seed) >= 0.5
    np.testing.assert_array_equal(boundary_map(m), _brute_boundary(m))


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("tol", [1.0, 2.0, 2.5, 4.0])
def test_boundary_f_matches_brute_force(seed: int, tol: float) -> None:
    a, b = _blobs(seed), _blobs(seed + 100)
    assert boundary_f(a, b, tolerance_px=tol) == pytest.approx(_brute_f(a, b, tol), abs=1e-12)
    # A damaged copy of itself: close, so P and R are neither 0 nor 1.
    c = np.roll(a, (1, 2), axis=(0, 1))
    assert boundary_f(c, a, tolerance_px=tol) == pytest.approx(_brute_f(c, a, tol), abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("radius", [1, 2, 3])
def test_boundary_f_matches_skimage_dilation_path(seed: int, radius: int) -> None:
    a, b = _blobs(seed, (96, 96), 12), _blobs(seed + 7, (96, 96), 12)
    b = np.maximum(b, np.roll(a, 3, axis=1))  # overlapping content
    assert boundary_f(b, a, tolerance_px=radius) == pytest.approx(_skimage_f(b, a, radius), abs=1e-12)


def test_boundary_f_shifted_square_golden() -> None:
    """10 x 10 square, rows/cols 10..19, against a copy shifted 3 px right (cols 13..22), tol 2.

    Each boundary is the 36-pixel ring. Shifted ring, counted by hand against the reference
    ring: top and bottom rows 9 of 10 each (columns 13..21 lie within 2 px of the reference's
    top/bottom row or its corner; column 22 is 3 px from (row, 19)); left column (col 13, rows
    11..18) 4 of 8 (rows 11, 12, 17, 18 within 2 px of the reference's top/bottom rows; rows
    13..16 are 3 px from column 10); right column (col 22) 0 of 8 (3 px from column 19).
    Precision = 22/36, and by symmetry recall = 22/36, so F = 22/36.
    """
    ref = np.zeros((32, 32), np.float32)
    ref[10:20, 10:20] = 1
    pred = np.roll(ref, 3, axis=1)
    p, r = boundary_precision_recall(pred, ref, tolerance_px=2.0)
    assert p == pytest.approx(22 / 36) and r == pytest.approx(22 / 36)
    assert boundary_f(pred, ref) == pytest.approx(22 / 36)
    # Shifted by 2: every pixel of the shifted ring is within 2 px -> 1. By 5 (cols 15..24):
    # top/bottom rows 7 of 10 each (columns 15..21), left column (col 15) again rows 11, 12,
    # 17, 18 near the reference's top/bottom rows, right column none: 18 of 36.
    assert boundary_f(np.roll(ref, 2, axis=1), ref) == 1.0
    assert boundary_f(np.roll(ref, 5, axis=1), ref) == pytest.approx(18 / 36)


def test_boundary_f_empty_conventions_and_identity() -> None:
    z = np.zeros((16, 16), np.float32)
    a = z.copy()
    a[4:9, 3:12] = 1
    assert boundary_f(z, z) == 1.0
    assert boundary_f(z, a) == 0.0 and boundary_precision_recall(z, a) == (1.0, 0.0)
    assert boundary_f(a, z) == 0.0 and boundary_precision_recall(a, z) == (0.0, 1.0)
    assert boundary_f(a, a) == 1.0
    faint = np.full((16, 16), 0.49, np.float32)  # below the threshold: no ink
    assert boundary_f(faint, z) == 1.0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), float("nan"), True])
def test_boundary_f_bad_tolerance(bad) -> None:
    a = _blobs(0)
    with pytest.raises(ValueError, match="tolerance_px"):
        boundary_f(a, a, tolerance_px=bad)


# --- width profile --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_local_width_matches_brute_force(seed: int) -> None:
    m = _blobs(seed, (24, 30), 3) >= 0.5
    np.testing.assert_allclose(local_width_px(m), _brute_width(m), atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_width_profile_matches_scipy(seed: int) -> None:
    a, b = _blobs(seed, (96, 96), 10), _blobs(seed + 50, (96, 96), 10)
    b = np.maximum(b, np.roll(a, 2, axis=0))
    got = width_profile_error(b, a, canvas=Canvas(80.0, 96))
    assert got == _scipy_width_error(b, a, 80.0 / 96)  # bit for bit (see edt)


@pytest.mark.parametrize("seed", range(6))
def test_edt_equals_scipy_bit_for_bit(seed: int) -> None:
    m = _blobs(seed, (120, 200), 20) >= 0.5
    m[:, :2] = True  # ink on the image edge: outside is not paper for the bare transform
    np.testing.assert_array_equal(edt(m), ndimage.distance_transform_edt(m))
    np.testing.assert_array_equal(edt(~m), ndimage.distance_transform_edt(~m))


@pytest.mark.parametrize("r", [4, 6, 10, 20])  # radii whose thinning is one pixel (not 3 or 17)
def test_disc_width_golden(r: int) -> None:
    """Digital disc of radius r (pixels with x^2 + y^2 <= r^2): its skeleton is the centre pixel,
    and the nearest paper pixel to the centre is at sqrt(r^2 + 1) (no integer lies strictly
    between r^2 and r^2 + 1), so the width there is 2 sqrt(r^2 + 1) = 2r to within 1/r."""
    n = 2 * r + 11
    img = np.zeros((n, n), np.float32)
    c = n // 2
    img[c - r:c + r + 1, c - r:c + r + 1] = disk(r)
    m = img >= 0.5
    np.testing.assert_array_equal(np.argwhere(skeletonize(m)), [[c, c]])
    assert local_width_px(m)[c, c] == pytest.approx(2 * math.sqrt(r * r + 1))
    assert abs(local_width_px(m)[c, c] - 2 * r) <= 1.0 / r
    canvas = Canvas(80.0, n)
    # Blank prediction: the full reference width at the one skeleton pixel.
    assert width_profile_error(np.zeros_like(img), img, canvas=canvas) == pytest.approx(
        canvas.mm_per_px * 2 * math.sqrt(r * r + 1))
    # A concentric disc of radius r + 2: widths differ by 2 (sqrt((r+2)^2 + 1) - sqrt(r^2 + 1)).
    big = np.zeros_like(img)
    big[c - r - 2:c + r + 3, c - r - 2:c + r + 3] = disk(r + 2)
    want = canvas.mm_per_px * 2 * (math.sqrt((r + 2) ** 2 + 1) - math.sqrt(r * r + 1))
    assert width_profile_error(big, img, canvas=canvas) == pytest.approx(want)


def test_width_profile_conventions_and_units() -> None:
    z = np.zeros((32, 32), np.float32)
    a = z.copy()
    a[10:15, 4:28] = 1  # a 5 px bar
    assert width_profile_error(z, z) == 0.0
    assert width_profile_error(a, a) == 0.0
    # Reference empty: the prediction's own width along its own skeleton.
    want = (80.0 / 32) * float(local_width_px(a >= 0.5)[skeletonize(a >= 0.5)].mean())
    assert width_profile_error(a, z) == pytest.approx(want)
    # Default canvas: an 80 mm cell across the image width; an explicit canvas of another size scales it.
    b = z.copy()
    b[9:16, 4:28] = 1  # 7 px: 2 px wider along the middle
    e80 = width_profile_error(b, a)
    assert e80 == pytest.approx(width_profile_error(b, a, canvas=Canvas(80.0, 32)))
    assert width_profile_error(b, a, canvas=Canvas(40.0, 32)) == pytest.approx(e80 / 2)
    with pytest.raises(ValueError, match="canvas has 256 px"):
        width_profile_error(b, a, canvas=Canvas())


# --- both, and the registry -----------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_extras_unchanged_by_8bit_render_round_trip(seed: int) -> None:
    """Result rows keep renders as uint8 (coverage x 255, rounded); both extras binarize at 0.5,
    and rounding to 1/255 never moves a value across 0.5, so re-scoring a saved render gives
    the value the run would have recorded."""
    rng = np.random.default_rng(seed)
    a = _blobs(seed, (64, 64), 8)
    b = np.clip(_blobs(seed + 9, (64, 64), 8) + rng.uniform(-0.02, 0.02, a.shape), 0, 1).astype(np.float32)
    b[rng.random(a.shape) < 0.05] = np.float32(0.5)  # values on the threshold itself
    b[rng.random(a.shape) < 0.05] = np.nextafter(np.float32(0.5), np.float32(0))
    q = (np.round(np.clip(b, 0, 1) * 255).astype(np.uint8).astype(np.float32) / 255.0)
    np.testing.assert_array_equal(q >= 0.5, b >= 0.5)
    assert boundary_f(q, a) == boundary_f(b, a)
    assert width_profile_error(q, a) == width_profile_error(b, a)


def test_registry_flags_extras() -> None:
    bf, wp = METRICS["boundary_f"], METRICS["width_profile"]
    assert bf.fn is boundary_f and wp.fn is width_profile_error
    assert bf.extra and wp.extra and bf.version == "1" and wp.version == "1"
    assert bf.higher_is_better and not wp.higher_is_better and wp.unit == "mm"
    assert wp.takes_canvas and not bf.takes_canvas
    assert paper_metrics_of_kind("image") == ["iou", "cldice", "psnr", "enc"]
    assert {s.name for s in metrics_of_kind("image")} >= {"boundary_f", "width_profile"}
    assert not any(s.extra for s in metrics_of_kind("trajectory"))


def test_extras_only_in_the_all_metrics_table() -> None:
    from callibench.leaderboard import build_tables, summarize

    def row(sid: str, protocol: str) -> dict:
        return {"sample_id": sid, "method": "m1", "method_version": "1", "is_reference": False,
                "dataset": "fonts", "dataset_hash": "h", "synthetic": False, "split": "regular",
                "protocol": protocol, "protocol_version": "1", "protocol_hash": "p", "calibration": None, "seed": 0,
                "metric_versions": {"iou": "1", "boundary_f": "1", "width_profile": "1"},
                "metrics": {"iou": 0.5, "boundary_f": 0.7, "width_profile": 0.3}, "failure": None}

    rows = [row(f"s{i}", p) for p in ("m", "forward", "robot") for i in range(3)]
    cols = {}
    for t in build_tables(summarize(rows, n_boot=50)):
        cols.setdefault(t.name, set()).update(c.key for _, cs in t.groups for c in cs)
    for name in ("I", "IV"):
        assert "iou" in cols[name] and not cols[name] & {"boundary_f", "width_profile"}, name
    assert {"boundary_f", "width_profile"} <= cols["all"]
