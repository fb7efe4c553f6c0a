"""The compiled per-frame passes (``callibench.sim.kernels``, numba) give the numpy path's bits.

Skipped where numba is not installed; the numpy path is what runs there (and what
``tests/test_sim_fast.py`` checks against the reference loop in either case).
"""

from __future__ import annotations

import numpy as np
import pytest

from callibench.sim import BrushParams, kernels, simulate, simulate_batch

from test_sim_fast import CANVAS, MEDIUM, SCENES

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed (or CALLIBENCH_NUMBA=0)")


def _same(a, b) -> None:
    assert a.ink.tobytes() == b.ink.tobytes()
    assert np.array_equal(a.contours, b.contours, equal_nan=True)
    assert np.array_equal(a.chi, b.chi) and np.array_equal(a.n_contact, b.n_contact)
    assert a.final_particles.tobytes() == b.final_particles.tobytes()
    if a.particles is not None:
        assert a.particles.tobytes() == b.particles.tobytes()


@pytest.mark.parametrize("air", ["cheap", "full"])
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_compiled_passes_give_the_numpy_paths_bits(scene: str, air: str, monkeypatch) -> None:
    tr = SCENES[scene]()
    fast = simulate(tr, MEDIUM, CANVAS, seed=3, air=air, record_particles=scene == "bent_lift")
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    slow = simulate(tr, MEDIUM, CANVAS, seed=3, air=air, record_particles=scene == "bent_lift")
    assert fast.n_contact.max() > 0  # every scene touches the paper
    _same(fast, slow)


def test_compiled_passes_in_a_batch(monkeypatch) -> None:
    # Trajectories of different lengths and contact histories in one loop (friction, the
    # previous frame's contact set and the z >= 0 projection per trajectory).
    trs = [SCENES["deep_tilted"](), SCENES["press"](), SCENES["straight"]()]
    prm = BrushParams(n_bristles=80, n_particles=24)
    fast = simulate_batch(trs, prm, CANVAS, seed=1)
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    slow = simulate_batch(trs, prm, CANVAS, seed=1)
    for a, b in zip(fast, slow):
        _same(a, b)


def test_contact_pass_on_a_hand_made_state() -> None:
    # Two levels of three bristles: level 1 has one particle below the paper (-> z = 0), one
    # within eps that was in contact before (friction keeps 1/2 of its xy step) and one above.
    Nh = 3
    x = np.zeros((3, 2 * Nh), np.float32)
    x[2] = [5.0, 5.0, 5.0, -0.2, 0.01, 1.0]
    x[0, 3:] = [1.0, 2.0, 3.0]
    x[1, 3:] = [4.0, 6.0, 8.0]
    xp = np.zeros_like(x)
    xp[0, 4], xp[1, 4] = 1.0, 2.0
    was = np.zeros((2, Nh), bool)
    was[1] = [False, True, True]
    xy = kernels.contact_pass(x, xp, was, 1, 1, 1, True, np.float32(0.05), np.float32(0.5), Nh)
    assert x[2, 3] == 0.0 and x[2, 5] == 1.0
    assert (x[0, 4], x[1, 4]) == (1.5, 4.0)  # 1 + 0.5 (2 - 1), 2 + 0.5 (6 - 2)
    assert (x[0, 3], x[1, 3]) == (1.0, 4.0)  # not in contact before: no friction
    assert np.array_equal(xy, np.array([[1.0, 1.5], [4.0, 4.0]], np.float32))
    assert was.tolist() == [[False, False, False], [True, True, False]]


def test_filter_levels_is_scipys_lfilter_bit_for_bit() -> None:
    from scipy.signal import lfilter

    rng = np.random.default_rng(0)
    n, B, P, nk, d = 40, 2, 7, 2, 0.35
    T = rng.standard_normal((n, B, 3, 3, P))
    A1, A2 = rng.standard_normal((B, 3, 3, P)), rng.standard_normal((B, 3, 3, P))
    gain = np.linspace(1.0, 0.4, P)
    A = T.copy()
    kernels.filter_levels(T, A, A1, A2, gain, d, nk)
    assert np.array_equal(A[..., :nk], T[..., :nk])  # levels below nk untouched
    for k in range(nk, P):
        s = gain[k]
        a1, a2 = -(1.0 - s) * (1.0 + d), (1.0 - s) * d
        zi = np.stack([-a1 * A1[..., k] - a2 * A2[..., k], -a2 * A1[..., k]])
        y, _ = lfilter([s], [1.0, a1, a2], T[..., k], axis=0, zi=zi)
        assert y.tobytes() == np.ascontiguousarray(A[..., k]).tobytes()
    # and it is the recursion y_i = s x_i - a1 y_{i-1} - a2 y_{i-2} from y_{-1} = A1, y_{-2} = A2
    k = P - 1
    s = gain[k]
    a1, a2 = -(1.0 - s) * (1.0 + d), (1.0 - s) * d
    y1, y2 = A1[..., k], A2[..., k]
    for i in range(n):
        y = s * T[i, ..., k] - a1 * y1 - a2 * y2
        assert np.allclose(A[i, ..., k], y, rtol=1e-12, atol=1e-12)
        y1, y2 = y, y1


