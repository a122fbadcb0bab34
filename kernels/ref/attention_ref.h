// Plain reference multi-head scaled dot-product attention (kernels/attention.h), templated.
#pragma once

#include <cmath>
#include <cstdint>
#include <initializer_list>

#include "kernels/dx.h"

namespace matgat::ref {

template <typename T>
void attention_forward(T* out, T* att, const T* q, const T* k, const T* v, int32_t, int32_t L, int32_t H,
                       int32_t D, bool causal, int32_t b0, int32_t b1) {
  const int32_t C = H * D;
  const T scale = T(1) / std::sqrt(T(D));
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t base = int64_t(b) * L * C;
    for (int32_t h = 0; h < H; ++h) {
      for (int32_t i = 0; i < L; ++i) {
        T* a = att + ((int64_t(b) * H + h) * L + i) * L;  // (L)
        const int32_t jn = causal ? i + 1 : L;
        // scores and their max
        T m = -INFINITY;
        for (int32_t j = 0; j < jn; ++j) {
          T s = 0;
          for (int32_t d = 0; d < D; ++d) s += q[base + int64_t(i) * C + h * D + d] * k[base + int64_t(j) * C + h * D + d];
          a[j] = s * scale;
          if (a[j] > m) m = a[j];
        }
        // softmax
        T sum = 0;
        for (int32_t j = 0; j < jn; ++j) sum += (a[j] = std::exp(a[j] - m));
        for (int32_t j = 0; j < jn; ++j) a[j] /= sum;
        for (int32_t j = jn; j < L; ++j) a[j] = 0;
        // weighted values
        for (int32_t d = 0; d < D; ++d) {
          T acc = 0;
          for (int32_t j = 0; j < jn; ++j) acc += a[j] * v[base + int64_t(j) * C + h * D + d];
          out[base + int64_t(i) * C + h * D + d] = acc;
        }
      }
    }
  }
}

template <typename T>
void attention_backward(T* dq, T* dk, T* dv, const T* dout, const T* att, const T* q, const T* k, const T* v,
                        int32_t, int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1,
                        Dx dx_mode = Dx::Add) {
  const int32_t C = H * D;
  const T scale = T(1) / std::sqrt(T(D));
  // Set: the range's rows start from zero (the sums below are then the written values)
  if (dx_mode == Dx::Set)
    for (T* g : {dq, dk, dv})
      if (g)
        for (int64_t x = int64_t(b0) * L * C; x < int64_t(b1) * L * C; ++x) g[x] = T(0);
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t base = int64_t(b) * L * C;
    for (int32_t h = 0; h < H; ++h) {
      for (int32_t i = 0; i < L; ++i) {
        const T* a = att + ((int64_t(b) * H + h) * L + i) * L;  // (L)
        const T* go = dout + base + int64_t(i) * C + h * D;     // (D)
        const int32_t jn = causal ? i + 1 : L;
        // d att_ij = dout_i . v_j and the row's weighted mean
        T dot = 0;
        for (int32_t j = 0; j < jn; ++j) {
          T da = 0;
          for (int32_t d = 0; d < D; ++d) da += go[d] * v[base + int64_t(j) * C + h * D + d];
          dot += a[j] * da;
        }
        for (int32_t j = 0; j < jn; ++j) {
          T da = 0;
          for (int32_t d = 0; d < D; ++d) da += go[d] * v[base + int64_t(j) * C + h * D + d];
          const T ds = a[j] * (da - dot) * scale;
          for (int32_t d = 0; d < D; ++d) {
            const int64_t oi = base + int64_t(i) * C + h * D + d, oj = base + int64_t(j) * C + h * D + d;
            if (dq) dq[oi] += ds * k[oj];
            if (dk) dk[oj] += ds * q[oi];
            if (dv) dv[oj] += a[j] * go[d];
          }
        }
      }
    }
  }
}

template <typename T>
void attention_decode_step(T* out_i, const T* q_i, const T* k_cache, const T* v_cache, int32_t, int32_t L,
                           int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  const int32_t C = H * D;
  const T scale = T(1) / std::sqrt(T(D));
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t base = int64_t(b) * L * C;
    for (int32_t h = 0; h < H; ++h) {
      const T* qh = q_i + int64_t(b) * C + h * D;  // (D)
      T* o = out_i + int64_t(b) * C + h * D;       // (D)
      // online softmax over keys 0..i
      T m = -INFINITY, sum = 0;
      for (int32_t d = 0; d < D; ++d) o[d] = 0;
      for (int32_t j = 0; j <= i; ++j) {
        T s = 0;
        for (int32_t d = 0; d < D; ++d) s += qh[d] * k_cache[base + int64_t(j) * C + h * D + d];
        s *= scale;
        const T mn = s > m ? s : m;
        const T corr = std::exp(m - mn), w = std::exp(s - mn);
        sum = sum * corr + w;
        for (int32_t d = 0; d < D; ++d) o[d] = o[d] * corr + w * v_cache[base + int64_t(j) * C + h * D + d];
        m = mn;
      }
      for (int32_t d = 0; d < D; ++d) o[d] /= sum;
    }
  }
}

}  // namespace matgat::ref
