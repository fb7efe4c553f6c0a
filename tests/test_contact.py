"""Contact states: Fourier encode/decode and the fixed contour layout."""

from __future__ import annotations

import numpy as np
import pytest

from callibench.contact import (
    F_DIM,
    N_POINTS,
    STATE_DIM,
    ContactStates,
    canonicalize_contour,
    decode_contour,
    encode_canonical,
    encode_contour,
    fourier_decode_normalized,
    fourier_encode_normalized,
    signed_area,
)


def superellipse(a: float, b: float, n: float, centre=(0.0, 0.0), rot: float = 0.0, m: int = 300, phase: float = 0.0) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, m, endpoint=False) + phase
    c, s = np.cos(th), np.sin(th)
    x = a * np.sign(c) * np.abs(c) ** (2.0 / n)
    y = b * np.sign(s) * np.abs(s) ** (2.0 / n)
    cr, sr = np.cos(rot), np.sin(rot)
    return np.stack([cr * x - sr * y, sr * x + cr * y], axis=-1) + np.asarray(centre)


SHAPES = [
    ("circle", superellipse(2.0, 2.0, 2.0)),
    ("ellipse", superellipse(3.0, 1.0, 2.0, centre=(40.0, 30.0), rot=0.4)),
    # Aspect 4 is about the limit of 16 + 16 harmonics at 1 %: aspect 5 gives 1.2 %, 6 gives 1.7 %.
    ("long ellipse", superellipse(3.6, 0.9, 2.0, centre=(10.0, 70.0), rot=-1.1)),
    ("superellipse n=3", superellipse(2.5, 1.5, 3.0, centre=(5.0, -2.0), rot=0.2)),
    ("superellipse n=4", superellipse(1.5, 1.5, 4.0, centre=(60.0, 60.0), rot=0.7)),
]


@pytest.mark.parametrize("name,shape", SHAPES)
@pytest.mark.parametrize("reverse", [False, True])
def test_roundtrip_smooth_shapes_within_one_percent_of_scale(name: str, shape: np.ndarray, reverse: bool) -> None:
    pts = shape[::-1] if reverse else shape
    mu, sigma, F = encode_contour(pts)
    assert F.shape == (F_DIM,) and mu.shape == (2,) and np.ndim(sigma) == 0
    canon = canonicalize_contour(pts)
    dec = decode_contour(mu, sigma, F)
    assert dec.shape == (N_POINTS, 2)
    err = np.linalg.norm(dec - canon, axis=-1).max()
    assert err < 0.01 * sigma, f"{name}: max error {err / sigma:.4%} of sigma"


@pytest.mark.parametrize("name,shape", SHAPES)
def test_layout_ccw_start_angle_sigma(name: str, shape: np.ndarray) -> None:
    for pts in (shape, shape[::-1], np.roll(shape, 77, axis=0)):
        c = canonicalize_contour(pts)
        assert c.shape == (N_POINTS, 2)
        assert signed_area(c) > 0  # counter-clockwise
        mu = c.mean(axis=0)
        ang = np.arctan2(c[:, 1] - mu[1], c[:, 0] - mu[0])
        assert np.argmin(np.abs(ang)) == 0
        assert abs(ang[0]) < 1e-6  # placed on the +x ray, not just the nearest sample
        seg = np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=-1)
        assert seg.std() / seg.mean() < 0.02  # equal arc length
        m2, s2, _ = encode_contour(pts)
        assert np.allclose(m2, mu)
        assert s2 == pytest.approx(np.sqrt(np.mean(np.sum((c - mu) ** 2, axis=-1))))


def test_start_point_and_orientation_do_not_change_the_code() -> None:
    shape = SHAPES[1][1]
    codes = [encode_contour(p)[2] for p in (shape, shape[::-1], np.roll(shape, 123, axis=0))]
    for F in codes[1:]:
        assert np.allclose(F, codes[0], atol=2e-3)


def test_coefficient_layout_matches_numpy_fft() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(size=(N_POINTS, 2))
    F = fourier_encode_normalized(z)
    c = np.fft.fft(z[:, 0] + 1j * z[:, 1]) / N_POINTS
    k = np.arange(1, 17)
    assert np.allclose(F[0:16], c[k].real)
    assert np.allclose(F[16:32], c[-k].real)
    assert np.allclose(F[32:48], c[k].imag)
    assert np.allclose(F[48:64], c[-k].imag)
    # An ellipse's energy is in c_1 (counter-clockwise circle) and c_-1.
    circle = np.stack([np.cos(2 * np.pi * np.arange(N_POINTS) / N_POINTS), np.sin(2 * np.pi * np.arange(N_POINTS) / N_POINTS)], -1)
    Fc = fourier_encode_normalized(circle)
    assert Fc[0] == pytest.approx(1.0) and np.allclose(np.delete(Fc, 0), 0.0, atol=1e-12)


