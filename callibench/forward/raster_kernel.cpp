// Windowed soft-rasterizer kernels for callibench/forward/raster.py (native CPU backend).
//
// layout: each frame's window (its polygon's bounding box widened by the soft-edge margin, clamped to
// the canvas; empty for a frame skipped for its gate or a non-finite vertex), as raster.py computes it.
// forward: the kept frame f covers its window of hh[f] x ww[f] pixels starting at (r0[f], c0[f]); its
// window pixels are stored consecutively from offset off[f]. For each window pixel it finds the
// polygon's nearest segment and the crossing parity (even-odd rule), exactly as raster.polygon_sdf
// does, and computes
//     L = ex * log1p(-min(g * sigmoid(sdf * inv_eps), MAX_COVER)),
// keeping the nearest segment (signed by inside/outside), alpha and the distance for the backward pass;
// then adds each batch item's frames' L into its log-transmittance canvas, in frame order, and writes
// the ink 1 - exp(total). backward differentiates only the nearest segment's distance (the gradient of
// a minimum is the gradient of its minimiser). Frames are independent, so the per-pixel passes run in
// parallel over frames and the canvas sums in parallel over batch items, without races and with the
// same bits for any thread count; or (the caller's choice: one thread, or batch items enough for the
// threads) in parallel over batch items, each frame's logs added straight into its canvas in frame
// order, the same sums without the flat logs buffer.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>
#if defined(__SSE2__) || defined(__AVX__)
#include <immintrin.h>
#endif

// exp, log and log1p in the SIMD loops below vectorise where native.py's "@mvec" build variant declares
// glibc's vector variants (libmvec); otherwise they are scalar calls.

