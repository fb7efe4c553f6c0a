"""Compiled per-frame passes of the fast particle loop (optional: numba).

Two passes of :func:`callibench.sim.simulator._run_particles` touch every integrated particle
once per frame with a handful of float32 operations each; in numpy each operation is its own
call and its own sweep over the arrays. Compiled with numba (``pip install callibench[fast]``)
they are one sweep each, with the same float32 operations in the same order element by element
(no fast-math, so no fused multiply-adds or reassociation), so the simulator gives the same bits
with or without them (``tests/test_sim_kernels.py``):

* :func:`integrate`: the targets p_t + R_t rest_k, the explicit integration and the alignment
  projection (eq. 3) of the free columns, the rigid root placement, and per level the lowest
  height and the count of particles within the contact tolerance;
* :func:`contact_pass`: the paper constraint z >= 0, the contact set, friction and the contact
  particles' xy of one trajectory;
* :func:`filter_levels`: the closed-form air's per-level IIR filter of the affine coefficients
  (:mod:`callibench.sim.air`), scipy's ``lfilter`` arithmetic without a call per level;
* :func:`mark_cells`: a footprint's occupancy grid from its contact particles
  (:mod:`callibench.sim.section`);
* :func:`bounds` and :func:`closed_grid`: a footprint's bounding box, and its occupancy grid
  marked, dilated and eroded in one call (OpenCV's ``dilate``/``erode`` results on a binary
  grid, the same cells, without two library calls and their temporaries per frame).

Without numba (or with ``CALLIBENCH_NUMBA=0``) :data:`AVAILABLE` is False and the simulator
runs its numpy path. The first call compiles (a few seconds), cached beside this module.

Arrays are the simulator's level-major state: (B, 3, N_p * N_h) float32, particle k of
bristle n at column k * N_h + n; heights in mm.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["AVAILABLE", "integrate", "contact_pass", "filter_levels", "mark_cells", "bounds", "closed_grid"]

try:  # pragma: no cover - depends on the environment
    import numba
except ImportError:  # pragma: no cover
    numba = None

#: True when numba is importable and not disabled by ``CALLIBENCH_NUMBA=0``.
AVAILABLE = numba is not None and os.environ.get("CALLIBENCH_NUMBA", "1") != "0"


def _integrate(cur, new, rrest, p, gain_free, damping, c0, F, place_roots, lv0, Nh, eps, zmin, n_low, n_pred,
               levels):  # pragma: no cover
    B, _, M = cur.shape
    P = M // Nh
    g = gain_free[c0 - F :]
    for b in range(B):
        for c in range(3):
            pc = p[b, c]
            xc, xn, rr = cur[b, c, c0:], new[b, c, c0:], rrest[b, c, c0:]
            for j in range(M - c0):
                tg = rr[j] + pc
                d = xc[j] - xn[j]  # new holds x_prev until written
                xh = d * damping
                xh = xh + xc[j]
                e = tg - xh
                e = e * g[j]
                xn[j] = xh + e
            if place_roots:
                xr, rr0 = new[b, c, :F], rrest[b, c, :F]
                for j in range(F):
                    xr[j] = rr0[j] + pc
        for k in range(lv0, P):
            z = new[b, 2, k * Nh : (k + 1) * Nh]
            lo = z[0]
            cnt = 0
            for m in range(Nh):
                if z[m] < lo:
                    lo = z[m]
                if z[m] <= eps:
                    cnt += 1
            zmin[b, k] = lo
            n_low[b, k] = cnt
    # Over the batch: the first level within eps of the paper and the first below it.
    k_low, k_neg = P, P
    for k in range(lv0, P):
        for b in range(B):
            if k_low == P and zmin[b, k] <= eps:
                k_low = k
            if k_neg == P and zmin[b, k] < 0.0:
                k_neg = k
    for b in range(B):
        cnt = 0
        for k in range(k_low, P):
            cnt += n_low[b, k]
        n_pred[b] = cnt
    levels[0], levels[1] = k_low, k_neg


def _contact_pass(x, xp, was, kz, kc, was_from, friction, eps, keep, Nh):  # pragma: no cover
    M = x.shape[1]
    P = M // Nh
    z = x[2]
    for i in range(kz * Nh, M):
        if z[i] < 0.0:
            z[i] = 0.0
    for k in range(min(was_from, kc), kc):
        for m in range(Nh):
            was[k, m] = False
    n = 0
    for k in range(kc, P):
        o = k * Nh
        w = was[k]
        for m in range(Nh):
            i = o + m
            now = z[i] <= eps
            if now:
                n += 1
                if friction and w[m]:
                    for c in range(2):
                        d = x[c, i] - xp[c, i]
                        d = keep * d
                        x[c, i] = xp[c, i] + d
            w[m] = now
    out = np.empty((2, n), dtype=np.float32)
    j = 0
    for i in range(kc * Nh, M):
        if z[i] <= eps:
            out[0, j] = x[0, i]
            out[1, j] = x[1, i]
            j += 1
    return out


def _filter_levels(T, A, A1, A2, gain, d, nk):  # pragma: no cover
    n, B, _, _, P = T.shape
    s = gain[nk:].copy()
    a1 = -(1.0 - s) * (1.0 + d)
    a2 = (1.0 - s) * d
    # Direct form II transposed state of every series (b, i, j, level), levels innermost
    # (contiguous, independent: the frames' dependency chains run side by side).
    z0 = np.empty((B, 3, 3, P - nk))
    z1 = np.empty((B, 3, 3, P - nk))
    for b in range(B):
        for i in range(3):
            for j in range(3):
                for k in range(P - nk):
                    z0[b, i, j, k] = -a1[k] * A1[b, i, j, nk + k] - a2[k] * A2[b, i, j, nk + k]
                    z1[b, i, j, k] = -a2[k] * A1[b, i, j, nk + k]
    for t in range(n):
        for b in range(B):
            for i in range(3):
                for j in range(3):
                    x_, y_ = T[t, b, i, j, nk:], A[t, b, i, j, nk:]
                    w0, w1 = z0[b, i, j], z1[b, i, j]
                    for k in range(P - nk):
                        x = x_[k]
                        y = w0[k] + s[k] * x
                        # scipy's direct form II transposed with b = (s, 0, 0), a = (1, a1, a2).
                        w0[k] = w1[k] + x * 0.0 - y * a1[k]
                        w1[k] = x * 0.0 - y * a2[k]
                        y_[k] = y


def _mark_cells(c, lo0, lo1, inv, margin, occ):  # pragma: no cover
    for i in range(c.shape[1]):
        ix = np.intp((np.float64(c[0, i]) - lo0) * inv)
        iy = np.intp((np.float64(c[1, i]) - lo1) * inv)
        # The cells are >= 0 (points >= lo): unsigned indices skip the wrap-around test.
        occ[np.uint64(iy + margin), np.uint64(ix + margin)] = 255


def _bounds(c):  # pragma: no cover
    lo0, lo1, hi0, hi1 = c[0, 0], c[1, 0], c[0, 0], c[1, 0]
    for i in range(1, c.shape[1]):
        x, y = c[0, i], c[1, i]
        if x < lo0:
            lo0 = x
        if x > hi0:
            hi0 = x
        if y < lo1:
            lo1 = y
        if y > hi1:
            hi1 = y
    return np.float64(lo0), np.float64(lo1), np.float64(hi0), np.float64(hi1)


def _row_runs(g, a_max, pad, both):  # pragma: no cover
    """Horizontal runs of g (H, W) uint8 (0 / 255): r[a, y, a_max + x] is the OR (``both`` False)
    or the AND (True) of g[y, x - a .. x + a], a = 0..a_max, cells beyond the grid's columns
    taken as ``pad``. Returns r (a_max + 1, H, W + 2 a_max)."""
    H, W = g.shape
    Wp = W + 2 * a_max
    r = np.full((a_max + 1, H, Wp), pad, dtype=np.uint8)
    r[0, :, a_max : a_max + W] = g
    base = r[0]
    for a in range(1, a_max + 1):
        prev, cur = r[a - 1], r[a]
        for y in range(H):
            # Unsigned indices: no negative-index wrap-around test, so the loops vectorise.
            b, p, q = base[y], prev[y], cur[y]
            o, lft, rgt = np.uint64(a_max), np.uint64(a_max - a), np.uint64(a_max + a)
            if both:
                for x in range(W):
                    u = np.uint64(x)
                    q[o + u] = p[o + u] & b[lft + u] & b[rgt + u]
            else:
                for x in range(W):
                    u = np.uint64(x)
                    q[o + u] = p[o + u] | b[lft + u] | b[rgt + u]
    return r


def _closed_grid(c, lo0, lo1, inv, margin, H, W, a_dil, a_ero):  # pragma: no cover
    occ = np.zeros((H, W), dtype=np.uint8)
    _mark_cells(c, lo0, lo1, inv, margin, occ)
    # Dilation by a disc whose row k (dy = k - R) spans columns -a[k]..a[k]: the OR over its
    # rows of the row-shifted horizontal runs (cells outside the grid are unset).
    A = a_dil.max()
    run = _row_runs(occ, A, np.uint8(0), False)
    R = (a_dil.shape[0] - 1) // 2
    dil = np.zeros((H, W), dtype=np.uint8)
    for y in range(H):
        for k in range(max(0, R - y), min(a_dil.shape[0], H + R - y)):
            ka, ky, yu, o = np.uint64(a_dil[k]), np.uint64(y + k - R), np.uint64(y), np.uint64(A)
            for x in range(W):
                u = np.uint64(x)
                dil[yu, u] |= run[ka, ky, o + u]
    if a_ero.shape[0] == 0:
        return dil
    # Erosion: the AND over the kernel's rows (cells outside the grid count as set, OpenCV's
    # default border for erode).
    A = a_ero.max()
    run = _row_runs(dil, A, np.uint8(255), True)
    R = (a_ero.shape[0] - 1) // 2
    ero = np.full((H, W), 255, dtype=np.uint8)
    for y in range(H):
        for k in range(max(0, R - y), min(a_ero.shape[0], H + R - y)):
            ka, ky, yu, o = np.uint64(a_ero[k]), np.uint64(y + k - R), np.uint64(y), np.uint64(A)
            for x in range(W):
                u = np.uint64(x)
                ero[yu, u] &= run[ka, ky, o + u]
    return ero


if AVAILABLE:  # pragma: no cover - exercised where numba is installed
    _jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
    _integrate_c = _jit(_integrate)
    _contact_pass_c = _jit(_contact_pass)
    _filter_levels_c = _jit(_filter_levels)
    _mark_cells = _jit(_mark_cells)
    _mark_cells_c = _mark_cells
    _row_runs = _jit(_row_runs)
    _bounds_c = _jit(_bounds)
    _closed_grid_c = _jit(_closed_grid)
else:  # pragma: no cover
    _integrate_c = _contact_pass_c = _filter_levels_c = _mark_cells_c = _bounds_c = _closed_grid_c = None


def integrate(cur: np.ndarray, new: np.ndarray, rrest: np.ndarray, p: np.ndarray, gain_free: np.ndarray,
              damping: np.float32, c0: int, F: int, place_roots: bool, lv0: int, Nh: int, eps: np.float32,
              zmin: np.ndarray, n_low: np.ndarray, n_pred: np.ndarray, levels: np.ndarray) -> None:
    """One frame's free-particle update, in place, for B trajectories.

    cur (B, 3, M) float32: frame t - 1; new (B, 3, M): frame t - 2 on entry, frame t on return
    (columns c0.., and the root columns [0, F) when ``place_roots``); rrest (B, 3, M): R_t rest_k
    (columns c0.., and [0, F) when placing roots); p (B, 3) the tip positions; gain_free (M - F,)
    s_k of the free columns. Per level k in [lv0, N_p): zmin[b, k] (float32 mm) the lowest
    height and n_low[b, k] (int64) the particles with z <= eps, of the new state; levels (2,)
    int64: the first level from lv0 with a particle within eps in any trajectory and the first
    with one below the paper (N_p where none); n_pred (B,) int64 the particles within eps from
    the first of those levels on.

    x_hat = x + damping (x - x_prev) and x = x_hat + s_k (p_t + R_t rest_k - x_hat), the numpy
    path's float32 operations in its order.
    """
    _integrate_c(cur, new, rrest, p, gain_free, damping, c0, F, place_roots, lv0, Nh, eps, zmin, n_low, n_pred, levels)


def contact_pass(x: np.ndarray, xp: np.ndarray, was: np.ndarray, kz: int, kc: int, was_from: int, friction: bool,
                 eps: np.float32, keep: np.float32, Nh: int) -> np.ndarray:
    """The contact step after the fold for one trajectory, in place; returns the contact
    particles' xy (2, n) float32 (level-major order, as a boolean mask selects them).

    x, xp (3, M) float32: this frame's and the previous frame's particles; was (N_p, N_h) bool:
    contact in the previous frame (False below level ``was_from``), updated to this frame's over
    levels [min(was_from, kc), N_p). Levels kz.. are projected to z >= 0; particles of levels
    kc.. with z <= eps are in contact, and those also in contact before (``friction``: t > 0 and
    any was) keep ``keep`` = 1 - friction of their xy displacement: xp + keep (x - xp).
    """
    return _contact_pass_c(x, xp, was, kz, kc, was_from, friction, eps, keep, Nh)


def filter_levels(T: np.ndarray, A: np.ndarray, A1: np.ndarray, A2: np.ndarray, gain: np.ndarray, d: float,
                  nk: int) -> None:
    """The affine coefficients' recursion of :meth:`callibench.sim.air.AirModel.run`, in place.

    T (n, B, 3, 3, P) float64: the rigid targets' coefficients of n frames; A (same shape):
    written for levels nk.. with y_i = s T_i + (1 - s)(1 + d) y_{i-1} - (1 - s) d y_{i-2},
    continuing from A1, A2 (B, 3, 3, P) (frames -1, -2); gain (P,) s_k, d the damping. The
    arithmetic of ``scipy.signal.lfilter([s], [1, a1, a2], zi=...)`` (direct form II
    transposed), so the same bits.
    """
    _filter_levels_c(T, A, A1, A2, gain, float(d), int(nk))


def mark_cells(c: np.ndarray, lo0: float, lo1: float, inv: float, margin: int, occ: np.ndarray) -> None:
    """Mark the occupancy grid's cells of particles c (2, n) mm (float32 or float64): cell
    (floor((y - lo1) inv) + margin, floor((x - lo0) inv) + margin) of ``occ`` (H, W) uint8 is
    set to 255, with :func:`callibench.sim.section.footprint_outline`'s float64 expressions."""
    _mark_cells_c(c, lo0, lo1, inv, margin, occ)


def bounds(c: np.ndarray) -> tuple[float, float, float, float]:
    """The bounding box (lo_x, lo_y, hi_x, hi_y) mm, as float64, of points c (2, n), n >= 1
    (float32 or float64; finite): the values of ``c.min(axis=1)`` / ``c.max(axis=1)``."""
    return _bounds_c(c)


def closed_grid(c: np.ndarray, lo0: float, lo1: float, inv: float, margin: int, H: int, W: int,
                a_dil: np.ndarray, a_ero: np.ndarray) -> np.ndarray:
    """A footprint's closed occupancy grid (H, W) uint8 (0 / 255): the cells of particles c
    (2, n) mm marked as :func:`mark_cells` does, then dilated and eroded by symmetric convex
    structuring elements given per row: a_dil (2 R + 1,) int32 holds the half-width of the
    dilation kernel's row dy = k - R (its set columns -a..a, a >= 0), a_ero
    likewise for the erosion (length 0: no erosion). Equal to ``cv2.dilate`` then
    ``cv2.erode`` with those kernels and OpenCV's default constant borders."""
    return _closed_grid_c(c, float(lo0), float(lo1), float(inv), int(margin), int(H), int(W), a_dil, a_ero)
