// Plain reference graph attention (kernels/gat.h), templated: the obvious per-row loops.
#pragma once

#include <cmath>
#include <cstdint>

#include "kernels/csr.h"

namespace matgat::ref {

template <typename T>
T leaky(T x, T slope) {
  return x > T(0) ? x : slope * x;
}

template <typename T>
void gat_scores(T* s_l, T* s_r, const T* wh, const T* a_l, const T* a_r, int32_t H, int32_t F, int32_t r0,
                int32_t r1) {
  for (int32_t i = r0; i < r1; ++i)
    for (int32_t h = 0; h < H; ++h) {
      T l = 0, r = 0;
      for (int32_t f = 0; f < F; ++f) {
        l += a_l[h * F + f] * wh[(int64_t(i) * H + h) * F + f];
        r += a_r[h * F + f] * wh[(int64_t(i) * H + h) * F + f];
      }
      s_l[int64_t(i) * H + h] = l;
      s_r[int64_t(i) * H + h] = r;
    }
}

// out (N, H*F) concat or (N, F) mean; alpha (nnz, H)
template <typename T>
void gat_aggregate_forward(T* out, T* alpha, const T* wh, const T* s_l, const T* s_r, const CsrView& g, int32_t H,
                           int32_t F, bool mean_heads, int32_t r0, int32_t r1, T slope) {
  const int32_t out_w = mean_heads ? F : H * F;
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    for (int32_t c = 0; c < out_w; ++c) out[int64_t(i) * out_w + c] = 0;
    for (int32_t h = 0; h < H; ++h) {
      // scores, max, softmax
      T m = -INFINITY;
      for (int32_t p = p0; p < p1; ++p) {
        const T e = leaky(s_l[int64_t(i) * H + h] + s_r[int64_t(g.col_idx[p]) * H + h], slope);
        alpha[int64_t(p) * H + h] = e;
        if (e > m) m = e;
      }
      T sum = 0;
      for (int32_t p = p0; p < p1; ++p) sum += (alpha[int64_t(p) * H + h] = std::exp(alpha[int64_t(p) * H + h] - m));
      for (int32_t p = p0; p < p1; ++p) alpha[int64_t(p) * H + h] /= sum;
      // weighted sum of neighbour features
      const T w = mean_heads ? T(1) / T(H) : T(1);
      T* o = out + int64_t(i) * out_w + (mean_heads ? 0 : h * F);  // (F)
      for (int32_t p = p0; p < p1; ++p) {
        const T a = alpha[int64_t(p) * H + h] * w;
        const T* x = wh + (int64_t(g.col_idx[p]) * H + h) * F;  // (F)
        for (int32_t f = 0; f < F; ++f) o[f] += a * x[f];
      }
    }
  }
}

// gradient of head h of row i's output: dout (concat) or dout/H (mean)
template <typename T>
const T* gat_head_grad(const T* dout, int64_t i, int32_t h, int32_t H, int32_t F, bool mean_heads) {
  return mean_heads ? dout + i * F : dout + (i * H + h) * F;
}

template <typename T>
void gat_aggregate_backward_rows(T* dpre, T* ds_l, const T* dout, const T* alpha, const T* wh, const T* s_l,
                                 const T* s_r, const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0,
                                 int32_t r1, T slope) {
  const T w = mean_heads ? T(1) / T(H) : T(1);
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    for (int32_t h = 0; h < H; ++h) {
      const T* gi = gat_head_grad(dout, i, h, H, F, mean_heads);  // (F)
      // dalpha_ij = w * g_i . Wh_j, kept in dpre; c = sum_j alpha dalpha
      T c = 0;
      for (int32_t p = p0; p < p1; ++p) {
        const T* x = wh + (int64_t(g.col_idx[p]) * H + h) * F;
        T d = 0;
        for (int32_t f = 0; f < F; ++f) d += gi[f] * x[f];
        dpre[int64_t(p) * H + h] = d * w;
        c += alpha[int64_t(p) * H + h] * d * w;
      }
      // through softmax and LeakyReLU
      T sl = 0;
      for (int32_t p = p0; p < p1; ++p) {
        const T pre = s_l[int64_t(i) * H + h] + s_r[int64_t(g.col_idx[p]) * H + h];
        const T de = alpha[int64_t(p) * H + h] * (dpre[int64_t(p) * H + h] - c);
        dpre[int64_t(p) * H + h] = pre > T(0) ? de : slope * de;
        sl += dpre[int64_t(p) * H + h];
      }
      ds_l[int64_t(i) * H + h] = sl;
    }
  }
}

template <typename T>
void gat_aggregate_backward_cols(T* dwh, T* da_l, T* da_r, const T* dout, const T* alpha, const T* dpre,
                                 const T* ds_l, const T* wh, const T* a_l, const T* a_r, const CsrTransposeView& gt,
                                 int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  const T w = mean_heads ? T(1) / T(H) : T(1);
  for (int32_t j = r0; j < r1; ++j) {
    const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
    for (int32_t h = 0; h < H; ++h) {
      T* dx = dwh + (int64_t(j) * H + h) * F;        // (F)
      const T* x = wh + (int64_t(j) * H + h) * F;    // (F)
      // aggregation part and ds_r over the in-edges of j
      T sr = 0;
      for (int32_t t = t0; t < t1; ++t) {
        const int64_t e = gt.perm[t];
        const T* gi = gat_head_grad(dout, gt.view.col_idx[t], h, H, F, mean_heads);
        const T a = alpha[e * H + h] * w;
        for (int32_t f = 0; f < F; ++f) dx[f] += a * gi[f];
        sr += dpre[e * H + h];
      }
      // score part: s_l = a_l . Wh, s_r = a_r . Wh
      const T sl = ds_l[int64_t(j) * H + h];
      for (int32_t f = 0; f < F; ++f) {
        dx[f] += sl * a_l[h * F + f] + sr * a_r[h * F + f];
        if (da_l) da_l[h * F + f] += sl * x[f];
        if (da_r) da_r[h * F + f] += sr * x[f];
      }
    }
  }
}

// The whole aggregation backward as the two phases composed (the oracle of the one-pass
// gat_aggregate_backward): rows of G over [r0, r1) into dpre (nnz, H) and ds_l (N, H), then
// (set: dwh rows [r0, r1) zeroed first) rows of Gᵀ over [r0, r1). [r0, r1) must be a union of
// env blocks (every edge with an end there has both ends there).
template <typename T>
void gat_aggregate_backward(T* dwh, T* da_l, T* da_r, T* dpre, T* ds_l, const T* dout, const T* alpha, const T* wh,
                            const T* s_l, const T* s_r, const T* a_l, const T* a_r, const CsrView& g,
                            const CsrTransposeView& gt, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1,
                            bool set, T slope) {
  gat_aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1, slope);
  if (set)
    for (int64_t k = int64_t(r0) * H * F; k < int64_t(r1) * H * F; ++k) dwh[k] = T(0);
  gat_aggregate_backward_cols(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1);
}

}  // namespace matgat::ref