namespace {

// Segment pruning per pixel (exact). The segments are grouped L by L along the contour (L = the lanes
// of one vector below), each group with its bounding box. A pixel's nearest distance is at most its
// distance U to the segment that was nearest for a neighbour (the pixel above; on a window's first row
// the previous pixel), so only groups whose box lies within U of the pixel are searched: a segment of another group is strictly
// farther than the minimum and can be neither the minimiser nor, in index order, the first minimiser
// (the same segment, the same bits). With a clamp (cap < inf: the distance enters as min(dist, cap))
// the search radius is at most cap; a pixel with no group within it is at min(dist, cap) = cap.
//
// Vectors. The group boxes and the segments of a group are evaluated L at a time with GCC vector
// extensions (lowered to AVX2 / SSE / scalar by the compiler for the target): a pixel keeps a per-lane
// running minimum over the groups it visits and reduces the L lanes once at the end (smallest
// distance, then smallest segment index: the first minimiser in index order, as argmin).
constexpr int L = 8;

template <typename T>
struct Vec {
  typedef T V __attribute__((vector_size(sizeof(T) * L)));
};
template <typename T>
using V = typename Vec<T>::V;

// Bit l set where lane l of a comparison result is true.
template <typename M>
inline unsigned movemask(M m) {
#if defined(__AVX__)
  if constexpr (sizeof(m[0]) == 4 && sizeof(M) == 32) {
    return unsigned(_mm256_movemask_ps(_mm256_castsi256_ps(__m256i(m))));
  }
#endif
  unsigned bits = 0;
  for (int l = 0; l < L; ++l) bits |= unsigned(m[l] & 1) << l;
  return bits;
}

// Every lane = the minimum over the L = 8 lanes (three butterfly steps).
template <typename VT>
inline VT hmin(VT v) {
#if defined(__AVX__)
  if constexpr (sizeof(v[0]) == 4 && sizeof(VT) == 32) {  // float x 8: in-lane swaps, then the halves
    __m256 x = __m256(v);
    x = _mm256_min_ps(x, _mm256_permute_ps(x, 0xB1));
    x = _mm256_min_ps(x, _mm256_permute_ps(x, 0x4E));
    x = _mm256_min_ps(x, _mm256_permute2f128_ps(x, x, 1));
    return VT(x);
  }
#endif
  typedef decltype(v < v) IT;
  const IT s1 = {1, 0, 3, 2, 5, 4, 7, 6}, s2 = {2, 3, 0, 1, 6, 7, 4, 5}, s4 = {4, 5, 6, 7, 0, 1, 2, 3};
  VT w = __builtin_shuffle(v, s1);
  v = w < v ? w : v;
  w = __builtin_shuffle(v, s2);
  v = w < v ? w : v;
  w = __builtin_shuffle(v, s4);
  return w < v ? w : v;
}
static_assert(L == 8, "hmin is written for 8 lanes");

// min(max(t, 0), 1) as t < 0 ? 0 : t, then t > 1 ? 1 : t (NaN passes through), by maxss / minss: on
// scalars gcc compiles the ?: form (and std::max / min) to branches, which the sign of t makes
// unpredictable.
template <typename T>
inline T clamp01(T t) {
#if defined(__SSE2__)
  if constexpr (sizeof(T) == 4) {
    // _mm_max_ss(a, b) = a > b ? a : b, _mm_min_ss(a, b) = a < b ? a : b (b where either is NaN).
    return _mm_cvtss_f32(_mm_min_ss(_mm_set_ss(1.0f), _mm_max_ss(_mm_setzero_ps(), _mm_set_ss(t))));
  } else {
    return _mm_cvtsd_f64(_mm_min_sd(_mm_set_sd(1.0), _mm_max_sd(_mm_setzero_pd(), _mm_set_sd(t))));
  }
#else
  t = t < T(0) ? T(0) : t;
  return t > T(1) ? T(1) : t;
#endif
}

template <typename T>
inline T seg_d2(T px, T py, T ax, T ay, T sx, T sy, T iee) {
  const T wx = px - ax, wy = py - ay;
  T t = (wx * sx + wy * sy) * iee;
  t = clamp01(t);
  const T dx = wx - t * sx, dy = wy - t * sy;
  return dx * dx + dy * dy;
}

template <typename T>
void window_logs(const T* poly, const T* gate, const T* ex, const int64_t* fid, const int64_t* r0, const int64_t* c0,
                 const int64_t* hh, const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d,
                 double max_cover_d, double cap_d, T* out, int32_t* nearest, T* alpha_out, T* dist_out, int64_t Tn,
                 int64_t B, int64_t H, int64_t W, T* total, T* ink, int nthreads) {
  typedef V<T> VT;
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
  const T cap = cap_d < 1e300 ? T(cap_d) : T(INFINITY);
  const T cap2 = cap * cap;
  const int64_t G = (P + L - 1) / L;       // groups of L segments (the last one padded)
  const int64_t GV = (G + L - 1) / L;      // vectors of L group boxes (padded)
  const T far = T(1e15);                   // padding segment far from every pixel (finite: no inf - inf)
#pragma omp parallel num_threads(nthreads)
  {
    std::vector<VT> SAX(G), SAY(G), SBY(G), SEX(G), SEY(G), SIEE(G);  // segments, a group per vector
    std::vector<VT> GLX(GV), GHX(GV), GLY(GV), GHY(GV);         // group boxes, L per vector
    std::vector<VT> GDY2(GV);  // per row: the group boxes' squared y distance to the row's centres
    std::vector<VT> SIDX(G);   // segment indices of a group's lanes (as T), for the running argmin
    std::vector<int> cross;
    std::vector<T> rd2;          // per pixel of a row: squared distance to the nearest segment
    std::vector<int32_t> rbi;    // and its index (-1: none within the cap)
    std::vector<int64_t> above;  // the previous row's rbi
    std::vector<T> ralpha, rdistv;  // row scratch when alpha and the distance are not kept
    std::vector<int64_t> xs;
    xs.reserve(P);
    VT lane;
    for (int l = 0; l < L; ++l) lane[l] = T(l);
    std::vector<T> pxs;      // the window's pixel centres in x
    std::vector<T> rlog;     // the row's logs when they go straight to a canvas
    // Frame f's window logs: into out (from off[f]), or added to `canvas` (its batch item's H x W).
    auto frame = [&](int64_t f, T* canvas) {
      const T* pf = poly + fid[f] * P * 2;
      // Segments j -> j + 1 (closed), L per vector; padding lanes far away and of zero length.
      for (int64_t q = 0; q < G; ++q) {
        VT bx;
        for (int l = 0; l < L; ++l) {
          const int64_t j = q * L + l, k = (j + 1 >= P) ? 0 : j + 1;
          const bool real = j < P;
          SAX[q][l] = real ? pf[2 * j] : far;
          SAY[q][l] = real ? pf[2 * j + 1] : far;
          bx[l] = real ? pf[2 * k] : far;
          SBY[q][l] = real ? pf[2 * k + 1] : far;
        }
        SEX[q] = bx - SAX[q];
        SIDX[q] = T(q * L) + lane;
        SEY[q] = SBY[q] - SAY[q];
        const VT ee = SEX[q] * SEX[q] + SEY[q] * SEY[q];
        SIEE[q] = T(1) / (ee > T(1e-20) ? ee : T(1e-20));
        // The group's bounding box (of its segments' end points).
        const VT lx = bx < SAX[q] ? bx : SAX[q], hx = bx < SAX[q] ? SAX[q] : bx;
        const VT ly = SBY[q] < SAY[q] ? SBY[q] : SAY[q], hy = SBY[q] < SAY[q] ? SAY[q] : SBY[q];
        const int64_t gq = q / L, gl = q % L;
        GLX[gq][gl] = hmin(lx)[0];
        GLY[gq][gl] = hmin(ly)[0];
        GHX[gq][gl] = -hmin(-hx)[0];
        GHY[gq][gl] = -hmin(-hy)[0];
      }
      for (int64_t q = G; q < GV * L; ++q) {  // padding groups: never within any bound
        GLX[q / L][q % L] = GLY[q / L][q % L] = far;
        GHX[q / L][q % L] = GHY[q / L][q % L] = -far;
      }
      const T g = gate[fid[f]], e = ex[fid[f]];
      // Segment j's numbers as scalars: lane j % L of vector j / L (the vectors are contiguous).
      const T* ax = reinterpret_cast<const T*>(SAX.data());
      const T* ay = reinterpret_cast<const T*>(SAY.data());
      const T* sx = reinterpret_cast<const T*>(SEX.data());
      const T* sy = reinterpret_cast<const T*>(SEY.data());
      const T* iee = reinterpret_cast<const T*>(SIEE.data());
      const int64_t wf = ww[f];
      cross.resize(wf);
      rd2.resize(wf);
      rbi.resize(wf);
      above.resize(wf);
      ralpha.resize(wf);
      rdistv.resize(wf);
      rlog.resize(wf);
      // The window's pixel centres in x, once per frame (int64 -> T has no AVX2 vector instruction).
      pxs.resize(wf);
      for (int64_t c = 0; c < wf; ++c) pxs[c] = T(c0[f] + c) + T(0.5);
      int64_t o = off[f];
      int64_t prev = -1;  // nearest segment of the previous pixel (-1: none)
      for (int64_t r = 0; r < hh[f]; ++r) {
        const T py = T(r0[f] + r) + T(0.5);
        // Crossing number of the ray to +x, once per row: the edges straddling the row and, for each,
        // the test (w x e) e_y < 0 of the torch implementation, for every pixel of the row.
        for (int64_t gq = 0; gq < GV; ++gq) {  // the y part of the box distances, shared by the row
          VT dy = GLY[gq] - py;
          const VT dy2 = py - GHY[gq];
          dy = dy > dy2 ? dy : dy2;
          dy = dy > T(0) ? dy : T(0);
          GDY2[gq] = dy * dy;
        }
        // An edge straddles the row only in a group whose box spans it in y (GDY2 = 0; never a padding
        // group), so only those groups' edges are tested, L at a time.
        xs.clear();
        for (int64_t gq = 0; gq < GV; ++gq) {
          unsigned gm = movemask(GDY2[gq] == T(0));
          while (gm) {
            const int64_t q = gq * L + __builtin_ctz(gm);
            gm &= gm - 1;
            unsigned m = movemask((SAY[q] > py) != (SBY[q] > py));
            while (m) {
              xs.push_back(q * L + __builtin_ctz(m));
              m &= m - 1;
            }
          }
        }
        for (int64_t c = 0; c < wf; ++c) cross[c] = 0;
        for (int64_t j : xs) {
          const T wy = py - ay[j], ajx = ax[j], sxj = sx[j], syj = sy[j];
          for (int64_t c = 0; c < wf; ++c) {
            const T px = pxs[c];
            cross[c] += int(((px - ajx) * syj - wy * sxj) * syj < T(0));
          }
        }
        for (int64_t c = 0; c < wf; ++c, ++o) {
          const T px = pxs[c];
          // The bound's segment: the nearest of the pixel above (so that the pixels of a row do not wait
          // on each other), on the first row the previous pixel's.
          const int64_t seed = r > 0 ? above[c] : prev;
          T bound2 = seed >= 0 ? seg_d2(px, py, ax[seed], ay[seed], sx[seed], sy[seed], iee[seed]) : T(INFINITY);
          if (bound2 > cap2) bound2 = cap2;
          bound2 = bound2 * T(1.0001) + T(1e-6);  // slack for rounding: searching more is always exact
          VT best = T(INFINITY) + VT{}, bidx_v = T(-1) + VT{};
          for (int64_t gq = 0; gq < GV; ++gq) {
            VT dx = GLX[gq] - px;
            const VT dx2 = px - GHX[gq];
            dx = dx > dx2 ? dx : dx2;
            dx = dx > T(0) ? dx : T(0);
            unsigned mask = movemask((dx * dx + GDY2[gq]) <= bound2);
            while (mask) {
              const int64_t q = gq * L + __builtin_ctz(mask);
              mask &= mask - 1;
              if (q >= G) break;
              // L segments at once; per lane a strict running minimum keeps the first minimiser.
              const VT wx = px - SAX[q], wy = py - SAY[q];
              VT t = (wx * SEX[q] + wy * SEY[q]) * SIEE[q];
              t = t < T(0) ? T(0) : t;
              t = t > T(1) ? T(1) : t;
              const VT ddx = wx - t * SEX[q], ddy = wy - t * SEY[q];
              const VT d = ddx * ddx + ddy * ddy;
              const auto lt = d < best;
              best = lt ? d : best;
              bidx_v = lt ? SIDX[q] : bidx_v;
            }
          }
          // Reduce the lanes: the smallest distance, ties to the smallest segment index.
          const VT bmin = hmin(best);
          const T bd = bmin[0];
          const T bj = hmin(best == bmin ? bidx_v : T(INFINITY) + VT{})[0];
          if (bd < T(INFINITY)) {
            prev = int64_t(bj);
            rd2[c] = bd;
            rbi[c] = int32_t(bj);
          } else {  // nothing within the cap
            prev = -1;
            rd2[c] = cap2;
            rbi[c] = -1;
          }
        }
        for (int64_t c = 0; c < wf; ++c) above[c] = rbi[c];
        // The row's soft coverage, vectorised over its pixels (the search above stays per pixel). The
        // distance is the nearest segment's, sqrt(d^2 + 1e-18) as in the differentiable torch path.
        const int64_t o0 = o - wf;
        T* ro = canvas ? rlog.data() : out + o0;
        // Without a backward pass to come (alpha_out null) alpha and the distance go to row scratch.
        T* ra = alpha_out ? alpha_out + o0 : ralpha.data();
        T* rdist = alpha_out ? dist_out + o0 : rdistv.data();
#pragma omp simd
        for (int64_t c = 0; c < wf; ++c) {
          T dist = std::sqrt(rd2[c] + T(1e-18));
          dist = dist < cap ? dist : cap;
          const T sdf = (cross[c] & 1) ? dist : -dist;
          const T alpha = T(1) / (T(1) + std::exp(-sdf * inv_eps));
          T cover = g * alpha;
          cover = cover > max_cover ? max_cover : cover;
          ro[c] = e * std::log1p(-cover);
          ra[c] = alpha;
          rdist[c] = dist;
        }
        for (int64_t c = 0; nearest && c < wf; ++c) {
          const int32_t j = rbi[c] >= 0 ? rbi[c] : 0;  // (no segment within the cap: no gradient, any index)
          nearest[o0 + c] = (cross[c] & 1) ? j + 1 : -(j + 1);
        }
        if (canvas) {  // (a separate loop: the sum rounds as accumulate's, no multiply-add contraction)
          T* crow = canvas + (r0[f] + r) * W + c0[f];
          for (int64_t c = 0; c < wf; ++c) crow[c] += rlog[c];
        }
      }
    };
    if (out) {  // parallel over frames; accumulate sums the logs afterwards
#pragma omp for schedule(dynamic, 4)
      for (int64_t f = 0; f < n; ++f) frame(f, nullptr);
    } else {
      // Parallel over batch items: each item's frames in frame order straight into its canvas (total, or
      // a thread's scratch canvas where no backward pass needs total), the same sums as accumulate's
      // without the logs buffer; then its ink.
      std::vector<T> own(total ? 0 : H * W);
#pragma omp for schedule(dynamic, 1)
      for (int64_t b = 0; b < B; ++b) {
        T* tb = total ? total + b * H * W : own.data();
        std::fill(tb, tb + H * W, T(0));
        const int64_t* f0 = std::lower_bound(fid, fid + n, b * Tn);
        const int64_t* f1 = std::lower_bound(f0, fid + n, (b + 1) * Tn);
        for (int64_t f = f0 - fid; f < f1 - fid; ++f) frame(f, tb);
        T* ib = ink + b * H * W;
#pragma omp simd
        for (int64_t i = 0; i < H * W; ++i) ib[i] = T(1) - std::exp(tb[i]);
      }
    }
  }
}

// Windows, as raster.render_contours computes them: frame f is kept when its gate is >= gate_min and
// all its vertices are finite; its window spans the pixels whose centres lie in its polygon's bounding
// box widened by `margin` px (or the whole canvas), clamped to the canvas; a frame not kept, or whose
// window is empty, gets hh = ww = 0.
template <typename T>
void window_of(const T* pf, int64_t P, T margin, int full, int64_t H, int64_t W, int64_t* r0, int64_t* c0,
               int64_t* hh, int64_t* ww) {
  T lx = T(INFINITY), ly = T(INFINITY), hx = -T(INFINITY), hy = -T(INFINITY);
  bool finite = true;
  for (int64_t j = 0; j < P; ++j) {
    const T x = pf[2 * j], y = pf[2 * j + 1];
    finite = finite && std::isfinite(x) && std::isfinite(y);
    lx = std::min(lx, x);
    hx = std::max(hx, x);
    ly = std::min(ly, y);
    hy = std::max(hy, y);
  }
  *r0 = *c0 = *hh = *ww = 0;
  if (!finite) return;
  int64_t a0 = 0, a1 = W, b0 = 0, b1 = H;
  if (!full) {
    // Pixel i is inside [lo, hi] when its centre i + 0.5 is: i from ceil(lo - 0.5) to floor(hi - 0.5).
    auto clampi = [](T v, int64_t hi) { return int64_t(v < T(0) ? T(0) : (v > T(hi) ? T(hi) : v)); };
    a0 = clampi(std::ceil((lx - margin) - T(0.5)), W);
    a1 = clampi(std::floor((hx + margin) - T(0.5)) + T(1), W);
    b0 = clampi(std::ceil((ly - margin) - T(0.5)), H);
    b1 = clampi(std::floor((hy + margin) - T(0.5)) + T(1), H);
  }
  if (a1 > a0 && b1 > b0) {
    *r0 = b0;
    *c0 = a0;
    *hh = b1 - b0;
    *ww = a1 - a0;
  }
}

template <typename T>
void layout(const T* poly, const T* gate, int64_t n, int64_t P, double margin_d, double gate_min_d, int full,
            int64_t H, int64_t W, int64_t* r0, int64_t* c0, int64_t* hh, int64_t* ww, int nthreads) {
  const T margin = T(margin_d), gate_min = T(gate_min_d);
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t f = 0; f < n; ++f) {
    r0[f] = c0[f] = hh[f] = ww[f] = 0;
    if (gate[f] >= gate_min) window_of(poly + f * P * 2, P, margin, full, H, W, r0 + f, c0 + f, hh + f, ww + f);
  }
}