def test_batched_shapes() -> None:
    shapes = np.stack([SHAPES[1][1], SHAPES[3][1]])[None]  # (1, 2, M, 2)
    mu, sigma, F = encode_contour(shapes)
    assert mu.shape == (1, 2, 2) and sigma.shape == (1, 2) and F.shape == (1, 2, F_DIM)
    dec = decode_contour(mu, sigma, F)
    assert dec.shape == (1, 2, N_POINTS, 2)
    assert fourier_decode_normalized(F).shape == (1, 2, N_POINTS, 2)
    canon = np.stack([canonicalize_contour(s) for s in shapes[0]])
    m2, s2, F2 = encode_canonical(canon)
    assert np.allclose(m2, mu[0]) and np.allclose(s2, sigma[0]) and np.allclose(F2, F[0])


def test_degenerate_point_contour() -> None:
    mu, sigma, F = encode_contour(np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]))
    assert np.allclose(mu, [1.0, 2.0]) and sigma == 0.0 and np.all(F == 0.0)
    assert np.allclose(decode_contour(mu, sigma, F), [1.0, 2.0])


def test_bad_contours() -> None:
    with pytest.raises(ValueError, match="shape"):
        canonicalize_contour(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        canonicalize_contour(np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="64"):
        decode_contour(np.zeros(2), 1.0, np.zeros(63))


def test_contact_states_pack_unpack() -> None:
    T = 5
    rng = np.random.default_rng(0)
    cs = ContactStates(
        c=np.array([0, 1, 1, 0, 1.0]), mu=rng.normal(size=(T, 2)), sigma=rng.random(T), F=rng.normal(size=(T, F_DIM))
    )
    a = cs.to_array()
    assert a.shape == (T, STATE_DIM)
    back = ContactStates.from_array(a)
    for f in ("c", "mu", "sigma", "F"):
        assert np.array_equal(getattr(back, f), getattr(cs, f))
    cont = cs.contours()
    assert cont.shape == (T, N_POINTS, 2)
    assert np.all(np.isnan(cont[[0, 3]])) and np.all(np.isfinite(cont[[1, 2, 4]]))
    assert len(ContactStates.empty(3)) == 3
    with pytest.raises(ValueError):
        ContactStates(np.zeros(3), np.zeros((3, 2)), np.zeros(3), np.zeros((3, 60)))


def test_batched_canonicalize_equals_one_by_one() -> None:
    from callibench.contact import canonicalize_contours

    rng = np.random.default_rng(0)
    shapes = [s for _, s in SHAPES] + [s[::-1] for _, s in SHAPES] + [np.roll(SHAPES[1][1], 41, axis=0)]
    for i in range(200):
        m = int(rng.integers(1, 60))
        kind = i % 5
        if kind == 0:  # star-shaped, any start
            th = np.sort(rng.uniform(0, 2 * np.pi, m))
            r = rng.uniform(0.5, 3, m)
            c = np.stack([r * np.cos(th), r * np.sin(th)], -1) + rng.normal(0, 50, 2)
        elif kind == 1:  # self-intersecting scribble
            c = rng.normal(0, 2, (m, 2))
        elif kind == 2:  # zero perimeter
            c = np.repeat(rng.normal(0, 2, (1, 2)), m, 0)
        elif kind == 3:  # repeated and collinear points
            c = np.round(rng.normal(0, 3, (m, 2)) * 4) / 4
        else:  # clockwise circle
            th = np.linspace(0, 2 * np.pi, m, endpoint=False)
            c = np.stack([np.cos(th), np.sin(th)], -1)[::-1] * 2 + 10
        shapes.append(c)
    one = np.stack([canonicalize_contour(s) for s in shapes])
    many = canonicalize_contours(shapes)
    assert many.shape == (len(shapes), N_POINTS, 2)
    assert np.abs(many - one).max() < 1e-9
    assert canonicalize_contours([]).shape == (0, N_POINTS, 2)
    with pytest.raises(ValueError, match="contour 1 has non-finite"):
        canonicalize_contours([shapes[0], np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 0.0]])])
    with pytest.raises(ValueError, match="contour 0 must have shape"):
        canonicalize_contours([np.zeros((4, 3))])
