// Selective scan of callibench/forward/mamba.py (native CPU backend), forward and backward.
//
//   h_t = exp(delta_t A) * h_{t-1} + delta_t B_t u_t,   y_t = C_t . h_t + D u_t     (per channel d)
//
// u, delta: (Bt, T, Dm); B, C: (Bt, T, N); A: (Dm, N); D: (Dm). Batch items are independent and run
// in parallel. The forward pass keeps the state every K frames (ckpt: (Bt, T/K + 1, Dm, N)); the
// backward pass recomputes each K-frame segment's states from its checkpoint and runs the
// recurrence's adjoint backwards through it, so no (Bt, T, Dm, N) tensor is ever stored.
// Built with -ffast-math (see native.py): exp vectorises; there are no infinities or NaNs to keep.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

template <typename T>
void scan_forward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, int64_t Bt, int64_t Tn,
                  int64_t Dm, int64_t N, int64_t K, T* y, T* ckpt, int nthreads) {
  const int64_t nck = (Tn + K - 1) / K + 1;
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    std::vector<T> h(Dm * N, T(0));
    T* ck = ckpt + b * nck * Dm * N;
    for (int64_t t = 0; t < Tn; ++t) {
      if (t % K == 0) std::memcpy(ck + (t / K) * Dm * N, h.data(), sizeof(T) * Dm * N);
      const T* ut = u + (b * Tn + t) * Dm;
      const T* dt = delta + (b * Tn + t) * Dm;
      const T* Bt_ = B + (b * Tn + t) * N;
      const T* Ct = C + (b * Tn + t) * N;
      T* yt = y + (b * Tn + t) * Dm;
      for (int64_t d = 0; d < Dm; ++d) {
        const T dd = dt[d], du = dd * ut[d];
        T* hd = h.data() + d * N;
        const T* Ad = A + d * N;
        T acc = 0;
#pragma omp simd reduction(+ : acc)
        for (int64_t n = 0; n < N; ++n) {
          const T hn = std::exp(dd * Ad[n]) * hd[n] + du * Bt_[n];
          hd[n] = hn;
          acc += Ct[n] * hn;
        }
        yt[d] = acc + D[d] * ut[d];
      }
    }
  }
}

template <typename T>
void scan_backward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, int64_t Bt, int64_t Tn,
                   int64_t Dm, int64_t N, int64_t K, const T* ckpt, const T* gy, T* gu, T* gdelta, T* gA_part, T* gB,
                   T* gC, T* gD_part, int nthreads) {
  const int64_t nck = (Tn + K - 1) / K + 1;
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < Bt; ++b) {
    std::vector<T> hs((K + 1) * Dm * N);  // states h_{s-1} .. h_{e-1} of one segment
    std::vector<T> as(K * Dm * N);        // their decays exp(delta_t A)
    std::vector<T> gh(Dm * N, T(0));
    T* gA = gA_part + b * Dm * N;
    T* gD = gD_part + b * Dm;
    const T* ck = ckpt + b * nck * Dm * N;
    for (int64_t seg = (Tn - 1) / K; seg >= 0; --seg) {
      const int64_t s = seg * K, e = (s + K < Tn) ? s + K : Tn;
      std::memcpy(hs.data(), ck + seg * Dm * N, sizeof(T) * Dm * N);
      for (int64_t t = s; t < e; ++t) {  // recompute the segment's states
        const T* ut = u + (b * Tn + t) * Dm;
        const T* dt = delta + (b * Tn + t) * Dm;
        const T* Bt_ = B + (b * Tn + t) * N;
        const T* hp = hs.data() + (t - s) * Dm * N;
        T* hn = hs.data() + (t - s + 1) * Dm * N;
        T* at = as.data() + (t - s) * Dm * N;
        for (int64_t d = 0; d < Dm; ++d) {
          const T dd = dt[d], du = dd * ut[d];
          const T* Ad = A + d * N;
#pragma omp simd
          for (int64_t n = 0; n < N; ++n) {
            const T a = std::exp(dd * Ad[n]);
            at[d * N + n] = a;
            hn[d * N + n] = a * hp[d * N + n] + du * Bt_[n];
          }
        }
      }
      for (int64_t t = e - 1; t >= s; --t) {
        const T* ut = u + (b * Tn + t) * Dm;
        const T* dt = delta + (b * Tn + t) * Dm;
        const T* Bt_ = B + (b * Tn + t) * N;
        const T* Ct = C + (b * Tn + t) * N;
        const T* gyt = gy + (b * Tn + t) * Dm;
        const T* hp = hs.data() + (t - s) * Dm * N;
        const T* hc = hs.data() + (t - s + 1) * Dm * N;
        T* gut = gu + (b * Tn + t) * Dm;
        T* gdt = gdelta + (b * Tn + t) * Dm;
        T* gBt = gB + (b * Tn + t) * N;
        T* gCt = gC + (b * Tn + t) * N;
        const T* at = as.data() + (t - s) * Dm * N;
        for (int64_t d = 0; d < Dm; ++d) {
          const T g = gyt[d], dd = dt[d], uu = ut[d];
          const T* Ad = A + d * N;
          T* ghd = gh.data() + d * N;
          T gdel = 0, guu = g * D[d];
          gD[d] += g * uu;
#pragma omp simd reduction(+ : gdel, guu)
          for (int64_t n = 0; n < N; ++n) {
            const T a = at[d * N + n];
            const T G = ghd[n] + g * Ct[n];  // d loss / d h_t
            gCt[n] += g * hc[d * N + n];
            const T ga = G * hp[d * N + n];
            gdel += ga * a * Ad[n] + G * Bt_[n] * uu;
            gA[d * N + n] += ga * a * dd;
            gBt[n] += G * dd * uu;
            guu += G * dd * Bt_[n];
            ghd[n] = G * a;  // d loss / d h_{t-1}
          }
          gut[d] = guu;
          gdt[d] = gdel;
        }
      }
    }
  }
}

}  // namespace

extern "C" {
#define CB_SCAN(T, SUF)                                                                                              \
  void cb_scan_forward_##SUF(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, int64_t Bt, \
                             int64_t Tn, int64_t Dm, int64_t N, int64_t K, T* y, T* ckpt, int nthreads) {            \
    scan_forward<T>(u, delta, A, B, C, D, Bt, Tn, Dm, N, K, y, ckpt, nthreads);                                      \
  }                                                                                                                  \
  void cb_scan_backward_##SUF(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, int64_t Bt, \
                              int64_t Tn, int64_t Dm, int64_t N, int64_t K, const T* ckpt, const T* gy, T* gu,       \
                              T* gdelta, T* gA, T* gB, T* gC, T* gD, int nthreads) {                                 \
    scan_backward<T>(u, delta, A, B, C, D, Bt, Tn, Dm, N, K, ckpt, gy, gu, gdelta, gA, gB, gC, gD, nthreads);        \
  }
CB_SCAN(float, f32)
CB_SCAN(double, f64)
}