// Contact states to pixel-coordinate polygons, for the frames with gate >= gate_min (the others' rows of
// `poly` are left as they are), then their windows as `layout`:
//     poly[f, i, :] = (mu_x s, (size - mu_y) s) + sigma s (F[f] @ M)[2i : 2i + 2],
// M (K, 2P) the unit contour's basis with the v column negated (raster._decode_px_matrix).
template <typename T>
void decode_layout(const T* mu, const T* sigma, const T* F, const T* M, const T* gate, int64_t n, int64_t P,
                   int64_t K, double s_d, double size_d, double margin_d, double gate_min_d, int full, int64_t H,
                   int64_t W, T* poly, int64_t* r0, int64_t* c0, int64_t* hh, int64_t* ww, int nthreads) {
  typedef V<T> VT;
  const T margin = T(margin_d), gate_min = T(gate_min_d), s = T(s_d), size = T(size_d);
  const int64_t P2 = 2 * P;
  // The kept frames, decoded two at a time: each block of M read once for both (M, K x 2P, is larger
  // than L1) and eight independent accumulator chains instead of four. Each output is the same sum
  // over k in the same order, so the same bits as one frame at a time.
  std::vector<int64_t> kept;
  kept.reserve(n);
  for (int64_t f = 0; f < n; ++f) {
    r0[f] = c0[f] = hh[f] = ww[f] = 0;
    if (gate[f] >= gate_min) kept.push_back(f);
  }
  const int64_t nk = int64_t(kept.size());
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t i = 0; i < nk; i += 2) {
    const int64_t fa = kept[i], fb = i + 1 < nk ? kept[i + 1] : -1;
    T* pa = poly + fa * P2;
    const T* Fa = F + fa * K;
    // F @ M: 4 L outputs at a time, kept in vector registers over the K terms.
    int64_t j0 = 0;
    if (fb >= 0) {
      T* pb = poly + fb * P2;
      const T* Fb = F + fb * K;
      for (; j0 + 4 * L <= P2; j0 += 4 * L) {
        VT a0 = VT{}, a1 = VT{}, a2 = VT{}, a3 = VT{}, b0 = VT{}, b1 = VT{}, b2 = VT{}, b3 = VT{};
        for (int64_t k = 0; k < K; ++k) {
          const T fk = Fa[k], gk = Fb[k];
          const T* Mk = M + k * P2 + j0;
          VT m0, m1, m2, m3;
          std::memcpy(&m0, Mk, sizeof(VT));
          std::memcpy(&m1, Mk + L, sizeof(VT));
          std::memcpy(&m2, Mk + 2 * L, sizeof(VT));
          std::memcpy(&m3, Mk + 3 * L, sizeof(VT));
          a0 += fk * m0;
          a1 += fk * m1;
          a2 += fk * m2;
          a3 += fk * m3;
          b0 += gk * m0;
          b1 += gk * m1;
          b2 += gk * m2;
          b3 += gk * m3;
        }
        std::memcpy(pa + j0, &a0, sizeof(VT));
        std::memcpy(pa + j0 + L, &a1, sizeof(VT));
        std::memcpy(pa + j0 + 2 * L, &a2, sizeof(VT));
        std::memcpy(pa + j0 + 3 * L, &a3, sizeof(VT));
        std::memcpy(pb + j0, &b0, sizeof(VT));
        std::memcpy(pb + j0 + L, &b1, sizeof(VT));
        std::memcpy(pb + j0 + 2 * L, &b2, sizeof(VT));
        std::memcpy(pb + j0 + 3 * L, &b3, sizeof(VT));
      }
      for (int64_t j = j0; j < P2; ++j) {  // (a remainder only for strides that leave P2 % 32 != 0)
        T acc = 0;
        for (int64_t k = 0; k < K; ++k) acc += Fb[k] * M[k * P2 + j];
        pb[j] = acc;
      }
    } else {
      for (; j0 + 4 * L <= P2; j0 += 4 * L) {
        VT a0 = VT{}, a1 = VT{}, a2 = VT{}, a3 = VT{};
        for (int64_t k = 0; k < K; ++k) {
          const T fk = Fa[k];
          const T* Mk = M + k * P2 + j0;
          VT m0, m1, m2, m3;
          std::memcpy(&m0, Mk, sizeof(VT));
          std::memcpy(&m1, Mk + L, sizeof(VT));
          std::memcpy(&m2, Mk + 2 * L, sizeof(VT));
          std::memcpy(&m3, Mk + 3 * L, sizeof(VT));
          a0 += fk * m0;
          a1 += fk * m1;
          a2 += fk * m2;
          a3 += fk * m3;
        }
        std::memcpy(pa + j0, &a0, sizeof(VT));
        std::memcpy(pa + j0 + L, &a1, sizeof(VT));
        std::memcpy(pa + j0 + 2 * L, &a2, sizeof(VT));
        std::memcpy(pa + j0 + 3 * L, &a3, sizeof(VT));
      }
    }
    for (int64_t j = j0; j < P2; ++j) {
      T acc = 0;
      for (int64_t k = 0; k < K; ++k) acc += Fa[k] * M[k * P2 + j];
      pa[j] = acc;
    }
    for (int64_t u = 0; u < 2; ++u) {
      const int64_t f = u ? fb : fa;
      if (f < 0) break;
      T* pf = poly + f * P2;
      const T cx = mu[2 * f] * s, cy = (size - mu[2 * f + 1]) * s, ss = sigma[f] * s;
#pragma omp simd
      for (int64_t q = 0; q < P; ++q) {
        pf[2 * q] = cx + ss * pf[2 * q];
        pf[2 * q + 1] = cy + ss * pf[2 * q + 1];
      }
      window_of(pf, P, margin, full, H, W, r0 + f, c0 + f, hh + f, ww + f);
    }
  }
}

