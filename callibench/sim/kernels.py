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

__all__ = ["AVAILABLE", "integrate", "contact_pass", "filter_levels", "mark_cells", "bounds", "closed_grid",
           "canon_prepare", "canon_resample", "roll_to_polar_start", "footprint_grid"]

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



def _pairwise_sum(a, lo, hi):  # pragma: no cover
    """numpy's pairwise sum of a[lo:hi] (``pairwise_sum`` of its float add loop: blocks of up
    to 128 with eight accumulators, halves at multiples of 8 above that), the same bits."""
    n = hi - lo
    if n < 8:
        res = 0.0
        for i in range(lo, hi):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
        r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
        i = lo + 8
        end = hi - n % 8
        while i < end:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < hi:
            res += a[i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(a, lo, lo + n2) + _pairwise_sum(a, lo + n2, hi)


def _segment_sum(a, lo, hi):  # pragma: no cover
    """``np.add.reduceat``'s sum of one segment a[lo:hi], hi > lo: the first element plus the
    pairwise sum of the rest."""
    if hi - lo == 1:
        return a[lo]
    return a[lo] + _pairwise_sum(a, lo + 1, hi)


def _canon_prepare(pts, start, m, P, centre, i_ray, f_ray):  # pragma: no cover
    C = start.shape[0]
    nmax = 1
    for c in range(C):
        nmax = max(nmax, m[c])
    buf = np.empty(nmax)
    b2 = np.empty(nmax)
    b3 = np.empty(nmax)
    for c in range(C):
        s, mc = start[c], m[c]
        # 1. Counter-clockwise: reverse a contour of negative shoelace area.
        for i in range(mc):
            j = s + (i + 1) % mc
            buf[i] = pts[s + i, 0] * pts[j, 1] - pts[j, 0] * pts[s + i, 1]
        area = 0.5 * _segment_sum(buf, 0, mc)
        if area < 0:
            for i in range(mc):
                P[s + i, 0] = pts[s + mc - 1 - i, 0]
                P[s + i, 1] = pts[s + mc - 1 - i, 1]
        else:
            for i in range(mc):
                P[s + i, 0] = pts[s + i, 0]
                P[s + i, 1] = pts[s + i, 1]
        # 2. Perimeter centroid from the segment lengths sqrt(dx dx + dy dy).
        for i in range(mc):
            j = s + (i + 1) % mc
            dx = P[j, 0] - P[s + i, 0]
            dy = P[j, 1] - P[s + i, 1]
            buf[i] = np.sqrt(dx * dx + dy * dy)
        total = _segment_sum(buf, 0, mc)
        if total > 0:
            for i in range(mc):
                j = s + (i + 1) % mc
                b2[i] = (P[s + i, 0] + P[j, 0]) * 0.5 * buf[i]
                b3[i] = (P[s + i, 1] + P[j, 1]) * 0.5 * buf[i]
            cx = _segment_sum(b2, 0, mc) / total
            cy = _segment_sum(b3, 0, mc) / total
        else:
            for i in range(mc):
                b2[i] = P[s + i, 0]
                b3[i] = P[s + i, 1]
            cx = _segment_sum(b2, 0, mc) / mc
            cy = _segment_sum(b3, 0, mc) / mc
        centre[c, 0], centre[c, 1] = cx, cy
        # 3. The farthest crossing of the +x ray from the centre (first such edge), if any.
        best, ib, fb = -np.inf, -1, 0.0
        for i in range(mc):
            j = s + (i + 1) % mc
            d0, d1 = P[s + i, 0] - cx, P[s + i, 1] - cy
            q0, q1 = P[j, 0] - cx, P[j, 1] - cy
            if (d1 < 0 and q1 >= 0) or (d1 >= 0 and q1 < 0):
                dy = q1 - d1
                f = -d1 / (1.0 if dy == 0 else dy)
                xc = d0 + f * (q0 - d0)
                if xc > 0 and xc > best:
                    best, ib, fb = xc, i, f
        i_ray[c], f_ray[c] = ib, fb


def _canon_resample(P, start, m, i0, f0, n, out):  # pragma: no cover
    C = start.shape[0]
    nmax = 1
    for c in range(C):
        nmax = max(nmax, m[c])
    ks = np.empty(nmax + 2)
    kx = np.empty(nmax + 2)
    ky = np.empty(nmax + 2)
    gap = 0.0
    for c in range(C):
        s, mc = start[c], m[c]
        a, b = s + i0[c], s + (i0[c] + 1) % mc
        fx = P[a, 0] + f0[c] * (P[b, 0] - P[a, 0])
        fy = P[a, 1] + f0[c] * (P[b, 1] - P[a, 1])
        # 4.-5. The ring [first, p[i+1], ..., p[i], first], its running arc length and its knots
        # (the first point and every point after a step > 0).
        ks[0], kx[0], ky[0] = 0.0, fx, fy
        nk = 1
        acc, px, py = 0.0, fx, fy
        for r in range(1, mc + 2):
            if r == mc + 1:
                x, y = fx, fy
            else:
                k = s + (i0[c] + r) % mc
                x, y = P[k, 0], P[k, 1]
            dx, dy = x - px, y - py
            step = np.sqrt(dx * dx + dy * dy)
            acc = acc + step
            if step > 0:
                ks[nk], kx[nk], ky[nk] = acc, x, y
                nk += 1
            px, py = x, y
        per = acc
        if per <= 0.0:
            for i in range(n):
                out[c, i, 0], out[c, i, 1] = P[s, 0], P[s, 1]
        else:
            # np.interp's arithmetic on knots and targets offset by the running gap of
            # canonicalize_contours' single search over all contours.
            dt = per / n
            j = 0
            for i in range(n):
                t = i * dt
                v = t + gap
                while j + 1 < nk and ks[j + 1] + gap <= v:
                    j += 1
                jj = min(j, max(nk - 2, 0))  # the last knot starts no segment (its clip)
                x0 = ks[jj]
                if jj + 1 < nk and ks[jj + 1] > x0:
                    x1 = ks[jj + 1]
                    sx = (kx[jj + 1] - kx[jj]) / (x1 - x0)
                    sy = (ky[jj + 1] - ky[jj]) / (x1 - x0)
                else:
                    sx, sy = 0.0, 0.0
                out[c, i, 0] = sx * (t - x0) + kx[jj]
                out[c, i, 1] = sy * (t - x0) + ky[jj]
        gap = gap + (per + 1.0)


# A point is a candidate for the smallest |polar angle| when its |dy| / dx is within this
# relative margin of the smallest: for angles up to 45 degrees that is a margin in the angle of
# over 6e-8 relative, far beyond any atan2 rounding, so the others cannot win after rounding
# (points with dx <= 0 are at 90 degrees or more; points exactly at the mean are candidates).
_POLAR_MARGIN = 1e-7


def _polar_candidates(out, counts, idx, ys, xs):  # pragma: no cover
    C, n, _ = out.shape
    j = 0
    for c in range(C):
        # The mean of the n points as numpy's mean over axis 1 sums them: in order, / n.
        mx, my = out[c, 0, 0], out[c, 0, 1]
        for i in range(1, n):
            mx += out[c, i, 0]
            my += out[c, i, 1]
        mx, my = mx / n, my / n
        rmin = np.inf
        nonzero = False
        for i in range(n):
            dx, dy = out[c, i, 0] - mx, out[c, i, 1] - my
            if dx != 0 or dy != 0:
                nonzero = True
            if dx > 0:
                r = abs(dy) / dx
                if r < rmin:
                    rmin = r
        if not nonzero:
            counts[c] = -1  # every point at the mean: no roll
            continue
        lim = rmin * (1.0 + _POLAR_MARGIN) + 1e-300 if rmin <= 1.0 else np.inf
        j0 = j
        for i in range(n):
            dx, dy = out[c, i, 0] - mx, out[c, i, 1] - my
            # A point at the mean has angle 0 (or pi for dx = -0.0): always a candidate.
            if lim == np.inf or (dx > 0 and abs(dy) / dx <= lim) or (dx == 0 and dy == 0):
                idx[j], ys[j], xs[j] = i, dy, dx
                j += 1
        counts[c] = j - j0
    return j


def _roll_polar(out, counts, idx, ang, res):  # pragma: no cover
    C, n, _ = out.shape
    j = 0
    for c in range(C):
        k = 0
        if counts[c] > 0:
            best = ang[j]
            k = idx[j]
            for q in range(j + 1, j + counts[c]):
                if ang[q] < best:
                    best, k = ang[q], idx[q]
            j += counts[c]
        for i in range(n):
            src = i + k
            if src >= n:
                src -= n
            res[c, i, 0] = out[c, src, 0]
            res[c, i, 1] = out[c, src, 1]


def _bit_runs(g, A, fill_ones):  # pragma: no cover
    """Horizontal runs of a bit-packed grid g (H, nw) uint64 (cell x of a row is bit x % 64 of
    word x // 64): r[a] (a = 0..A <= 63) the OR (``fill_ones`` False) or the AND (True) of
    cells x - a .. x + a, cells beyond the words taken as 0 (OR) or 1 (AND)."""
    H, nw = g.shape
    r = np.empty((A + 1, H, nw), dtype=np.uint64)
    r[0] = g
    full = ~np.uint64(0)
    one = np.uint64(1)
    for a in range(1, A + 1):
        sa, sb = np.uint64(a), np.uint64(64 - a)
        lo_fill = (one << sa) - one if fill_ones else np.uint64(0)  # cells x < 0
        hi_fill = ~(full >> sa) if fill_ones else np.uint64(0)  # cells past the last word
        for y in range(H):
            for w in range(nw):
                v = g[y, w]
                up = v << sa  # cell x takes x - a
                up |= (g[y, w - 1] >> sb) if w > 0 else lo_fill
                dn = v >> sa  # cell x takes x + a
                dn |= (g[y, w + 1] << sb) if w + 1 < nw else hi_fill
                if fill_ones:
                    r[a, y, w] = r[a - 1, y, w] & up & dn
                else:
                    r[a, y, w] = r[a - 1, y, w] | up | dn
    return r


def _closed_grid_bits(c, lo0, lo1, inv, margin, H, W, a_dil, a_ero):  # pragma: no cover
    nw = (W + 63) // 64
    one = np.uint64(1)
    g = np.zeros((H, nw), dtype=np.uint64)
    for i in range(c.shape[1]):  # the cells of _mark_cells
        ix = np.intp((np.float64(c[0, i]) - lo0) * inv) + margin
        iy = np.intp((np.float64(c[1, i]) - lo1) * inv) + margin
        g[iy, ix >> 6] |= one << np.uint64(ix & 63)
    # Dilation: the OR over the disc's rows of the row-shifted horizontal runs (rows and
    # columns outside the grid unset, OpenCV's default border for dilate).
    run = _bit_runs(g, a_dil.max(), False)
    R = (a_dil.shape[0] - 1) // 2
    dil = np.zeros((H, nw), dtype=np.uint64)
    for y in range(H):
        for k in range(max(0, R - y), min(a_dil.shape[0], H + R - y)):
            src = run[a_dil[k], y + k - R]
            for w in range(nw):
                dil[y, w] |= src[w]
    res = dil
    if a_ero.shape[0] > 0:
        # Erosion: the AND over the kernel's rows; cells outside the grid count as set
        # (OpenCV's default border for erode), so the columns past W are set first.
        if W % 64:
            pad = ~((one << np.uint64(W % 64)) - one)
            for y in range(H):
                dil[y, nw - 1] |= pad
        run = _bit_runs(dil, a_ero.max(), True)
        R = (a_ero.shape[0] - 1) // 2
        res = np.full((H, nw), ~np.uint64(0), dtype=np.uint64)
        for y in range(H):
            for k in range(max(0, R - y), min(a_ero.shape[0], H + R - y)):
                src = run[a_ero[k], y + k - R]
                for w in range(nw):
                    res[y, w] &= src[w]
    out = np.empty((H, W), dtype=np.uint8)
    for y in range(H):
        row = out[y]
        for w in range(nw):
            v, x0 = res[y, w], 64 * w
            for b in range(min(64, W - x0)):
                row[x0 + b] = np.uint8(255) * np.uint8((v >> np.uint64(b)) & one)
    return out


def _footprint_grid(c, h, margin, a_dil, a_ero, lo):  # pragma: no cover
    lo0, lo1, hi0, hi1 = _bounds(c)
    if max(hi0 - lo0, hi1 - lo1) / 400.0 > h:
        return np.zeros((0, 0), dtype=np.uint8)  # a coarser grid: the caller's general path
    W = int(np.floor((hi0 - lo0) / h)) + 2 * margin + 2
    H = int(np.floor((hi1 - lo1) / h)) + 2 * margin + 2
    lo[0], lo[1] = lo0, lo1
    if a_dil.shape[0] == 0 or a_dil.max() > 63 or (a_ero.shape[0] > 0 and a_ero.max() > 63):
        return _closed_grid(c, lo0, lo1, 1.0 / h, margin, H, W, a_dil, a_ero)
    return _closed_grid_bits(c, lo0, lo1, 1.0 / h, margin, H, W, a_dil, a_ero)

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
    _pairwise_sum = _jit(_pairwise_sum)
    _segment_sum = _jit(_segment_sum)
    _canon_prepare_c = _jit(_canon_prepare)
    _canon_resample_c = _jit(_canon_resample)
    _polar_candidates_c = _jit(_polar_candidates)
    _closed_grid, _bounds = _closed_grid_c, _bounds_c  # called by _footprint_grid
    _bit_runs = _jit(_bit_runs)
    _closed_grid_bits = _closed_grid_bits_c = _jit(_closed_grid_bits)
    _footprint_grid_c = _jit(_footprint_grid)
    _roll_polar_c = _jit(_roll_polar)
else:  # pragma: no cover
    _integrate_c = _contact_pass_c = _filter_levels_c = _mark_cells_c = _bounds_c = _closed_grid_c = None
    _canon_prepare_c = _canon_resample_c = _polar_candidates_c = _roll_polar_c = _footprint_grid_c = _closed_grid_bits_c = None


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


def canon_prepare(pts: np.ndarray, start: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-3 of :func:`callibench.contact.canonicalize_contours` on C contours concatenated
    in pts (N, 2) float64 mm, contour c at rows start[c] .. start[c] + m[c] (int64, m >= 1).

    Returns P (N, 2): each contour counter-clockwise (reversed where its shoelace area is < 0),
    centre (C, 2) mm its perimeter centroid (the vertex mean at zero perimeter), i_ray (C,) int64
    the edge i -> i + 1 of P where the +x ray from the centre leaves the contour (its farthest
    crossing; -1 where none crosses) and f_ray (C,) the fraction along that edge (0 where none).
    """
    C = len(start)
    P = np.empty_like(pts)
    centre = np.empty((C, 2))
    i_ray = np.empty(C, dtype=np.int64)
    f_ray = np.empty(C)
    _canon_prepare_c(pts, start, m, P, centre, i_ray, f_ray)
    return P, centre, i_ray, f_ray


def canon_resample(P: np.ndarray, start: np.ndarray, m: np.ndarray, i0: np.ndarray, f0: np.ndarray,
                   n: int) -> np.ndarray:
    """Steps 4-5 of :func:`callibench.contact.canonicalize_contours`: each contour of P (from
    :func:`canon_prepare`) started at the point f0[c] along its edge i0[c] and resampled at n
    equal arc lengths -> (C, n, 2) mm (n copies of its first point at zero perimeter), not yet
    rolled to the polar start."""
    out = np.empty((len(start), int(n), 2))
    _canon_resample_c(P, start, m, i0, f0, int(n), out)
    return out


def roll_to_polar_start(out: np.ndarray) -> np.ndarray:
    """Step 6 of :func:`callibench.contact.canonicalize_contours` (``_roll_to_polar_start``):
    resampled contours (C, n, 2) float64 mm rolled so that point 0 has the smallest |polar
    angle| about the mean of the n points; the same bits.

    The angles are numpy's ``np.abs(np.arctan2(dy, dx))``, evaluated only at each contour's
    candidates: the points with dx > 0 whose |dy| / dx is within a relative 1e-7 of the
    smallest and the points exactly at the mean (all n points where that smallest angle
    exceeds 45 degrees); ties go to the first point, as ``np.argmin`` does.
    """
    out = np.ascontiguousarray(out, dtype=np.float64)
    C, n = out.shape[:2]
    counts = np.empty(C, dtype=np.int64)
    idx = np.empty(C * n, dtype=np.int64)
    ys, xs = np.empty(C * n), np.empty(C * n)
    k = _polar_candidates_c(out, counts, idx, ys, xs)
    ang = np.abs(np.arctan2(ys[:k], xs[:k]))
    res = np.empty_like(out)
    _roll_polar_c(out, counts, idx[:k], ang, res)
    return res


def footprint_grid(c: np.ndarray, h: float, margin: int, a_dil: np.ndarray, a_ero: np.ndarray,
                   lo: np.ndarray) -> np.ndarray:
    """:func:`bounds`, the grid layout of :func:`callibench.sim.section.footprint_outline` and
    :func:`closed_grid` of one frame's particles c (2, n) on cells of h mm (the default
    ``grid_mm``; ``margin`` and the kernels' row spans a_dil, a_ero for that cell size): the
    closed grid (H, W) uint8, its lower bounds written to lo (2,) float64 mm. Returns a (0, 0)
    grid, lo untouched, when the footprint is wider than 400 cells (a coarser cell size: the
    caller's general path)."""
    return _footprint_grid_c(c, h, margin, a_dil, a_ero, lo)
