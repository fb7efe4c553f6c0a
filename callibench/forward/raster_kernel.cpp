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

template <typename T>
void forward(const T* poly, const T* gate, const T* ex, const int64_t* r0, const int64_t* c0, const int64_t* hh,
             const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d, double max_cover_d,
             const int64_t* bidx, int64_t H, int64_t W, T* out, int32_t* nearest, int64_t* flat, T* alpha_out,
             T* dist_out, int nthreads) {
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
#pragma omp parallel num_threads(nthreads)
  {
    // Segments as separate arrays so that the search over them vectorises (omp simd).
    std::vector<T> AX(P), AY(P), BY(P), EX(P), EY(P), IEE(P), D2(P);
    std::vector<int64_t> xs;
    xs.reserve(P);
#pragma omp for schedule(dynamic, 4)
    for (int64_t f = 0; f < n; ++f) {
      const T* pf = poly + f * P * 2;
      for (int64_t j = 0; j < P; ++j) {
        const int64_t k = (j + 1 == P) ? 0 : j + 1;
        AX[j] = pf[2 * j];
        AY[j] = pf[2 * j + 1];
        EX[j] = pf[2 * k] - AX[j];
        EY[j] = pf[2 * k + 1] - AY[j];
        BY[j] = pf[2 * k + 1];
        const T ee = EX[j] * EX[j] + EY[j] * EY[j];
        IEE[j] = T(1) / (ee > T(1e-20) ? ee : T(1e-20));
      }
      const T g = gate[f], e = ex[f];
      int64_t o = off[f];
      const T* ax = AX.data(); const T* ay = AY.data(); const T* by = BY.data();
      const T* sx = EX.data(); const T* sy = EY.data(); const T* iee = IEE.data();
      T* d2 = D2.data();
      for (int64_t r = 0; r < hh[f]; ++r) {
        const T py = T(r0[f] + r) + T(0.5);
        // Crossing number of the ray to +x, once per row: the edges straddling the row and, for each,
        // the test (w x e) e_y < 0 of the torch implementation, which is linear in px: a px-threshold.
        xs.clear();
        for (int64_t j = 0; j < P; ++j) {
          if ((ay[j] > py) != (by[j] > py)) xs.push_back(j);
        }
        for (int64_t c = 0; c < ww[f]; ++c, ++o) {
          const T px = T(c0[f] + c) + T(0.5);
          T best = INFINITY;
          int crossings = 0;
          for (int64_t j : xs) {
            const T wx = px - ax[j], wy = py - ay[j];
            crossings += int((wx * sy[j] - wy * sx[j]) * sy[j] < T(0));
          }
#pragma omp simd reduction(min : best)
          for (int64_t j = 0; j < P; ++j) {
            const T wx = px - ax[j], wy = py - ay[j];
            T t = (wx * sx[j] + wy * sy[j]) * iee[j];
            t = t < T(0) ? T(0) : t;
            t = t > T(1) ? T(1) : t;
            const T dx = wx - t * sx[j], dy = wy - t * sy[j];
            const T q = dx * dx + dy * dy;
            d2[j] = q;
            best = q < best ? q : best;
          }
          int32_t bi = 0;
          while (bi + 1 < P && d2[bi] != best) ++bi;  // the first minimiser, as argmin
          const bool inside = crossings & 1;
          // The differentiable path recomputes the nearest segment's distance the same way.
          const T vx = px - ax[bi], vy = py - ay[bi];
          T tt = (vx * sx[bi] + vy * sy[bi]) * iee[bi];
          tt = tt < T(0) ? T(0) : (tt > T(1) ? T(1) : tt);
          const T gx = vx - tt * sx[bi], gy = vy - tt * sy[bi];
          const T dist = std::sqrt(gx * gx + gy * gy + T(1e-18));
          const T sdf = inside ? dist : -dist;
          const T alpha = sigmoid(sdf * inv_eps);
          T cover = g * alpha;
          if (cover > max_cover) cover = max_cover;
          out[o] = e * std::log1p(-cover);
          alpha_out[o] = alpha;
          dist_out[o] = dist;
          nearest[o] = inside ? bi + 1 : -(bi + 1);
          flat[o] = (bidx[f] * H + r0[f] + r) * W + c0[f] + c;
        }
      }
    }
  }
}

template <typename T>
void backward(const T* poly, const T* gate, const T* ex, const int64_t* r0, const int64_t* c0, const int64_t* hh,
              const int64_t* ww, const int64_t* off, int64_t n, int64_t P, double inv_eps_d, double max_cover_d,
              const int32_t* nearest, const T* alpha_in, const T* dist_in, const T* grad_out, T* grad_poly,
              T* grad_gate, T* grad_ex, int need_ex, int nthreads) {
  const T inv_eps = T(inv_eps_d), max_cover = T(max_cover_d);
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
      const int64_t *off, int64_t n, int64_t P, double inv_eps, double max_cover
#define CB_FWD(T, NAME)                                                                                             \
  void NAME(CB_ARGS(T), const int64_t* bidx, int64_t H, int64_t W, T* out, int32_t* nearest, int64_t* flat, T* alpha, \
            T* dist, int nthreads) {                                                                                  \
    forward<T>(poly, gate, ex, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, bidx, H, W, out, nearest, flat, alpha,   \
               dist, nthreads);                                                                                       \
  }
#define CB_BWD(T, NAME)                                                                                              \
  void NAME(CB_ARGS(T), const int32_t* nearest, const T* alpha, const T* dist, const T* grad_out, T* grad_poly,        \
            T* grad_gate, T* grad_ex, int need_ex, int nthreads) {                                                   \
    backward<T>(poly, gate, ex, r0, c0, hh, ww, off, n, P, inv_eps, max_cover, nearest, alpha, dist, grad_out,        \
                grad_poly, grad_gate, grad_ex, need_ex, nthreads);                                                   \
  }
CB_FWD(float, cb_raster_forward_f32)
CB_FWD(double, cb_raster_forward_f64)
CB_BWD(float, cb_raster_backward_f32)
CB_BWD(double, cb_raster_backward_f64)
}
