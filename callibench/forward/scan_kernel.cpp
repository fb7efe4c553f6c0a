// Selective scan of callibench/forward/mamba.py (native CPU backend), forward and backward.
//
//   h_t = exp(delta_t A) * h_{t-1} + delta_t B_t u_t,   y_t = C_t . h_t + D u_t     (per channel d)
//
// u: (Bt, T, Dm) contiguous; delta: (Bt, T, Dm) contiguous, or with SOFTPLUS the pre-activation x of
// delta = softplus(x) (torch's softplus: x above 20 passes through); A: (Dm, N); D: (Dm); B, C: (Bt, T, N)
// with frame stride ldbc (so they may be column blocks of one projection's output). With a gate z
// (frame stride ldz; null for none) the output is y_t * SiLU(z_t) and the ungated y_t is kept (ypre) for
// the backward pass. Batch items are independent and run in parallel.
//
// The state is held state-major, h[n][d] (N, Dm), so every inner loop runs over the channels d
// (contiguous in u, delta, y and their gradients) as SIMD lanes: y_t accumulates per channel with no
// horizontal sum; only d loss / d B_t and d loss / d C_t sum over the channels, once per (t, n). The
// forward pass keeps the state every K frames (ckpt: (Bt, T/K + 1, N, Dm)); the backward pass
// recomputes each K-frame segment's states from its checkpoint and runs the recurrence's adjoint
// backwards through it, so no (Bt, T, Dm, N) tensor is ever stored.
// Built with reassociation (see native.py): the channel sums vectorise; there are no infinities or NaNs.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

constexpr int SOFTPLUS = 1;  // delta is softplus' pre-activation
constexpr int NO_GRAD_A = 2;  // backward: d loss / d A not wanted (gA left as zeros)
constexpr int NO_CKPT = 4;    // forward: no backward follows (no checkpoints or ungated outputs stored)

// exp for the decays exp(delta A) (arguments <= 0), inlined so the state loops vectorise without a
// vector-math call per 8 lanes: Cephes' expf (Cody-Waite reduction by ln 2, degree-6 polynomial, 2^n by
// the exponent bits); relative error <= 8.4e-8 (1.4 ulp) on [-87, 0], 0 below -87.3 (exp < 1.2e-38
// there), arguments above 88 clamped. double keeps std::exp.
inline float decay_exp(float x) {
  x = x > 88.0f ? 88.0f : x;
  const float fn = std::floor(x * 1.44269504088896341f + 0.5f);
  const float r = (x - fn * 0.693359375f) - fn * -2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(fn) + 127) << 23;
  return x < -87.3f ? 0.0f : p * __builtin_bit_cast(float, bits);
}
inline double decay_exp(double x) { return std::exp(x); }

// A (Dm, N) -> AT (N, Dm).
template <typename T>
std::vector<T> transpose_A(const T* A, int64_t Dm, int64_t N) {
  std::vector<T> AT(N * Dm);
  for (int64_t d = 0; d < Dm; ++d)
    for (int64_t n = 0; n < N; ++n) AT[n * Dm + d] = A[d * N + n];
  return AT;
}

// One frame's steps delta (and delta u) from its row x of delta or of its pre-activation.
template <typename T>
inline void frame_steps(const T* x, const T* ut, int64_t Dm, bool softplus, T* dl, T* du) {
  if (softplus) {
#pragma omp simd
    for (int64_t d = 0; d < Dm; ++d) {
      const T v = x[d];
      dl[d] = v > T(20) ? v : std::log1p(std::exp(v));
    }
  } else {
    std::memcpy(dl, x, sizeof(T) * Dm);
  }
#pragma omp simd
  for (int64_t d = 0; d < Dm; ++d) du[d] = dl[d] * ut[d];
}