// The adjoint of decode_layout's polygons for the kept frames fid (Mt = M^T, (2P, K) row-major): with
// h = M @ d loss / d poly[f] (K,),
// d loss / d F[f] = sigma s h, d loss / d sigma[f] = s F[f] . h, d loss / d mu[f] = s (sum_i g_u, -sum_i g_v).
template <typename T>
void decode_backward(const T* sigma, const T* F, const T* Mt, const int64_t* fid, int64_t n, int64_t P, int64_t K,
                     double s_d, const T* grad_poly, T* grad_mu, T* grad_sigma, T* grad_F, int nthreads) {
  typedef V<T> VT;
  const T s = T(s_d);
  const int64_t P2 = 2 * P;
#pragma omp parallel num_threads(nthreads)
  {
    std::vector<T> h(K);
#pragma omp for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      const int64_t f = fid[i];
      const T* g = grad_poly + f * P2;
      // h = M @ g with M^T (P2, K) row-major: K / L vector accumulators over the P2 terms.
      if (K == 8 * L) {
        VT a[8] = {};
        for (int64_t j = 0; j < P2; ++j) {
          const T gj = g[j];
          const T* mj = Mt + j * K;
          for (int q = 0; q < 8; ++q) {
            VT m;
            std::memcpy(&m, mj + q * L, sizeof(VT));
            a[q] += gj * m;
          }
        }
        std::memcpy(h.data(), a, sizeof(a));
      } else {
        for (int64_t k = 0; k < K; ++k) h[k] = 0;
        for (int64_t j = 0; j < P2; ++j)
          for (int64_t k = 0; k < K; ++k) h[k] += g[j] * Mt[j * K + k];
      }
      const T* Ff = F + f * K;
      T gs = 0;
      for (int64_t k = 0; k < K; ++k) {
        grad_F[f * K + k] = sigma[f] * s * h[k];
        gs += Ff[k] * h[k];
      }
      grad_sigma[f] = s * gs;
      T gu = 0, gv = 0;
      for (int64_t j = 0; j < P; ++j) {
        gu += g[2 * j];
        gv += g[2 * j + 1];
      }
      grad_mu[2 * f] = s * gu;
      grad_mu[2 * f + 1] = -s * gv;
    }
  }
}