def test_compiled_grid_placement_traces_the_same_outline(monkeypatch) -> None:
    from callibench.sim.section import footprint_outline

    rng = np.random.default_rng(4)
    prm = BrushParams()
    clouds = []
    for n, spread in [(1, 0.1), (2, 0.05), (40, 0.3), (3000, 2.5), (800, 30.0)]:  # the last: a coarser grid
        xy = rng.normal(0.0, spread, (n, 2)) + rng.uniform(-50, 50, 2)
        clouds += [xy.astype(np.float32), np.ascontiguousarray(xy.astype(np.float32).T).T, xy]
    fast = [footprint_outline(c, prm) for c in clouds]
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    for c, a in zip(clouds, fast):
        assert np.array_equal(a, footprint_outline(c, prm))


def _opencv_closed_grid(pts: np.ndarray, H: int, W: int, rd: int, re: int) -> np.ndarray:
    """The reference closed grid: cells of ``pts`` (2, n) marked, then cv2.dilate by the disc of radius
    ``rd`` and cv2.erode by that of ``re`` (none when 0), OpenCV's default borders."""
    import cv2

    from callibench.sim.section import _disc

    occ = np.zeros((H, W), np.uint8)
    kernels.mark_cells(pts, 0.0, 0.0, 1.0, 0, occ)
    ref = cv2.dilate(occ, _disc(rd))
    return cv2.erode(ref, _disc(re)) if re else ref


def test_closed_grid_is_opencvs_dilate_then_erode() -> None:
    # Random sparse grids, the set cells also touching the border (where OpenCV's default
    # borders differ: empty for dilate, full for erode), discs of several radii.
    from callibench.sim.section import _row_spans

    rng = np.random.default_rng(7)
    for _ in range(400):
        H, W = (int(v) for v in rng.integers(1, 40, 2))
        rd, re = int(rng.integers(1, 9)), int(rng.integers(0, 6))
        n = int(rng.integers(1, 60))
        pts = np.stack([rng.uniform(0, W, n), rng.uniform(0, H, n)]).astype(np.float32)
        ref = _opencv_closed_grid(pts, H, W, rd, re)
        got = kernels.closed_grid(pts, 0.0, 0.0, 1.0, 0, H, W, _row_spans(rd), _row_spans(re))
        assert np.array_equal(got, ref), (H, W, rd, re)
    assert kernels.bounds(pts) == tuple(np.float64(v) for v in (*pts.min(axis=1), *pts.max(axis=1)))


# ---------------------------------------------------------------------------- footprint layout


def _polygons() -> list[np.ndarray]:
    """Closed contours of every kind the layout handles: both orientations, self-intersecting,
    repeated vertices, over 128 and over 256 points (numpy's pairwise sums split them), one
    point, two points, all points equal (zero perimeter), integer-valued cells, and C shapes
    opening towards +x whose +x ray from the perimeter centroid crosses no edge."""
    rng = np.random.default_rng(11)
    polys = []
    for i in range(160):
        m = int(rng.choice([3, 5, 8, 9, 17, 64, 129, 130, 257, 600]))
        a = np.sort(rng.uniform(0, 2 * np.pi, m))
        r = rng.uniform(0.05, 6.0) * (1 + 0.35 * rng.standard_normal(m))
        p = np.stack([r * np.cos(a), r * np.sin(a)], -1) + rng.uniform(-60, 60, 2)
        if i % 2:
            p = p[::-1]
        if i % 7 == 0:
            p = np.repeat(p, 2, axis=0)
        if i % 5 == 0:
            p = np.round(p / 0.08) * 0.08 + 0.04
        polys.append(p)
    polys += [np.array([[1.0, 2.0]]), np.array([[0.0, 0.0], [1.0, 0.5]]), np.full((6, 2), 3.25)]
    for width in (0.3, 1.0):  # C shapes: an arc from 40 to 320 degrees, outer then inner edge
        t = np.linspace(np.radians(40), np.radians(320), 60)
        outer = np.stack([np.cos(t), np.sin(t)], -1) * 5.0
        inner = (np.stack([np.cos(t), np.sin(t)], -1) * (5.0 - width))[::-1]
        polys.append(np.concatenate([outer, inner]) + np.array([10.0, -4.0]))
    return polys