template <typename T>
void scan_forward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z, int64_t Bt,
                  int64_t Tn, int64_t Dm, int64_t N, int64_t K, int64_t ldbc, int64_t ldz, T* y, T* ypre, T* ckpt,
                  int flags, int nthreads) {
  const int64_t nck = (Tn + K - 1) / K + 1;
  const std::vector<T> AT = transpose_A(A, Dm, N);
  const bool sp = flags & SOFTPLUS, keep = !(flags & NO_CKPT);
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    std::vector<T> h(N * Dm, T(0)), dl(Dm), du(Dm), acc(Dm);
    T* ck = keep ? ckpt + b * nck * N * Dm : nullptr;
    for (int64_t t = 0; t < Tn; ++t) {
      if (keep && t % K == 0) std::memcpy(ck + (t / K) * N * Dm, h.data(), sizeof(T) * N * Dm);
      const int64_t r = b * Tn + t;
      const T* ut = u + r * Dm;
      const T* Bt_ = B + r * ldbc;
      const T* Ct = C + r * ldbc;
      frame_steps(delta + r * Dm, ut, Dm, sp, dl.data(), du.data());
#pragma omp simd
      for (int64_t d = 0; d < Dm; ++d) acc[d] = T(0);
      for (int64_t n = 0; n < N; ++n) {
        const T bn = Bt_[n], cn = Ct[n];
        T* hn = h.data() + n * Dm;
        const T* An = AT.data() + n * Dm;
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) {
          const T v = decay_exp(dl[d] * An[d]) * hn[d] + du[d] * bn;
          hn[d] = v;
          acc[d] += cn * v;
        }
      }
      T* yt = y + r * Dm;
      if (z && keep) {
        const T* zt = z + r * ldz;
        T* yp = ypre + r * Dm;
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) {
          const T v = acc[d] + D[d] * ut[d], zz = zt[d];
          yp[d] = v;
          yt[d] = v * (zz / (T(1) + std::exp(-zz)));  // y * SiLU(z)
        }
      } else if (z) {
        const T* zt = z + r * ldz;
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) {
          const T v = acc[d] + D[d] * ut[d], zz = zt[d];
          yt[d] = v * (zz / (T(1) + std::exp(-zz)));
        }
      } else {
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) yt[d] = acc[d] + D[d] * ut[d];
      }
    }
  }
}

template <typename T>
void scan_backward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z,
                   const T* ypre, int64_t Bt, int64_t Tn, int64_t Dm, int64_t N, int64_t K, int64_t ldbc, int64_t ldz,
                   const T* ckpt, const T* gy, T* gu, T* gdelta, T* gA_part, T* gB, T* gC, T* gD_part, T* gz,
                   int flags, int nthreads) {
  const int64_t nck = (Tn + K - 1) / K + 1;
  const std::vector<T> AT = transpose_A(A, Dm, N);
  const bool sp = flags & SOFTPLUS, want_gA = !(flags & NO_GRAD_A);
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    std::vector<T> hs((K + 1) * N * Dm);  // states h_{s-1} .. h_{e-1} of one segment, each (N, Dm)
    std::vector<T> as(K * N * Dm);        // their decays exp(delta_t A)
    std::vector<T> gh(N * Dm, T(0)), gAT(N * Dm, T(0)), dl(Dm), du(Dm), g(Dm), gdel(Dm), guu(Dm);
    T* gD = gD_part + b * Dm;
    const T* ck = ckpt + b * nck * N * Dm;
    for (int64_t seg = (Tn - 1) / K; seg >= 0; --seg) {
      const int64_t s = seg * K, e = (s + K < Tn) ? s + K : Tn;
      std::memcpy(hs.data(), ck + seg * N * Dm, sizeof(T) * N * Dm);
      for (int64_t t = s; t < e; ++t) {  // recompute the segment's states
        const int64_t r = b * Tn + t;
        const T* Bt_ = B + r * ldbc;
        const T* hp = hs.data() + (t - s) * N * Dm;
        T* hc = hs.data() + (t - s + 1) * N * Dm;
        T* at = as.data() + (t - s) * N * Dm;
        frame_steps(delta + r * Dm, u + r * Dm, Dm, sp, dl.data(), du.data());
        for (int64_t n = 0; n < N; ++n) {
          const T bn = Bt_[n];
          const T* An = AT.data() + n * Dm;
#pragma omp simd
          for (int64_t d = 0; d < Dm; ++d) {
            const T a = decay_exp(dl[d] * An[d]);
            at[n * Dm + d] = a;
            hc[n * Dm + d] = a * hp[n * Dm + d] + du[d] * bn;
          }
        }
      }
      for (int64_t t = e - 1; t >= s; --t) {
        const int64_t r = b * Tn + t;
        const T* ut = u + r * Dm;
        const T* Bt_ = B + r * ldbc;
        const T* Ct = C + r * ldbc;
        const T* gyt = gy + r * Dm;
        const T* hp = hs.data() + (t - s) * N * Dm;
        const T* hc = hs.data() + (t - s + 1) * N * Dm;
        const T* at = as.data() + (t - s) * N * Dm;
        T* gBt = gB + r * N;
        T* gCt = gC + r * N;
        frame_steps(delta + r * Dm, ut, Dm, sp, dl.data(), du.data());
        if (z) {  // through the gate: d/dy (y SiLU(z)) = SiLU(z), d/dz = y s (1 + z (1 - s)), s = sigmoid(z)
          const T* zt = z + r * ldz;
          const T* yp = ypre + r * Dm;
          T* gzt = gz + r * Dm;
#pragma omp simd
          for (int64_t d = 0; d < Dm; ++d) {
            const T zz = zt[d], sg = T(1) / (T(1) + std::exp(-zz));
            g[d] = gyt[d] * (zz * sg);
            gzt[d] = gyt[d] * yp[d] * (sg * (T(1) + zz * (T(1) - sg)));
          }
        } else {
          std::memcpy(g.data(), gyt, sizeof(T) * Dm);
        }
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) {
          gD[d] += g[d] * ut[d];
          gdel[d] = T(0);
          guu[d] = g[d] * D[d];
        }
        for (int64_t n = 0; n < N; ++n) {
          const T bn = Bt_[n], cn = Ct[n];
          const T* An = AT.data() + n * Dm;
          const T* an = at + n * Dm;
          const T* hpn = hp + n * Dm;
          const T* hcn = hc + n * Dm;
          T* ghn = gh.data() + n * Dm;
          T* gAn = gAT.data() + n * Dm;
          T sc = 0, sb = 0;
          if (want_gA) {
#pragma omp simd reduction(+ : sc, sb)
            for (int64_t d = 0; d < Dm; ++d) {
              const T gd = g[d], a = an[d];
              const T G = ghn[d] + gd * cn;  // d loss / d h_t
              sc += gd * hcn[d];
              const T gaa = G * hpn[d] * a;  // d loss / d (delta_t A) through the decay
              const T Gb = G * bn;
              gdel[d] += gaa * An[d] + Gb * ut[d];
              gAn[d] += gaa * dl[d];
              sb += G * du[d];
              guu[d] += Gb * dl[d];
              ghn[d] = G * a;  // d loss / d h_{t-1}
            }
          } else {  // the same without d loss / d A (A frozen: one load, store and FMA less per state)
#pragma omp simd reduction(+ : sc, sb)
            for (int64_t d = 0; d < Dm; ++d) {
              const T gd = g[d], a = an[d];
              const T G = ghn[d] + gd * cn;
              sc += gd * hcn[d];
              const T Gb = G * bn;
              gdel[d] += G * hpn[d] * a * An[d] + Gb * ut[d];
              sb += G * du[d];
              guu[d] += Gb * dl[d];
              ghn[d] = G * a;
            }
          }
          gCt[n] += sc;
          gBt[n] += sb;
        }
        T* gut = gu + r * Dm;
        T* gdt = gdelta + r * Dm;
        std::memcpy(gut, guu.data(), sizeof(T) * Dm);
        if (sp) {  // torch's softplus backward: g * sigmoid(x), x above 20 passes g through
          const T* xt = delta + r * Dm;
#pragma omp simd
          for (int64_t d = 0; d < Dm; ++d) {
            const T v = xt[d], ez = std::exp(v);
            gdt[d] = v > T(20) ? gdel[d] : gdel[d] * ez / (ez + T(1));
          }
        } else {
          std::memcpy(gdt, gdel.data(), sizeof(T) * Dm);
        }
      }
    }
    T* gA = gA_part + b * Dm * N;
    for (int64_t d = 0; d < Dm; ++d)
      for (int64_t n = 0; n < N; ++n) gA[d * N + n] = gAT[n * Dm + d];
  }
}

