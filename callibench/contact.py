"""Contact states C_t = (c_t, mu_t, sigma_t, F_t): the brush-paper contact cross-section
of one frame in the paper's Fourier representation (Sec. III-D.1).

Shared by the particle simulator (``callibench.sim``, which produces the targets) and the
neural surrogate (``callibench.forward``, which predicts them). Pure numpy; no import of
either package.

Fixed layout (every producer and consumer relies on it):

* A contour is ``N_POINTS = 128`` points (x, y) in mm in the paper frame, closed
  implicitly (point 127 connects back to point 0), resampled at equal arc length,
  running counter-clockwise, starting at the point whose polar angle about the centroid
  is nearest 0 (the +x direction from the centroid).
* ``mu`` (2,) mm is the centroid, the mean of the 128 points (the DFT's DC term).
* ``sigma`` mm is the RMS radius, sqrt(mean |p_i - mu|^2).
* The centred, scale-normalised contour z_i = ((x_i - mu_x) + 1j (y_i - mu_y)) / sigma
  has Fourier coefficients c_k = (1/128) sum_i z_i exp(-2 pi 1j k i / 128) (numpy's FFT
  divided by 128, so that z_i = sum_k c_k exp(+2 pi 1j k i / 128)). Keeping 16 positive
  and 16 negative frequencies gives
  ``F = [Re c_1..c_16, Re c_-1..c_-16, Im c_1..c_16, Im c_-1..c_-16]`` in R^64.
  Since sum_{k != 0} |c_k|^2 = 1 for the full spectrum, |F| <= 1.
* ``c`` is the contact probability in [0, 1] (the simulator's targets are 0 or 1).
* Packed per frame as ``STATE_DIM = 68`` numbers: [c, mu_x, mu_y, sigma, F_0..F_63].

Decoding is an inverse FFT of the 32 kept coefficients back to 128 points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "N_POINTS",
    "N_FREQ",
    "F_DIM",
    "STATE_DIM",
    "ContactStates",
    "canonicalize_contour",
    "canonicalize_contours",
    "encode_contour",
    "encode_canonical",
    "decode_contour",
    "fourier_encode_normalized",
    "fourier_decode_normalized",
    "resample_closed",
    "signed_area",
]

N_POINTS = 128
N_FREQ = 16
F_DIM = 4 * N_FREQ
STATE_DIM = 4 + F_DIM

# FFT bin indices in the F layout order: +1..+16 then -1..-16.
_BINS = np.concatenate([np.arange(1, N_FREQ + 1), -np.arange(1, N_FREQ + 1)]) % N_POINTS


def _next(a: np.ndarray) -> np.ndarray:
    """a[(i + 1) % M] along axis -2 of (..., M, 2) (np.roll without its generic overhead)."""
    return np.concatenate([a[..., 1:, :], a[..., :1, :]], axis=-2)


def signed_area(points: np.ndarray) -> np.ndarray:
    """Shoelace signed area (...,) in mm^2 of closed polygons (..., M, 2); > 0 when counter-clockwise."""
    p = np.asarray(points, dtype=np.float64)
    q = _next(p)
    return 0.5 * np.sum(p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1], axis=-1)


def resample_closed(points: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """Resample a closed polygon (M, 2) to ``n`` points at equal arc length, starting at point 0.

    The polygon is closed implicitly (last point joins the first). A polygon of zero
    perimeter returns ``n`` copies of its first point.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise ValueError(f"contour must have shape (M, 2) in mm with M >= 1, got {p.shape}")
    closed = np.concatenate([p, p[:1]], axis=0)
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0.0:
        return np.repeat(p[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0])
    s_k, c_k = s[keep], closed[keep]
    target = np.arange(n) * (total / n)
    return np.stack([np.interp(target, s_k, c_k[:, 0]), np.interp(target, s_k, c_k[:, 1])], axis=-1)