// total[b] = sum of its kept frames' window logs (in frame order: the kept frames are sorted, so batch
// item b's are fid in [b T, (b + 1) T)), then ink = 1 - exp(total).
template <typename T>
void accumulate(const int64_t* fid, const int64_t* r0, const int64_t* c0, const int64_t* hh, const int64_t* ww,
                const int64_t* off, int64_t n, int64_t Tn, int64_t B, int64_t H, int64_t W, const T* logs, T* total,
                T* ink, int nthreads) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int64_t b = 0; b < B; ++b) {
    T* tb = total + b * H * W;
    const int64_t* f0 = std::lower_bound(fid, fid + n, b * Tn);
    const int64_t* f1 = std::lower_bound(f0, fid + n, (b + 1) * Tn);
    for (int64_t f = f0 - fid; f < f1 - fid; ++f) {
      const T* lf = logs + off[f];
      for (int64_t r = 0; r < hh[f]; ++r) {
        T* row = tb + (r0[f] + r) * W + c0[f];
        const T* lr = lf + r * ww[f];
#pragma omp simd
        for (int64_t c = 0; c < ww[f]; ++c) row[c] += lr[c];
      }
    }
    T* ib = ink + b * H * W;
#pragma omp simd
    for (int64_t i = 0; i < H * W; ++i) ib[i] = T(1) - std::exp(tb[i]);
  }
}

