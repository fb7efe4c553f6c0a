// Windowed soft-rasterizer kernels for callibench/forward/raster.py (native CPU backend).
//
// Frame f covers its own window of hh[f] x ww[f] pixels starting at (r0[f], c0[f]); its window
// pixels are stored consecutively from offset off[f] in the flat outputs. For each window pixel
// the forward pass finds the polygon's nearest segment and the crossing parity (even-odd rule),
// exactly as raster.polygon_sdf does, and writes
//     L = ex * log1p(-min(g * sigmoid(sdf * inv_eps), MAX_COVER)),
// keeping the nearest segment (signed by inside/outside) for the backward pass, which
// differentiates only that segment's distance (the gradient of a minimum is the gradient of its
// minimiser). Frames are independent, so both passes run in parallel over frames without races.
#include <cmath>
#include <cstdint>
#include <vector>

namespace {

template <typename T>
struct Seg {
  T ax, ay, ex, ey, inv_ee;
};

template <typename T>
inline T sigmoid(T x) {
  return x >= 0 ? T(1) / (T(1) + std::exp(-x)) : std::exp(x) / (T(1) + std::exp(x));
}

// Segment pruning per pixel (exact). The segments are grouped 8 by 8 along the contour, each group
// with its bounding box. A pixel's nearest distance is at most its distance U to the segment that was
// nearest for the previously visited pixel (a neighbour), so only groups whose box lies within U of
// the pixel are searched: a segment of another group is strictly farther than the minimum and can
// be neither the minimiser nor, in index order, the first minimiser (the same segment, the same
// bits). With a clamp (cap < inf: the distance enters as min(dist, cap)) the search radius is at
// most cap; a pixel with no group within it is at min(dist, cap) = cap.
constexpr int64_t GROUP = 8;

template <typename T>
inline T seg_d2(T px, T py, T ax, T ay, T sx, T sy, T iee) {
  const T wx = px - ax, wy = py - ay;
  T t = (wx * sx + wy * sy) * iee;
  t = t < T(0) ? T(0) : t;
  t = t > T(1) ? T(1) : t;
  const T dx = wx - t * sx, dy = wy - t * sy;
  return dx * dx + dy * dy;
}

template <typename T>
void forward(const T* poly, const T* gate, const T* ex, const int64_t* r0, const int64_t* c0, const int64_t* hh,
             const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d, double max_cover_d,
             double cap_d, const int64_t* bidx, int64_t H, int64_t W, T* out, int32_t* nearest, int64_t* flat,
             T* alpha_out, T* dist_out, int nthreads) {
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
  const T cap = cap_d < 1e300 ? T(cap_d) : T(INFINITY);
  const T cap2 = cap * cap;
  const int64_t G = (P + GROUP - 1) / GROUP;
#pragma omp parallel num_threads(nthreads)
  {
    std::vector<T> AX(P), AY(P), BY(P), EX(P), EY(P), IEE(P), GLX(G), GHX(G), GLY(G), GHY(G), GD2(G);
    std::vector<int64_t> xs;
    xs.reserve(P);
#pragma omp for schedule(dynamic, 4)
    for (int64_t f = 0; f < n; ++f) {
      const T* pf = poly + f * P * 2;
      for (int64_t q = 0; q < G; ++q) {
        GLX[q] = GLY[q] = T(INFINITY);
        GHX[q] = GHY[q] = -T(INFINITY);
      }
      for (int64_t j = 0; j < P; ++j) {
        const int64_t k = (j + 1 == P) ? 0 : j + 1;
        AX[j] = pf[2 * j];
        AY[j] = pf[2 * j + 1];
        EX[j] = pf[2 * k] - AX[j];
        EY[j] = pf[2 * k + 1] - AY[j];
        BY[j] = pf[2 * k + 1];
        const T ee = EX[j] * EX[j] + EY[j] * EY[j];
        IEE[j] = T(1) / (ee > T(1e-20) ? ee : T(1e-20));
        const int64_t q = j / GROUP;
        GLX[q] = std::min(GLX[q], std::min(AX[j], pf[2 * k]));
        GHX[q] = std::max(GHX[q], std::max(AX[j], pf[2 * k]));
        GLY[q] = std::min(GLY[q], std::min(AY[j], BY[j]));
        GHY[q] = std::max(GHY[q], std::max(AY[j], BY[j]));
      }
      const T g = gate[f], e = ex[f];
      const T* ax = AX.data(); const T* ay = AY.data(); const T* by = BY.data();
      const T* sx = EX.data(); const T* sy = EY.data(); const T* iee = IEE.data();
      const T* glx = GLX.data(); const T* ghx = GHX.data(); const T* gly = GLY.data(); const T* ghy = GHY.data();
      T* gd2 = GD2.data();
      int64_t o = off[f];
      int64_t prev = 0, row_first = 0;  // nearest segment of the previous pixel, of the row's first pixel
      bool have_prev = false;
      for (int64_t r = 0; r < hh[f]; ++r) {
        const T py = T(r0[f] + r) + T(0.5);
        // Crossing number of the ray to +x, once per row: the edges straddling the row and, for each,
        // the test (w x e) e_y < 0 of the torch implementation, which is linear in px: a px-threshold.
        xs.clear();
        for (int64_t j = 0; j < P; ++j) {
          if ((ay[j] > py) != (by[j] > py)) xs.push_back(j);
        }
        if (have_prev) prev = row_first;  // the pixel above the row's first one
        for (int64_t c = 0; c < ww[f]; ++c, ++o) {
          const T px = T(c0[f] + c) + T(0.5);
          int crossings = 0;
          for (int64_t j : xs) {
            const T wx = px - ax[j], wy = py - ay[j];
            crossings += int((wx * sy[j] - wy * sx[j]) * sy[j] < T(0));
          }
          const bool inside = crossings & 1;
          T bound2 = have_prev ? seg_d2(px, py, ax[prev], ay[prev], sx[prev], sy[prev], iee[prev]) : T(INFINITY);
          if (bound2 > cap2) bound2 = cap2;
          bound2 = bound2 * T(1.0001) + T(1e-6);  // slack for rounding: searching more is always exact
#pragma omp simd
          for (int64_t q = 0; q < G; ++q) {
            T dx = glx[q] - px, dy = gly[q] - py;
            const T dx2 = px - ghx[q], dy2 = py - ghy[q];
            dx = dx > dx2 ? dx : dx2;
            dy = dy > dy2 ? dy : dy2;
            dx = dx > T(0) ? dx : T(0);
            dy = dy > T(0) ? dy : T(0);
            gd2[q] = dx * dx + dy * dy;
          }
          T best = INFINITY;
          int64_t bi = -1;
          for (int64_t q0 = 0; q0 < G; q0 += 64) {
            // The groups within the bound as bits, visited in order (no branch per group).
            uint64_t mask = 0;
            const int64_t q1 = std::min(G, q0 + 64);
            for (int64_t q = q0; q < q1; ++q) mask |= uint64_t(gd2[q] <= bound2) << (q - q0);
            while (mask) {
              const int64_t q = q0 + __builtin_ctzll(mask);
              mask &= mask - 1;
              const int64_t j0 = q * GROUP, j1 = std::min(P, j0 + GROUP);
              T d[GROUP];
#pragma omp simd
              for (int64_t j = j0; j < j1; ++j) d[j - j0] = seg_d2(px, py, ax[j], ay[j], sx[j], sy[j], iee[j]);
              for (int64_t j = j0; j < j1; ++j) {  // strict: the first minimiser in index order, as argmin
                const bool lt = d[j - j0] < best;
                best = lt ? d[j - j0] : best;
                bi = lt ? j : bi;
              }
            }
          }
          T dist = cap;
          if (bi >= 0) {
            // The differentiable path recomputes the nearest segment's distance the same way.
            const T vx = px - ax[bi], vy = py - ay[bi];
            T tt = (vx * sx[bi] + vy * sy[bi]) * iee[bi];
            tt = tt < T(0) ? T(0) : (tt > T(1) ? T(1) : tt);
            const T gx = vx - tt * sx[bi], gy = vy - tt * sy[bi];
            dist = std::sqrt(gx * gx + gy * gy + T(1e-18));
            if (!(dist < cap)) dist = cap;
            prev = bi;
            if (c == 0) row_first = bi;
            have_prev = true;
          } else {
            bi = 0;
          }
          const T sdf = inside ? dist : -dist;
          const T alpha = sigmoid(sdf * inv_eps);
          T cover = g * alpha;
          if (cover > max_cover) cover = max_cover;
          out[o] = e * std::log1p(-cover);
          alpha_out[o] = alpha;
          dist_out[o] = dist;
          nearest[o] = inside ? int32_t(bi + 1) : -int32_t(bi + 1);
          flat[o] = (bidx[f] * H + r0[f] + r) * W + c0[f] + c;
        }
      }
    }
  }
}

template <typename T>
void backward(const T* poly, const T* gate, const T* ex, const int64_t* r0, const int64_t* c0, const int64_t* hh,
              const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d, double max_cover_d,
              double cap_d, const int32_t* nearest, const T* alpha_in, const T* dist_in, const T* grad_out,
              T* grad_poly, T* grad_gate, T* grad_ex, int need_ex, int nthreads) {
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
  const T cap = cap_d < 1e300 ? T(cap_d) : T(INFINITY);
#pragma omp parallel for schedule(dynamic, 4) num_threads(nthreads)
  for (int64_t f = 0; f < n; ++f) {
    const T* pf = poly + f * P * 2;
    T* gp = grad_poly + f * P * 2;
    const T g = gate[f], e = ex[f];
    T gg = 0, ge = 0;
    int64_t o = off[f];
    for (int64_t r = 0; r < hh[f]; ++r) {
      const T py = T(r0[f] + r) + T(0.5);
      for (int64_t c = 0; c < ww[f]; ++c, ++o) {
        const T G = grad_out[o];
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
    grad_gate[f] = gg;
    grad_ex[f] = ge;
  }
}

}  // namespace

extern "C" {
#define CB_ARGS(T)                                                                                                   \
  const T *poly, const T *gate, const T *ex, const int64_t *r0, const int64_t *c0, const int64_t *hh, const int64_t *ww, \
      const int64_t *off, int64_t n, int64_t P, double inv_eps, double max_cover, double cap
#define CB_FWD(T, NAME)                                                                                             \
  void NAME(CB_ARGS(T), const int64_t* bidx, int64_t H, int64_t W, T* out, int32_t* nearest, int64_t* flat, T* alpha, \
            T* dist, int nthreads) {                                                                                  \
    forward<T>(poly, gate, ex, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, cap, bidx, H, W, out, nearest, flat,    \
               alpha, dist, nthreads);                                                                                \
  }
#define CB_BWD(T, NAME)                                                                                              \
  void NAME(CB_ARGS(T), const int32_t* nearest, const T* alpha, const T* dist, const T* grad_out, T* grad_poly,        \
            T* grad_gate, T* grad_ex, int need_ex, int nthreads) {                                                   \
    backward<T>(poly, gate, ex, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, cap, nearest, alpha, dist, grad_out,   \
                grad_poly, grad_gate, grad_ex, need_ex, nthreads);                                                   \
  }
CB_FWD(float, cb_raster_forward_f32)
CB_FWD(double, cb_raster_forward_f64)
CB_BWD(float, cb_raster_backward_f32)
CB_BWD(double, cb_raster_backward_f64)
}