// Causal depthwise convolution along time followed by SiLU (the Mamba block's input path), channels as
// SIMD lanes: pre[t, d] = bias[d] + sum_k w[d, k] x[t - (Kc - 1) + k, d] (x = 0 before the first frame),
// out = SiLU(pre). x: (Bt, T, Dm) with frame stride ldx; w: (Dm, Kc); pre, out: (Bt, T, Dm).
template <typename T>
void conv_silu_forward(const T* x, int64_t ldx, const T* w, const T* bias, int64_t Bt, int64_t Tn, int64_t Dm,
                       int64_t Kc, T* pre, T* out, int nthreads) {
  std::vector<T> wT(Kc * Dm);
  for (int64_t d = 0; d < Dm; ++d)
    for (int64_t k = 0; k < Kc; ++k) wT[k * Dm + d] = w[d * Kc + k];
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    for (int64_t t = 0; t < Tn; ++t) {
      T* p = pre + (b * Tn + t) * Dm;
      T* o = out + (b * Tn + t) * Dm;
      std::memcpy(p, bias, sizeof(T) * Dm);
      for (int64_t k = 0; k < Kc; ++k) {
        const int64_t s = t - (Kc - 1) + k;
        if (s < 0) continue;
        const T* xs = x + (b * Tn + s) * ldx;
        const T* wk = wT.data() + k * Dm;
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) p[d] += wk[d] * xs[d];
      }
#pragma omp simd
      for (int64_t d = 0; d < Dm; ++d) o[d] = p[d] / (T(1) + std::exp(-p[d]));
    }
  }
}