template <typename T>
void backward(const T* poly, const T* gate, const T* ex, const int64_t* fid, const int64_t* r0, const int64_t* c0,
              const int64_t* hh, const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d,
              double max_cover_d, double cap_d, int64_t Tn, int64_t H, int64_t W, const int32_t* nearest,
              const T* alpha_in, const T* dist_in, const T* gtotal, T* grad_poly, T* grad_gate, T* grad_ex,
              int need_ex, int nthreads) {
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
  const T cap = cap_d < 1e300 ? T(cap_d) : T(INFINITY);
#pragma omp parallel for schedule(dynamic, 4) num_threads(nthreads)
  for (int64_t f = 0; f < n; ++f) {
    const int64_t src = fid[f];
    const T* pf = poly + src * P * 2;
    T* gp = grad_poly + src * P * 2;
    for (int64_t j = 0; j < 2 * P; ++j) gp[j] = T(0);  // (the caller need not zero the kept frames' rows)
    const T g = gate[src], e = ex[src];
    const T* gt = gtotal + (src / Tn) * H * W;  // this frame's batch item's d loss / d total
    T gg = 0, ge = 0;
    int64_t o = off[f];
    for (int64_t r = 0; r < hh[f]; ++r) {
      const T py = T(r0[f] + r) + T(0.5);
      const T* gtr = gt + (r0[f] + r) * W + c0[f];
      for (int64_t c = 0; c < ww[f]; ++c, ++o) {
        const T G = gtr[c];
        if (G == T(0)) continue;
        const T px = T(c0[f] + c) + T(0.5);
        const int32_t code = nearest[o];
        const T sign = code > 0 ? T(1) : T(-1);
        const int64_t j = (code > 0 ? code : -code) - 1, k = (j + 1 == P) ? 0 : j + 1;
        const T ax = pf[2 * j], ay = pf[2 * j + 1];
        const T fx = pf[2 * k] - ax, fy = pf[2 * k + 1] - ay;
        const T ee_raw = fx * fx + fy * fy;
        const bool ee_clamped = !(ee_raw > T(1e-20));
        const T ee = ee_clamped ? T(1e-20) : ee_raw;
        const T vx = px - ax, vy = py - ay;
        const T t_raw = (vx * fx + vy * fy) / ee;
        const bool t_free = t_raw > T(0) && t_raw < T(1);
        const T tt = t_raw < T(0) ? T(0) : (t_raw > T(1) ? T(1) : t_raw);
        const T gx = vx - tt * fx, gy = vy - tt * fy;
        const T dist = dist_in[o];  // sqrt(gx^2 + gy^2 + 1e-18), from the forward pass
        const T alpha = alpha_in[o];
        const T cover_raw = g * alpha;
        if (need_ex) ge += G * std::log1p(-(cover_raw > max_cover ? max_cover : cover_raw));
        if (cover_raw > max_cover) continue;  // clamped: no gradient to gate or geometry
        const T dcover = -G * e / (T(1) - cover_raw);
        gg += dcover * alpha;
        if (!(dist_in[o] < cap)) continue;  // min(dist, cap) at its cap: no gradient to the geometry
        const T dsdf = dcover * g * alpha * (T(1) - alpha) * inv_eps;
        const T ddist = dsdf * sign;
        // dist = |v - t f| with v = q - a; through gx, gy:
        const T dgx = ddist * gx / dist, dgy = ddist * gy / dist;
        // gx = vx - t fx, gy = vy - t fy; dv = dg; df = -t dg; dt = -(dg . f).
        T dvx = dgx, dvy = dgy, dfx = -tt * dgx, dfy = -tt * dgy;
        if (t_free) {
          const T dt = -(dgx * fx + dgy * fy);
          // t = (v . f) / ee.
          dvx += dt * fx / ee;
          dvy += dt * fy / ee;
          dfx += dt * vx / ee;
          dfy += dt * vy / ee;
          if (!ee_clamped) {
            const T dee = -dt * t_raw / ee;
            dfx += dee * 2 * fx;
            dfy += dee * 2 * fy;
          }
        }
        // v = q - a, f = b - a.
        gp[2 * j] += -dvx - dfx;
        gp[2 * j + 1] += -dvy - dfy;
        gp[2 * k] += dfx;
        gp[2 * k + 1] += dfy;
      }
    }
    grad_gate[src] = gg;
    grad_ex[src] = ge;
  }
}