def test_compiled_layout_is_canonicalize_contours_bit_for_bit() -> None:
    from callibench.contact import canonicalize_contours
    from callibench.sim.section import canonical_layout

    polys = _polygons()
    pts = np.concatenate(polys)
    m = np.array([len(p) for p in polys])
    P, centre, i_ray, _ = kernels.canon_prepare(pts, np.cumsum(m) - m, m)
    assert (i_ray < 0).sum() >= 2  # the C shapes take the polar-angle fallback
    ref = canonicalize_contours(polys)
    assert canonical_layout(pts, m).tobytes() == ref.tobytes()
    # Contour by contour too (no state carried from one contour to the next but the search gap).
    for k in (0, 7, len(polys) - 1):
        assert canonical_layout(polys[k], [len(polys[k])]).tobytes() == ref[k : k + 1].tobytes()
    with pytest.raises(ValueError, match="non-finite"):
        canonical_layout(np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 0.0]]), [3])
    with pytest.raises(ValueError, match="sum"):
        canonical_layout(pts, m[:-1])


def test_compiled_polar_roll_is_numpys_with_ties_and_wide_angles() -> None:
    from callibench.contact import _roll_to_polar_start

    n = 128
    rng = np.random.default_rng(2)
    out = rng.normal(0, 1, (50, n, 2)) + rng.uniform(-30, 30, (50, 1, 2))
    sym = np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / n  # pairs at +-theta: ties
    out[0] = np.stack([np.cos(sym), np.sin(sym)], -1)
    out[1] = 7.0  # all points at the mean: no roll
    wide = np.radians(np.repeat([60.0, 180.0, 300.0], [43, 42, 43]))  # smallest angle 60 degrees
    out[2] = np.stack([np.cos(wide), np.sin(wide)], -1) * np.linspace(1, 2, n)[:, None]
    out[3, :, 1] = 0.5  # every point on one horizontal line: many angles exactly 0 or pi
    t = np.minimum(np.arange(n), n - np.arange(n)) / 64.0  # a segment there and back: two points
    out[4] = t[:, None] * [1.0, 0.5]  # exactly at the mean (atan2(0, 0) = 0 beats every other angle)
    got = kernels.roll_to_polar_start(out)
    assert got.tobytes() == _roll_to_polar_start(out).tobytes()
    assert np.array_equal(got[1], out[1])


def test_compiled_footprints_are_the_numpy_paths(monkeypatch) -> None:
    from callibench.sim import section

    rng = np.random.default_rng(9)
    prm = BrushParams()
    clouds = []
    for i in range(40):
        n = int(rng.integers(1, 3000))
        kind = i % 5
        if kind == 0:
            xy = rng.normal(0, 1.5, (n, 2))
        elif kind == 1:  # two pieces: the larger one or the hull
            xy = np.concatenate([rng.normal(0, 0.4, (n, 2)), rng.normal(rng.uniform(1.5, 4), 0.4, (n // 3 + 1, 2))])
        elif kind == 2:  # one or two cells
            xy = rng.uniform(0, 0.1, (min(n, 3), 2))
        elif kind == 3:  # wider than 400 cells: a coarser grid
            xy = rng.uniform(0, 40.0, (n, 2))
        else:
            xy = rng.normal(0, 0.8, (n, 2)) * [3.0, 0.5]
        clouds.append((xy + rng.uniform(-60, 60, 2)).astype(np.float32))
    clouds += [c.T.copy().T for c in clouds[:5]]  # strided (n, 2) views, as the simulator's
    fast = section.footprint_contours(clouds, prm)
    pts, m = section._outlines(clouds, prm)
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    outl = [section.footprint_outline(c, prm) for c in clouds]
    assert np.array_equal(pts, np.concatenate(outl)) and m.tolist() == [len(o) for o in outl]
    assert fast.tobytes() == section.footprint_contours(clouds, prm).tobytes()
    monkeypatch.setattr(kernels, "AVAILABLE", True)
    with pytest.raises(ValueError, match="n >= 1"):
        section.footprint_contours([clouds[0], np.zeros((0, 2), np.float32)], prm)


def test_bit_packed_closed_grid_is_opencvs_dilate_then_erode() -> None:
    # The default-grid path of footprint_grid: rows packed in 64-bit words, so widths on both
    # sides of word boundaries (63, 64, 65, 128, ...) and rows of several words.
    from callibench.sim.section import _row_spans

    rng = np.random.default_rng(8)
    widths = [1, 2, 63, 64, 65, 127, 128, 129, 200, 300]
    for i in range(300):
        H = int(rng.integers(1, 90))
        W = widths[i % len(widths)] if i < 100 else int(rng.integers(1, 300))
        rd, re = int(rng.integers(1, 9)), int(rng.integers(0, 6))
        n = int(rng.integers(1, 400))
        pts = np.stack([rng.uniform(0, W, n), rng.uniform(0, H, n)]).astype(np.float32)
        ref = _opencv_closed_grid(pts, H, W, rd, re)
        got = kernels._closed_grid_bits_c(pts, 0.0, 0.0, 1.0, 0, H, W, _row_spans(rd), _row_spans(re))
        assert np.array_equal(got, ref), (H, W, rd, re)
