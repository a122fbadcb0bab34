// AVX-512 multi-head attention for short sequences (L <= 64 agents, head width D <= 64): one
// (sample, head) at a time, every product a broadcast-scalar x vector FMA on register tiles.
// A score row (up to 64 keys) is NL = ceil(L/16) vectors, a feature row (D) is ND = ceil(D/16)
// vectors with a masked tail; K (and V in backward) are transposed once per head into a (D, 64)
// stack tile so that a score row is D broadcast FMAs. Small products through Eigen spent more
// time packing than multiplying at these sizes. No Eigen here (ODR, HELPER_RULES).
#include <immintrin.h>

#include <cmath>
#include <cstdint>
#include <cstring>

#include "kernels/attention_simd.h"

namespace matgat::detail {
namespace {

#include "kernels/vec_avx512.inc"

constexpr int32_t kPad = kAttnMaxL;  // row stride of the transposed and score tiles

// Feature rows of one head: ND vectors, the last one masked to D.
template <int ND>
struct Row {
  V v[ND];
};

template <int ND>
inline Row<ND> row_zero() {
  Row<ND> r;
  for (int t = 0; t < ND; ++t) r.v[t] = vzero();
  return r;
}
template <int ND>
inline Row<ND> row_load(const float* p, Mask tail) {
  Row<ND> r;
  for (int t = 0; t < ND - 1; ++t) r.v[t] = vload(p + t * kW);
  r.v[ND - 1] = vload_m(p + (ND - 1) * kW, tail);
  return r;
}
template <int ND>
inline void row_fma(Row<ND>& acc, float a, const float* p, Mask tail) {
  const V va = vset1(a);
  for (int t = 0; t < ND - 1; ++t) acc.v[t] = vfma(va, vload(p + t * kW), acc.v[t]);
  acc.v[ND - 1] = vfma(va, vload_m(p + (ND - 1) * kW, tail), acc.v[ND - 1]);
}
template <int ND>
inline void row_store(float* p, const Row<ND>& r, Mask tail) {
  for (int t = 0; t < ND - 1; ++t) vstore(p + t * kW, r.v[t]);
  vstore_m(p + (ND - 1) * kW, r.v[ND - 1], tail);
}
template <int ND>
inline void row_add_to(float* p, const Row<ND>& r, Mask tail) {
  for (int t = 0; t < ND - 1; ++t) vstore(p + t * kW, vadd(vload(p + t * kW), r.v[t]));
  vstore_m(p + (ND - 1) * kW, vadd(vload_m(p + (ND - 1) * kW, tail), r.v[ND - 1]), tail);
}

// Σ_{j in [j0, j1)} w(j) · row(j) in two accumulator sets (even and odd j, added at the end), so
// consecutive FMAs into one vector do not wait on each other's latency.
template <int ND, typename Wf, typename Rf>
inline Row<ND> weighted_rows(int32_t j0, int32_t j1, Wf&& w, Rf&& row, Mask tail) {
  Row<ND> a = row_zero<ND>(), b = row_zero<ND>();
  int32_t j = j0;
  for (; j + 1 < j1; j += 2) {
    row_fma(a, w(j), row(j), tail);
    row_fma(b, w(j + 1), row(j + 1), tail);
  }
  if (j < j1) row_fma(a, w(j), row(j), tail);
  for (int t = 0; t < ND; ++t) a.v[t] = vadd(a.v[t], b.v[t]);
  return a;
}

// xt (D, kPad) = x (L, D; row stride C) transposed, columns [L, NL*16) zero.
template <int NL>
void transpose_head(float* xt, const float* x, int32_t L, int32_t D, int32_t C) {
  // the vectors from the one holding column L on are zeroed whole (D vector stores, not D calls
  // of memset), then columns [0, L) are written over
  for (int32_t d = 0; d < D; ++d)
    for (int t = L / kW; t < NL; ++t) vstore(xt + d * kPad + t * kW, vzero());
  for (int32_t j = 0; j < L; ++j)
    for (int32_t d = 0; d < D; ++d) xt[d * kPad + j] = x[int64_t(j) * C + d];
}

// s (NL vectors) = x_i (D) · xt (D, kPad): one score row before scaling. The D products are split
// over kSplit independent FMA chains (d mod kSplit), summed pairwise at the end: one chain of D
// dependent FMAs was latency-bound (4 cycles each) at the few keys of small maps.
template <int NL>
inline void score_row(V* s, const float* xi, const float* xt, int32_t D) {
  constexpr int kSplit = NL == 1 ? 8 : NL == 2 ? 4 : 2;  // kSplit * NL >= 8 chains
  V acc[kSplit][NL];
  for (int p = 0; p < kSplit; ++p)
    for (int t = 0; t < NL; ++t) acc[p][t] = vzero();
  int32_t d = 0;
  for (; d + kSplit <= D; d += kSplit)
    for (int p = 0; p < kSplit; ++p) {
      const V a = vset1(xi[d + p]);
      for (int t = 0; t < NL; ++t) acc[p][t] = vfma(a, vload(xt + (d + p) * kPad + t * kW), acc[p][t]);
    }
  for (; d < D; ++d) {
    const V a = vset1(xi[d]);
    for (int t = 0; t < NL; ++t) acc[0][t] = vfma(a, vload(xt + d * kPad + t * kW), acc[0][t]);
  }
  for (int w = kSplit / 2; w >= 1; w /= 2)
    for (int p = 0; p < w; ++p)
      for (int t = 0; t < NL; ++t) acc[p][t] = vadd(acc[p][t], acc[p + w][t]);
  for (int t = 0; t < NL; ++t) s[t] = acc[0][t];
}

// lanes [0, n) of vector t of a row of NL vectors
inline Mask lanes_below(int n, int t) {
  const int k = n - t * kW;
  return k <= 0 ? Mask(0) : k >= kW ? kAllLanes : mask_n(k);
}

template <int NL, int ND>
void forward_head(float* out, float* a, const float* q, const float* k, const float* v, int32_t L, int32_t D,
                  int32_t C, bool causal, float scale) {
  alignas(64) float kt[kAttnMaxD * kPad];  // (D, kPad) K of this head transposed
  transpose_head<NL>(kt, k, L, D, C);
  const Mask tail = lanes_below(D, ND - 1);
  for (int32_t i = 0; i < L; ++i) {
    const int32_t n = causal ? i + 1 : L;
    // scores, then the softmax over the first n keys (the rest are 0)
    V s[NL];
    score_row<NL>(s, q + int64_t(i) * C, kt, D);
    float m = -INFINITY;
    for (int t = 0; t < NL; ++t) {
      s[t] = vmul(s[t], vset1(scale));
      const Mask mt = lanes_below(n, t);
      if (mt) m = std::fmax(m, vhmax(_mm512_mask_blend_ps(mt, vset1(-INFINITY), s[t])));
    }
    V sum = vzero();
    for (int t = 0; t < NL; ++t) {
      s[t] = vkeep(vexp(vsub(s[t], vset1(m))), lanes_below(n, t));
      sum = vadd(sum, s[t]);
    }
    const V inv = vset1(1.f / vhsum(sum));
    float* ar = a + int64_t(i) * L;  // (L)
    for (int t = 0; t < NL; ++t) vstore_m(ar + t * kW, vmul(s[t], inv), lanes_below(L, t));
    // out_i = sum_j a_ij v_j
    const Row<ND> o = weighted_rows<ND>(
        0, n, [&](int32_t j) { return ar[j]; }, [&](int32_t j) { return v + int64_t(j) * C; }, tail);
    row_store(out + int64_t(i) * C, o, tail);
  }
}

template <int NL, int ND>
void backward_head(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q, const float* k,
                   const float* v, int32_t L, int32_t D, int32_t C, bool causal, float scale) {
  alignas(64) float vt[kAttnMaxD * kPad];    // (D, kPad) V of this head transposed
  alignas(64) float ds[kAttnMaxL * kPad];    // (L, kPad) score gradients
  transpose_head<NL>(vt, v, L, D, C);
  const Mask tail = lanes_below(D, ND - 1);
  // dS = A .* (dO V^T - rowsum(A .* dO V^T)) * scale; zero outside the causal band
  for (int32_t i = 0; i < L; ++i) {
    V dp[NL], ar[NL];
    score_row<NL>(dp, dout + int64_t(i) * C, vt, D);
    V dot = vzero();
    for (int t = 0; t < NL; ++t) {
      ar[t] = vload_m(a + int64_t(i) * L + t * kW, lanes_below(L, t));
      dot = vfma(ar[t], dp[t], dot);
    }
    const V dotv = vset1(vhsum(dot)), sc = vset1(scale);
    for (int t = 0; t < NL; ++t) vstore(ds + i * kPad + t * kW, vmul(vmul(ar[t], vsub(dp[t], dotv)), sc));
  }
  // dV_j += sum_i a_ij dO_i; dK_j += sum_i ds_ij q_i (i >= j when causal)
  for (int32_t j = 0; j < L; ++j) {
    const int32_t i0 = causal ? j : 0;
    if (dv) {
      const Row<ND> acc = weighted_rows<ND>(
          i0, L, [&](int32_t i) { return a[int64_t(i) * L + j]; }, [&](int32_t i) { return dout + int64_t(i) * C; },
          tail);
      row_add_to(dv + int64_t(j) * C, acc, tail);
    }
    if (dk) {
      const Row<ND> acc = weighted_rows<ND>(
          i0, L, [&](int32_t i) { return ds[i * kPad + j]; }, [&](int32_t i) { return q + int64_t(i) * C; }, tail);
      row_add_to(dk + int64_t(j) * C, acc, tail);
    }
  }
  // dQ_i += sum_j ds_ij k_j (j <= i when causal)
  if (dq)
    for (int32_t i = 0; i < L; ++i) {
      const int32_t n = causal ? i + 1 : L;
      const Row<ND> acc = weighted_rows<ND>(
          0, n, [&](int32_t j) { return ds[i * kPad + j]; }, [&](int32_t j) { return k + int64_t(j) * C; }, tail);
      row_add_to(dq + int64_t(i) * C, acc, tail);
    }
}

// fn.template operator()<NL, ND>() for the sequence length and head width at hand
template <typename F>
void dispatch(int32_t L, int32_t D, F&& fn) {
  const int nl = (L + kW - 1) / kW, nd = (D + kW - 1) / kW;
  auto with_nd = [&]<int NL>() {
    switch (nd) {
      case 1: return fn.template operator()<NL, 1>();
      case 2: return fn.template operator()<NL, 2>();
      case 3: return fn.template operator()<NL, 3>();
      default: return fn.template operator()<NL, 4>();
    }
  };
  switch (nl) {
    case 1: return with_nd.template operator()<1>();
    case 2: return with_nd.template operator()<2>();
    case 3: return with_nd.template operator()<3>();
    default: return with_nd.template operator()<4>();
  }
}

// fn(o, ao) for every (sample, head) of [b0, b1): o = offset of the head's rows in q/k/v/out
// (B, L, C), ao = offset of its (L, L) block in att (B, H, L, L)
template <typename F>
void for_heads(int32_t L, int32_t H, int32_t D, int32_t b0, int32_t b1, F&& fn) {
  const int64_t C = int64_t(H) * D;
  for (int32_t b = b0; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h) fn(int64_t(b) * L * C + int64_t(h) * D, (int64_t(b) * H + h) * L * L);
}

}  // namespace

void attention_forward_avx512(float* out, float* att, const float* q, const float* k, const float* v, int32_t B,
                              int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1) {
  (void)B;
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  dispatch(L, D, [&]<int NL, int ND>() {
    for_heads(L, H, D, b0, b1, [&](int64_t o, int64_t ao) {
      forward_head<NL, ND>(out + o, att + ao, q + o, k + o, v + o, L, D, C, causal, scale);
    });
  });
}

void attention_backward_avx512(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                               const float* k, const float* v, int32_t B, int32_t L, int32_t H, int32_t D,
                               bool causal, int32_t b0, int32_t b1) {
  (void)B;
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  dispatch(L, D, [&]<int NL, int ND>() {
    for_heads(L, H, D, b0, b1, [&](int64_t o, int64_t ao) {
      backward_head<NL, ND>(dq ? dq + o : nullptr, dk ? dk + o : nullptr, dv ? dv + o : nullptr, dout + o, att + ao,
                            q + o, k + o, v + o, L, D, C, causal, scale);
    });
  });
}

}  // namespace matgat::detail