// The image loss of eq. (6) (raster.image_loss) in two passes over each image. loss_sums: per image b,
// sums[b] = (sum BCE, sum p t, sum p, sum t, sum |p - t|, sum w BCE, sum w), accumulated in double, with
// BCE = -(t log q + (1 - t) log1p(-q)), q = clamp(p, eps, 1 - eps). loss_grad: d loss / d p from the
// per-image coefficients the caller derives from those sums:
//     g = dBCE/dq [q = p] (a + bw[b] w) + k1[b] t + k0[b] + l1c sign(p - t),
// dBCE/dq = -t / q + (1 - t) / (1 - q), zero where the clamp is active (as torch.clamp's gradient).
template <typename T>
void loss_sums(const T* pred, const T* tgt, const T* w, int64_t B, int64_t N, double eps_d, double* sums,
               int nthreads) {
  const T eps = T(eps_d), hi = T(1) - T(eps_d);
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int64_t b = 0; b < B; ++b) {
    const T* p = pred + b * N;
    const T* t = tgt + b * N;
    const T* wb = w + b * N;
    double s_bce = 0, s_pt = 0, s_p = 0, s_t = 0, s_abs = 0, s_wbce = 0, s_w = 0;
#pragma omp simd reduction(+ : s_bce, s_pt, s_p, s_t, s_abs, s_wbce, s_w)
    for (int64_t i = 0; i < N; ++i) {
      const T q = p[i] < eps ? eps : (p[i] > hi ? hi : p[i]);
      const T bce = -(t[i] * std::log(q) + (T(1) - t[i]) * std::log1p(-q));
      s_bce += double(bce);
      s_pt += double(p[i] * t[i]);
      s_p += double(p[i]);
      s_t += double(t[i]);
      s_abs += double(std::fabs(p[i] - t[i]));
      s_wbce += double(wb[i] * bce);
      s_w += double(wb[i]);
    }
    double* o = sums + b * 7;
    o[0] = s_bce; o[1] = s_pt; o[2] = s_p; o[3] = s_t; o[4] = s_abs; o[5] = s_wbce; o[6] = s_w;
  }
}

template <typename T>
void loss_grad(const T* pred, const T* tgt, const T* w, int64_t B, int64_t N, double eps_d, double a_d,
               const double* bw, const double* k1, const double* k0, double l1c_d, T* grad, int nthreads) {
  const T eps = T(eps_d), hi = T(1) - T(eps_d), a = T(a_d), l1c = T(l1c_d);
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int64_t b = 0; b < B; ++b) {
    const T* p = pred + b * N;
    const T* t = tgt + b * N;
    const T* wb = w + b * N;
    T* g = grad + b * N;
    const T bwb = T(bw[b]), k1b = T(k1[b]), k0b = T(k0[b]);
#pragma omp simd
    for (int64_t i = 0; i < N; ++i) {
      const T d = p[i] - t[i];
      const bool free = p[i] >= eps && p[i] <= hi;
      const T dbce = free ? (-t[i] / p[i] + (T(1) - t[i]) / (T(1) - p[i])) : T(0);
      const T sgn = d > T(0) ? T(1) : (d < T(0) ? T(-1) : T(0));
      g[i] = dbce * (a + bwb * wb[i]) + k1b * t[i] + k0b + l1c * sgn;
    }
  }
}

}  // namespace