// Its adjoint: gx (Bt, T, Dm) dense, gw_part (Bt, Dm, Kc) and gb_part (Bt, Dm) per batch item (summed by the caller).
template <typename T>
void conv_silu_backward(const T* x, int64_t ldx, const T* w, const T* pre, const T* gout, int64_t Bt, int64_t Tn,
                        int64_t Dm, int64_t Kc, T* gx, T* gw_part, T* gb_part, int nthreads) {
  std::vector<T> wT(Kc * Dm);
  for (int64_t d = 0; d < Dm; ++d)
    for (int64_t k = 0; k < Kc; ++k) wT[k * Dm + d] = w[d * Kc + k];
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    std::vector<T> gwT(Kc * Dm, T(0)), gp(Tn * Dm);
    T* gb = gb_part + b * Dm;
    for (int64_t t = 0; t < Tn; ++t) {  // d loss / d pre, through SiLU
      const T* p = pre + (b * Tn + t) * Dm;
      const T* go = gout + (b * Tn + t) * Dm;
      T* g = gp.data() + t * Dm;
#pragma omp simd
      for (int64_t d = 0; d < Dm; ++d) {
        const T sg = T(1) / (T(1) + std::exp(-p[d]));
        g[d] = go[d] * (sg * (T(1) + p[d] * (T(1) - sg)));
        gb[d] += g[d];
      }
    }
    for (int64_t s = 0; s < Tn; ++s) {  // input frame s feeds outputs s .. s + Kc - 1
      const T* xs = x + (b * Tn + s) * ldx;
      T* gxs = gx + (b * Tn + s) * Dm;
#pragma omp simd
      for (int64_t d = 0; d < Dm; ++d) gxs[d] = T(0);
      for (int64_t k = 0; k < Kc; ++k) {
        const int64_t t = s + (Kc - 1) - k;
        if (t >= Tn) continue;
        const T* g = gp.data() + t * Dm;
        const T* wk = wT.data() + k * Dm;
        T* gwk = gwT.data() + k * Dm;
#pragma omp simd
        for (int64_t d = 0; d < Dm; ++d) {
          gxs[d] += wk[d] * g[d];
          gwk[d] += g[d] * xs[d];
        }
      }
    }
    T* gw = gw_part + b * Dm * Kc;
    for (int64_t d = 0; d < Dm; ++d)
      for (int64_t k = 0; k < Kc; ++k) gw[d * Kc + k] = gwT[k * Dm + d];
  }
}

}  // namespace

extern "C" {
#define CB_SCAN(T, SUF)                                                                                               \
  void cb_scan_forward_##SUF(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z,  \
                             int64_t Bt, int64_t Tn, int64_t Dm, int64_t N, int64_t K, int64_t ldbc, int64_t ldz,    \
                             T* y, T* ypre, T* ckpt, int flags, int nthreads) {                                      \
    scan_forward<T>(u, delta, A, B, C, D, z, Bt, Tn, Dm, N, K, ldbc, ldz, y, ypre, ckpt, flags, nthreads);            \
  }                                                                                                                   \
  void cb_scan_backward_##SUF(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z, \
                              const T* ypre, int64_t Bt, int64_t Tn, int64_t Dm, int64_t N, int64_t K, int64_t ldbc,  \
                              int64_t ldz, const T* ckpt, const T* gy, T* gu, T* gdelta, T* gA, T* gB, T* gC, T* gD,  \
                              T* gz, int flags, int nthreads) {                                                       \
    scan_backward<T>(u, delta, A, B, C, D, z, ypre, Bt, Tn, Dm, N, K, ldbc, ldz, ckpt, gy, gu, gdelta, gA, gB, gC, gD, \
                     gz, flags, nthreads);                                                                            \
  }                                                                                                                   \
  void cb_conv_silu_forward_##SUF(const T* x, int64_t ldx, const T* w, const T* bias, int64_t Bt, int64_t Tn,       \
                                  int64_t Dm, int64_t Kc, T* pre, T* out, int nthreads) {                            \
    conv_silu_forward<T>(x, ldx, w, bias, Bt, Tn, Dm, Kc, pre, out, nthreads);                                        \
  }                                                                                                                   \
  void cb_conv_silu_backward_##SUF(const T* x, int64_t ldx, const T* w, const T* pre, const T* gout, int64_t Bt,      \
                                   int64_t Tn, int64_t Dm, int64_t Kc, T* gx, T* gw, T* gb, int nthreads) {           \
    conv_silu_backward<T>(x, ldx, w, pre, gout, Bt, Tn, Dm, Kc, gx, gw, gb, nthreads);                                \
  }
CB_SCAN(float, f32)
CB_SCAN(double, f64)
}