def _ray_start_index(p: np.ndarray, centre: np.ndarray) -> tuple[int, float]:
    """Where the ray from ``centre`` along +x first leaves the closed polygon ``p`` (M, 2):
    (edge index i, fraction f along edge i -> i+1). Falls back to the vertex of smallest
    |polar angle| when no edge crosses the ray (centre outside a strongly concave shape)."""
    d = p - centre
    q = _next(d)
    # Edges that cross the +x half-line y = 0, x > 0.
    crosses = (d[:, 1] < 0) & (q[:, 1] >= 0) | (d[:, 1] >= 0) & (q[:, 1] < 0)
    dy = q[:, 1] - d[:, 1]
    f = np.where(crosses, -d[:, 1] / np.where(dy == 0, 1.0, dy), 0.0)
    xc = d[:, 0] + f * (q[:, 0] - d[:, 0])
    ok = crosses & (xc > 0)
    if np.any(ok):
        # The farthest crossing is on the outer boundary for any shape.
        i = int(np.flatnonzero(ok)[np.argmax(xc[ok])])
        return i, float(f[i])
    ang = np.abs(np.arctan2(d[:, 1], d[:, 0]))
    return int(np.argmin(ang)), 0.0


def canonicalize_contour(points: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """A closed contour (M, 2) in mm, any orientation and start -> the fixed layout (n, 2):
    counter-clockwise, equal arc length, starting at the point whose polar angle about
    the centroid is nearest 0.

    The start is placed where the ray from the perimeter centroid along +x leaves the
    polygon, then the contour is resampled from there and finally rolled
    so that point 0 is the sample of smallest |polar angle| about the mean of the n points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise ValueError(f"contour must have shape (M, 2) in mm with M >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("contour has non-finite points")
    if signed_area(p) < 0:
        p = p[::-1]
    # Perimeter centroid: the limit of the mean of equal-arc-length samples.
    q = _next(p)
    seg = np.linalg.norm(q - p, axis=-1)
    total = seg.sum()
    centre = ((p + q) * 0.5 * seg[:, None]).sum(axis=0) / total if total > 0 else p.mean(axis=0)
    i, f = _ray_start_index(p, centre)
    start = p[i] + f * (q[i] - p[i])
    rolled = np.concatenate([start[None], p[i + 1 :], p[: i + 1]], axis=0)
    out = resample_closed(rolled, n)
    d = out - out.mean(axis=0)
    if np.any(np.abs(d) > 0):
        k = int(np.argmin(np.abs(np.arctan2(d[:, 1], d[:, 0]))))
        if k:
            out = np.concatenate([out[k:], out[:k]], axis=0)
    return out


def _first_where(mask: np.ndarray, cid: np.ndarray, local: np.ndarray, n_groups: int) -> np.ndarray:
    """Per group of a ragged array, the local index of the first True in ``mask`` (-1 if none)."""
    big = np.iinfo(np.int64).max
    first = np.full(n_groups, big, dtype=np.int64)
    np.minimum.at(first, cid[mask], local[mask])
    return np.where(first == big, -1, first)


def canonicalize_contours(contours: list[np.ndarray] | tuple[np.ndarray, ...], n: int = N_POINTS) -> np.ndarray:
    """Many closed contours (M_i, 2) mm -> the fixed layout (len, n, 2) at once.

    The same result as stacking :func:`canonicalize_contour` of each contour (to float
    rounding: the resampling is an interpolation over all contours at once), without a
    Python loop per contour: the contours are concatenated into one ragged array and every
    step (orientation, perimeter centroid, start ray, equal-arc-length resampling, final
    roll) works on all of them together. Raises ValueError naming the first bad contour.
    """
    arrs = [np.asarray(c, dtype=np.float64) for c in contours]
    if not arrs:
        return np.zeros((0, n, 2))
    for j, p in enumerate(arrs):
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
            raise ValueError(f"contour {j} must have shape (M, 2) in mm with M >= 1, got {p.shape}")
    C = len(arrs)
    m = np.array([len(p) for p in arrs], dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(m)[:-1]])
    pts = np.concatenate(arrs, axis=0)
    if not np.all(np.isfinite(pts)):
        bad = int(np.searchsorted(np.cumsum(m), int(np.argmax(~np.all(np.isfinite(pts), axis=-1))), side="right"))
        raise ValueError(f"contour {bad} has non-finite points")
    cid = np.repeat(np.arange(C), m)
    local = np.arange(len(pts)) - start[cid]
    nxt = start[cid] + (local + 1) % m[cid]
    # 1. Counter-clockwise: reverse the contours of negative shoelace area.
    cross = pts[:, 0] * pts[nxt, 1] - pts[nxt, 0] * pts[:, 1]
    area = 0.5 * np.add.reduceat(cross, start)
    rev = (area < 0)[cid]
    pts = pts[np.where(rev, start[cid] + m[cid] - 1 - local, start[cid] + local)]
    q = pts[nxt]
    # 2. Perimeter centroid (|q - p| as sqrt(dx dx + dy dy): the same sum as over the length-2 axis).
    dqp = q - pts
    seg = np.sqrt(dqp[:, 0] * dqp[:, 0] + dqp[:, 1] * dqp[:, 1])
    total = np.add.reduceat(seg, start)
    wsum = np.stack([np.add.reduceat((pts[:, c] + q[:, c]) * 0.5 * seg, start) for c in range(2)], axis=-1)
    mean = np.stack([np.add.reduceat(pts[:, c], start) for c in range(2)], axis=-1) / m[:, None]
    centre = np.where((total > 0)[:, None], wsum / np.where(total > 0, total, 1.0)[:, None], mean)
    # 3. Where the +x ray from the centre leaves the polygon (farthest crossing), else the
    # vertex of smallest |polar angle|.
    d = pts - centre[cid]
    dq = q - centre[cid]
    crosses = (d[:, 1] < 0) & (dq[:, 1] >= 0) | (d[:, 1] >= 0) & (dq[:, 1] < 0)
    dy = dq[:, 1] - d[:, 1]
    f = np.where(crosses, -d[:, 1] / np.where(dy == 0, 1.0, dy), 0.0)
    xc = d[:, 0] + f * (dq[:, 0] - d[:, 0])
    ok = crosses & (xc > 0)
    best = np.full(C, -np.inf)
    np.maximum.at(best, cid[ok], xc[ok])
    i_ray = _first_where(ok & (xc == best[cid]), cid, local, C)
    ang = np.abs(np.arctan2(d[:, 1], d[:, 0]))
    amin = np.full(C, np.inf)
    np.minimum.at(amin, cid, ang)
    i_ang = _first_where(ang == amin[cid], cid, local, C)
    has_ray = i_ray >= 0
    i0 = np.where(has_ray, i_ray, i_ang)
    f0 = np.where(has_ray, f[start + np.maximum(i_ray, 0)], 0.0)
    a, b = pts[start + i0], q[start + i0]
    first = a + f0[:, None] * (b - a)
    # 4. The rolled, closed polygon [first, p[i+1], ..., p[i], first] of m + 2 points each.
    m2 = m + 2
    s2 = np.concatenate([[0], np.cumsum(m2)[:-1]])
    cid2 = np.repeat(np.arange(C), m2)
    r = np.arange(int(m2.sum())) - s2[cid2]
    src = start[cid2] + (i0[cid2] + r) % m[cid2]
    ring = pts[src]
    ends = (r == 0) | (r == m2[cid2] - 1)
    ring[ends] = first[cid2[ends]]
    # 5. Equal arc length resampling (np.interp's arithmetic, one search over all contours).
    dr = ring[1:] - ring[:-1]
    step = np.empty(len(ring))
    step[0] = 0.0
    np.sqrt(dr[:, 0] * dr[:, 0] + dr[:, 1] * dr[:, 1], out=step[1:])
    step[s2] = 0.0  # no step into a contour's first point
    # Each contour's own running sum (a padded row each, summed in the order np.cumsum of one
    # contour would use), not one running sum over all contours.
    pad = np.zeros((C, int(m2.max())))
    pad[cid2, r] = step
    s_loc = np.cumsum(pad, axis=1)[cid2, r]
    per = s_loc[s2 + m2 - 1]  # perimeter of each rolled ring
    keep = (r == 0) | (step > 0)
    ks, kc, kcid = s_loc[keep], ring[keep], cid2[keep]
    gap = np.concatenate([[0.0], np.cumsum(per + 1.0)[:-1]])
    target = np.arange(n)[None, :] * (per / n)[:, None]  # (C, n) local arc length
    j = np.searchsorted(ks + gap[kcid], (target + gap[:, None]).ravel(), side="right") - 1
    j = np.clip(j, 0, len(ks) - 2).reshape(C, n)
    # Stay within the contour (a target at its own start may land on the previous knot).
    lo_k = np.searchsorted(kcid, np.arange(C))
    hi_k = np.searchsorted(kcid, np.arange(C), side="right") - 1
    j = np.clip(j, lo_k[:, None], np.maximum(hi_k[:, None] - 1, lo_k[:, None]))
    x0, x1 = ks[j], ks[np.minimum(j + 1, len(ks) - 1)]
    same = kcid[np.minimum(j + 1, len(ks) - 1)] == kcid[j]
    live = (same & (x1 > x0))[..., None]
    y0, y1 = kc[j], kc[np.minimum(j + 1, len(ks) - 1)]
    slope = (y1 - y0) / np.where(live[..., 0], x1 - x0, 1.0)[..., None]
    slope[~live[..., 0]] = 0.0
    out = slope * (target - x0)[..., None] + y0
    out[per <= 0.0] = pts[start[per <= 0.0]][:, None, :]
    return _roll_to_polar_start(out)


def _roll_to_polar_start(out: np.ndarray) -> np.ndarray:
    """Step 6 of :func:`canonicalize_contours`: resampled contours (C, n, 2) mm rolled so that
    point 0 has the smallest |polar angle| about the mean of the n points (unrolled where all
    points coincide)."""
    C, n = out.shape[:2]
    dd = out - out.mean(axis=1, keepdims=True)
    k = np.argmin(np.abs(np.arctan2(dd[..., 1], dd[..., 0])), axis=1)
    k[~np.any(np.abs(dd) > 0, axis=(1, 2))] = 0
    idx = (np.arange(n)[None, :] + k[:, None]) % n + (np.arange(C) * n)[:, None]
    return out.reshape(C * n, 2)[idx.ravel()].reshape(C, n, 2)


def fourier_encode_normalized(z: np.ndarray) -> np.ndarray:
    """Centred, scale-normalised contours (..., 128, 2) -> F (..., 64) in the fixed layout."""
    z = np.asarray(z, dtype=np.float64)
    if z.shape[-2:] != (N_POINTS, 2):
        raise ValueError(f"normalised contours must have shape (..., {N_POINTS}, 2), got {z.shape}")
    c = np.fft.fft(z[..., 0] + 1j * z[..., 1], axis=-1) / N_POINTS
    kept = c[..., _BINS]
    return np.concatenate([kept.real, kept.imag], axis=-1)


def fourier_decode_normalized(F: np.ndarray) -> np.ndarray:
    """F (..., 64) -> centred, scale-normalised contours (..., 128, 2) by inverse FFT."""
    F = np.asarray(F, dtype=np.float64)
    if F.shape[-1] != F_DIM:
        raise ValueError(f"F must have a last axis of length {F_DIM}, got shape {F.shape}")
    spec = np.zeros(F.shape[:-1] + (N_POINTS,), dtype=np.complex128)
    spec[..., _BINS] = F[..., : 2 * N_FREQ] + 1j * F[..., 2 * N_FREQ :]
    z = np.fft.ifft(spec, axis=-1) * N_POINTS
    return np.stack([z.real, z.imag], axis=-1)


def encode_contour(contour: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed contours (..., M, 2) in mm -> (mu (..., 2) mm, sigma (...,) mm, F (..., 64)).

    Each contour is first brought to the fixed layout (:func:`canonicalize_contour`). A
    contour that is a single point has sigma = 0 and F = 0.
    """
    c = np.asarray(contour, dtype=np.float64)
    if c.ndim < 2 or c.shape[-1] != 2:
        raise ValueError(f"contour must have shape (..., M, 2) in mm, got {c.shape}")
    lead = c.shape[:-2]
    flat = c.reshape((-1,) + c.shape[-2:])
    canon = np.stack([canonicalize_contour(x) for x in flat]) if len(flat) else np.zeros((0, N_POINTS, 2))
    mu, sigma, F = encode_canonical(canon)
    return mu.reshape(lead + (2,)), sigma.reshape(lead), F.reshape(lead + (F_DIM,))


def decode_contour(mu: np.ndarray, sigma: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(mu (..., 2) mm, sigma (...,) mm, F (..., 64)) -> contours (..., 128, 2) in mm."""
    mu = np.asarray(mu, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    z = fourier_decode_normalized(F)
    return mu[..., None, :] + sigma[..., None, None] * z


@dataclass
class ContactStates:
    """Contact states of T frames.

    Attributes:
        c: (T,) contact probability in [0, 1] (simulator targets: 1 = contact, 0 = none).
        mu: (T, 2) contour centroid in mm, paper frame; 0 where c = 0.
        sigma: (T,) RMS radius of the contour in mm; 0 where c = 0.
        F: (T, 64) Fourier shape coefficients in the fixed layout; 0 where c = 0.
    """

    c: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    F: np.ndarray

    def __post_init__(self) -> None:
        self.c = np.asarray(self.c, dtype=np.float64)
        self.mu = np.asarray(self.mu, dtype=np.float64)
        self.sigma = np.asarray(self.sigma, dtype=np.float64)
        self.F = np.asarray(self.F, dtype=np.float64)
        T = self.c.shape[0] if self.c.ndim == 1 else -1
        if self.c.ndim != 1 or self.mu.shape != (T, 2) or self.sigma.shape != (T,) or self.F.shape != (T, F_DIM):
            raise ValueError(
                f"ContactStates needs c (T,), mu (T, 2), sigma (T,), F (T, {F_DIM}); got "
                f"{self.c.shape}, {self.mu.shape}, {self.sigma.shape}, {self.F.shape}"
            )

    def __len__(self) -> int:
        return int(self.c.shape[0])

    @classmethod
    def empty(cls, T: int) -> "ContactStates":
        """T frames without contact."""
        return cls(np.zeros(T), np.zeros((T, 2)), np.zeros(T), np.zeros((T, F_DIM)))

    def to_array(self) -> np.ndarray:
        """Packed (T, 68): [c, mu_x, mu_y, sigma, F_0..F_63] per frame."""
        return np.concatenate([self.c[:, None], self.mu, self.sigma[:, None], self.F], axis=-1)

    @classmethod
    def from_array(cls, a: np.ndarray) -> "ContactStates":
        """Inverse of :meth:`to_array`; ``a`` is (T, 68)."""
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != STATE_DIM:
            raise ValueError(f"packed contact states must have shape (T, {STATE_DIM}), got {a.shape}")
        return cls(a[:, 0], a[:, 1:3], a[:, 3], a[:, 4:])

    def contours(self, threshold: float = 0.5) -> np.ndarray:
        """Decoded contours (T, 128, 2) in mm; NaN for frames with c < ``threshold``."""
        out = decode_contour(self.mu, self.sigma, self.F)
        out[self.c < threshold] = np.nan
        return out


def encode_canonical(canon: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`encode_contour` for contours (..., 128, 2) already in the fixed layout
    (e.g. from :func:`canonicalize_contour`); vectorised, no per-contour work."""
    canon = np.asarray(canon, dtype=np.float64)
    if canon.shape[-2:] != (N_POINTS, 2):
        raise ValueError(f"canonical contours must have shape (..., {N_POINTS}, 2), got {canon.shape}")
    mu = canon.mean(axis=-2)
    d = canon - mu[..., None, :]
    sigma = np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=-1))
    safe = np.where(sigma > 1e-12, sigma, 1.0)
    F = fourier_encode_normalized(d / safe[..., None, None])
    F[sigma <= 1e-12] = 0.0
    return mu, sigma, F