extern "C" {
#define CB_ENTRIES(T, S)                                                                                              \
  void cb_raster_layout_##S(const T* poly, const T* gate, int64_t n, int64_t P, double margin, double gate_min,      \
                            int full, int64_t H, int64_t W, int64_t* r0, int64_t* c0, int64_t* hh, int64_t* ww,     \
                            int nthreads) {                                                                         \
    layout<T>(poly, gate, n, P, margin, gate_min, full, H, W, r0, c0, hh, ww, nthreads);                            \
  }                                                                                                                 \
  void cb_raster_forward_##S(const T* poly, const T* gate, const T* ex, const int64_t* fid, const int64_t* r0,      \
                             const int64_t* c0, const int64_t* hh, const int64_t* ww, const int64_t* off, int64_t n, \
                             int64_t P, double inv_eps, double max_cover, double cap, int64_t Tn, int64_t B,        \
                             int64_t H, int64_t W, T* logs, int32_t* nearest, T* alpha, T* dist, T* total, T* ink,  \
                             int nthreads) {                                                                        \
    /* logs null: per batch item, straight into total (null too: no backward, a scratch canvas) */                  \
    window_logs<T>(poly, gate, ex, fid, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, cap, logs, nearest, alpha,    \
                   dist, Tn, B, H, W, total, ink, nthreads);                                                        \
    if (logs) accumulate<T>(fid, r0, c0, hh, ww, off, n, Tn, B, H, W, logs, total, ink, nthreads);                  \
  }                                                                                                                 \
  void cb_raster_backward_##S(const T* poly, const T* gate, const T* ex, const int64_t* fid, const int64_t* r0,     \
                              const int64_t* c0, const int64_t* hh, const int64_t* ww, const int64_t* off,          \
                              int64_t n, int64_t P, double inv_eps, double max_cover, double cap, int64_t Tn,       \
                              int64_t B, int64_t H, int64_t W, const int32_t* nearest, const T* alpha,              \
                              const T* dist, const T* total, const T* grad_ink, T* gtotal, T* grad_poly,            \
                              T* grad_gate, T* grad_ex, int need_ex, int nthreads) {                                \
    /* ink = 1 - exp(total): d loss / d total = -grad_ink exp(total). */                                            \
    const int64_t N = B * H * W;                                                                                    \
    _Pragma("omp parallel for simd schedule(static) num_threads(nthreads)")                                         \
    for (int64_t i = 0; i < N; ++i) gtotal[i] = -grad_ink[i] * std::exp(total[i]);                                 \
    backward<T>(poly, gate, ex, fid, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, cap, Tn, H, W, nearest, alpha,   \
                dist, gtotal, grad_poly, grad_gate, grad_ex, need_ex, nthreads);                                    \
  }
CB_ENTRIES(float, f32)
CB_ENTRIES(double, f64)
#define CB_DECODE(T, S)                                                                                               \
  void cb_raster_decode_layout_##S(const T* mu, const T* sigma, const T* F, const T* M, const T* gate, int64_t n,    \
                                   int64_t P, int64_t K, double s, double size, double margin, double gate_min,      \
                                   int full, int64_t H, int64_t W, T* poly, int64_t* r0, int64_t* c0, int64_t* hh,   \
                                   int64_t* ww, int nthreads) {                                                     \
    decode_layout<T>(mu, sigma, F, M, gate, n, P, K, s, size, margin, gate_min, full, H, W, poly, r0, c0, hh, ww,    \
                     nthreads);                                                                                     \
  }                                                                                                                 \
  void cb_raster_decode_backward_##S(const T* sigma, const T* F, const T* Mt, const int64_t* fid, int64_t n,         \
                                     int64_t P, int64_t K, double s, const T* grad_poly, T* grad_mu,                \
                                     T* grad_sigma, T* grad_F, int nthreads) {                                      \
    decode_backward<T>(sigma, F, Mt, fid, n, P, K, s, grad_poly, grad_mu, grad_sigma, grad_F, nthreads);            \
  }
CB_DECODE(float, f32)
CB_DECODE(double, f64)
#define CB_LOSS(T, S)                                                                                                 \
  void cb_image_loss_sums_##S(const T* pred, const T* tgt, const T* w, int64_t B, int64_t N, double eps,             \
                              double* sums, int nthreads) {                                                         \
    loss_sums<T>(pred, tgt, w, B, N, eps, sums, nthreads);                                                          \
  }                                                                                                                 \
  void cb_image_loss_grad_##S(const T* pred, const T* tgt, const T* w, int64_t B, int64_t N, double eps, double a,   \
                              const double* bw, const double* k1, const double* k0, double l1c, T* grad,            \
                              int nthreads) {                                                                       \
    loss_grad<T>(pred, tgt, w, B, N, eps, a, bw, k1, k0, l1c, grad, nthreads);                                      \
  }
CB_LOSS(float, f32)
CB_LOSS(double, f64)
}
