// AVX-512 multi-head attention for short sequences (L <= 64 agents, head width D <= 64): one
// (sample, head) at a time, every product a broadcast-scalar x vector FMA on register tiles.
// A score row (up to 64 keys) is NL = ceil(L/16) vectors, a feature row (D) is ND = ceil(D/16)
// vectors with a masked tail; K (and V in backward) are transposed once per head into a (D, 64)
// stack tile so that a score row is D broadcast FMAs. Small products through Eigen spent more
// time packing than multiplying at these sizes. Heads of whole-vector width (D a multiple of 16,
// C <= 64: the model's H = 1 and H = 4 at C = 64) take all heads of a sample in one pass
// (forward_sample / backward_sample); other widths go head by head. No Eigen here (ODR,
// HELPER_RULES).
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

// ---- all heads of a sample in one pass (heads of whole-vector width, C = H·D <= 64) ----
// The per-head form walks the sample's rows once per head, touching one cache line of each row
// per pass; here every row of q/k/v/dout/out/dq/dk/dv is read or written once per sample, whole
// (the rows stream in order, which the hardware prefetcher follows), and the weighted sums of all
// heads run as one C-wide row (vector t belongs to head t / DV), so H = 4 heads of one vector give
// four independent FMA chains per accumulator set instead of one.

// r[l] lane k -> r[k] lane l (16 x 16 floats): 32-bit interleave, 64-bit shuffle, then two
// 128-bit block shuffles
inline void transpose16(V* r) {
  V t[kW], u[kW];
  for (int k = 0; k < kW; k += 2) {
    t[k] = _mm512_unpacklo_ps(r[k], r[k + 1]);
    t[k + 1] = _mm512_unpackhi_ps(r[k], r[k + 1]);
  }
  // u[4g + c], block b = column 4b + c of rows 4g .. 4g + 3
  for (int g = 0; g < 4; ++g) {
    const V* tg = t + 4 * g;
    u[4 * g + 0] = _mm512_shuffle_ps(tg[0], tg[2], 0x44);
    u[4 * g + 1] = _mm512_shuffle_ps(tg[0], tg[2], 0xEE);
    u[4 * g + 2] = _mm512_shuffle_ps(tg[1], tg[3], 0x44);
    u[4 * g + 3] = _mm512_shuffle_ps(tg[1], tg[3], 0xEE);
  }
  for (int c = 0; c < 4; ++c) {
    const V x = _mm512_shuffle_f32x4(u[c], u[4 + c], 0x88), y = _mm512_shuffle_f32x4(u[c], u[4 + c], 0xDD);
    const V x2 = _mm512_shuffle_f32x4(u[8 + c], u[12 + c], 0x88), y2 = _mm512_shuffle_f32x4(u[8 + c], u[12 + c], 0xDD);
    r[c] = _mm512_shuffle_f32x4(x, x2, 0x88);
    r[8 + c] = _mm512_shuffle_f32x4(x, x2, 0xDD);
    r[4 + c] = _mm512_shuffle_f32x4(y, y2, 0x88);
    r[12 + c] = _mm512_shuffle_f32x4(y, y2, 0xDD);
  }
}

// xt (C, kPad) = x (L, C) transposed by 16 x 16 blocks, columns [L, NL·16) zero; C = NC·16
template <int NL, int NC>
void transpose_sample(float* xt, const float* x, int32_t L) {
  constexpr int C = NC * kW;
  for (int rb = 0; rb < NL; ++rb)
    for (int cb = 0; cb < NC; ++cb) {
      V r[kW];
      for (int l = 0; l < kW; ++l) {
        const int32_t j = rb * kW + l;
        r[l] = j < L ? vload(x + int64_t(j) * C + cb * kW) : vzero();
      }
      transpose16(r);
      for (int d = 0; d < kW; ++d) vstore(xt + (cb * kW + d) * kPad + rb * kW, r[d]);
    }
}

// score_row for a head width D known at compile time (a multiple of 16: no remainder loop)
template <int NL, int D>
inline void score_row_c(V* s, const float* xi, const float* xt) {
  constexpr int kSplit = NL == 1 ? 8 : NL == 2 ? 4 : 2;  // as score_row
  static_assert(D % kSplit == 0);
  V acc[kSplit][NL];
  for (int p = 0; p < kSplit; ++p)
    for (int t = 0; t < NL; ++t) acc[p][t] = vzero();
  for (int d = 0; d < D; d += kSplit)
    for (int p = 0; p < kSplit; ++p) {
      const V a = vset1(xi[d + p]);
      for (int t = 0; t < NL; ++t) acc[p][t] = vfma(a, vload(xt + (d + p) * kPad + t * kW), acc[p][t]);
    }
  for (int w = kSplit / 2; w >= 1; w /= 2)
    for (int p = 0; p < w; ++p)
      for (int t = 0; t < NL; ++t) acc[p][t] = vadd(acc[p][t], acc[p + w][t]);
  for (int t = 0; t < NL; ++t) s[t] = acc[0][t];
}

// score_row_c over the first nt <= NL vectors only (a causal row i < 16·(NL - 1) needs fewer
// keys); the vectors from nt on are zero
template <int NL, int D>
inline void score_row_n(V* s, const float* xi, const float* xt, int nt) {
  if constexpr (NL > 1)
    if (nt < NL) {
      score_row_n<NL - 1, D>(s, xi, xt, nt);
      s[NL - 1] = vzero();
      return;
    }
  score_row_c<NL, D>(s, xi, xt);
}

// Σ_{j in [j0, j1)} w(h, j) · x_j over C-wide rows x_j (row stride C), vector t weighted by its
// head h = t / DV; two accumulator sets (even and odd j) as weighted_rows
template <int NC, int DV, typename Wf>
inline Row<NC> weighted_rows_wide(int32_t j0, int32_t j1, Wf&& w, const float* x) {
  constexpr int H = NC / DV, C = NC * kW;
  Row<NC> a = row_zero<NC>(), b = row_zero<NC>();
  auto fma_row = [&](Row<NC>& acc, int32_t j) {
    V wh[H];
    for (int h = 0; h < H; ++h) wh[h] = vset1(w(h, j));
    const float* xj = x + int64_t(j) * C;
    for (int t = 0; t < NC; ++t) acc.v[t] = vfma(wh[t / DV], vload(xj + t * kW), acc.v[t]);
  };
  int32_t j = j0;
  for (; j + 1 < j1; j += 2) {
    fma_row(a, j);
    fma_row(b, j + 1);
  }
  if (j < j1) fma_row(a, j);
  for (int t = 0; t < NC; ++t) a.v[t] = vadd(a.v[t], b.v[t]);
  return a;
}

// the C-wide row at p += r
template <int NC>
inline void row_add_wide(float* p, const Row<NC>& r) {
  for (int t = 0; t < NC; ++t) vstore(p + t * kW, vadd(vload(p + t * kW), r.v[t]));
}

// forward of one sample, all H = NC / DV heads: per query row the H score rows and softmaxes,
// then out_i as one C-wide weighted sum. q/k/v/out (L, C), a (H, L, L).
template <int NL, int NC, int DV>
void forward_sample(float* out, float* a, const float* q, const float* k, const float* v, int32_t L, bool causal,
                    float scale) {
  constexpr int H = NC / DV, C = NC * kW, D = DV * kW;
  alignas(64) float kt[C * kPad];  // (C, kPad) K transposed, all heads
  alignas(64) float p[H * kPad];   // (H, kPad) probabilities of the current query row
  transpose_sample<NL, NC>(kt, k, L);
  for (int32_t i = 0; i < L; ++i) {
    const int32_t n = causal ? i + 1 : L;
    const int nt = (n + kW - 1) / kW;
    for (int h = 0; h < H; ++h) {
      // scores, then the softmax over the first n keys (the rest are 0)
      V s[NL];
      score_row_n<NL, D>(s, q + int64_t(i) * C + h * D, kt + h * D * kPad, nt);
      float m = -INFINITY;
      for (int t = 0; t < nt; ++t) {
        s[t] = vmul(s[t], vset1(scale));
        m = std::fmax(m, vhmax(_mm512_mask_blend_ps(lanes_below(n, t), vset1(-INFINITY), s[t])));
      }
      V sum = vzero();
      for (int t = 0; t < nt; ++t) {
        s[t] = vkeep(vexp(vsub(s[t], vset1(m))), lanes_below(n, t));
        sum = vadd(sum, s[t]);
      }
      const V inv = vset1(1.f / vhsum(sum));
      float* ar = a + (int64_t(h) * L + i) * L;  // (L)
      for (int t = 0; t < NL; ++t) {
        const V pt = t < nt ? vmul(s[t], inv) : vzero();
        vstore(p + h * kPad + t * kW, pt);
        vstore_m(ar + t * kW, pt, lanes_below(L, t));
      }
    }
    // out_i = Σ_j a_ij v_j, every head at once
    const Row<NC> o = weighted_rows_wide<NC, DV>(0, n, [&](int h, int32_t j) { return p[h * kPad + j]; }, v);
    for (int t = 0; t < NC; ++t) vstore(out + int64_t(i) * C + t * kW, o.v[t]);
  }
}

// backward of one sample, all heads: dS for every head and row (stack tile), then dV and dK row
// by row and dQ row by row, each row of every gradient updated once, C wide
template <int NL, int NC, int DV>
void backward_sample(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q,
                     const float* k, const float* v, int32_t L, bool causal, float scale) {
  constexpr int H = NC / DV, C = NC * kW, D = DV * kW, S = NL * kW;
  alignas(64) float vt[C * kPad];          // (C, kPad) V transposed, all heads
  alignas(64) float ds[H * kAttnMaxL * S];  // (H, L, S) score gradients
  transpose_sample<NL, NC>(vt, v, L);
  // dS = A .* (dO V^T - rowsum(A .* dO V^T)) * scale; zero outside the causal band
  for (int32_t i = 0; i < L; ++i) {
    const int nt = causal ? (i + kW) / kW : NL;
    for (int h = 0; h < H; ++h) {
      V dp[NL];
      score_row_n<NL, D>(dp, dout + int64_t(i) * C + h * D, vt + h * D * kPad, nt);
      const float* ar = a + (int64_t(h) * L + i) * L;  // (L)
      V art[NL], dot = vzero();
      for (int t = 0; t < nt; ++t) {
        art[t] = vload_m(ar + t * kW, lanes_below(L, t));
        dot = vfma(art[t], dp[t], dot);
      }
      const V dotv = vset1(vhsum(dot)), sc = vset1(scale);
      float* dsr = ds + (h * L + i) * S;  // (S)
      for (int t = 0; t < NL; ++t)
        vstore(dsr + t * kW, t < nt ? vmul(vmul(art[t], vsub(dp[t], dotv)), sc) : vzero());
    }
  }
  // dV_j += Σ_i a_ij dO_i; dK_j += Σ_i ds_ij q_i (i >= j when causal)
  for (int32_t j = 0; j < L; ++j) {
    const int32_t i0 = causal ? j : 0;
    if (dv)
      row_add_wide(dv + int64_t(j) * C,
                   weighted_rows_wide<NC, DV>(
                       i0, L, [&](int h, int32_t i) { return a[(int64_t(h) * L + i) * L + j]; }, dout));
    if (dk)
      row_add_wide(dk + int64_t(j) * C,
                   weighted_rows_wide<NC, DV>(i0, L, [&](int h, int32_t i) { return ds[(h * L + i) * S + j]; }, q));
  }
  // dQ_i += Σ_j ds_ij k_j (j <= i when causal)
  if (dq)
    for (int32_t i = 0; i < L; ++i)
      row_add_wide(dq + int64_t(i) * C,
                   weighted_rows_wide<NC, DV>(0, causal ? i + 1 : L,
                                              [&](int h, int32_t j) { return ds[(h * L + i) * S + j]; }, k));
}

// fn.template operator()<NL, NC, DV>() for the sequence length, width C = NC·16 and head width
// D = DV·16 at hand (the wide form's shapes: DV divides NC, NC <= 4)
template <typename F>
void dispatch_wide(int32_t L, int32_t C, int32_t D, F&& fn) {
  const int nl = (L + kW - 1) / kW;
  auto with_shape = [&]<int NL>() {
    switch (C / kW * 8 + D / kW) {
      case 1 * 8 + 1: return fn.template operator()<NL, 1, 1>();
      case 2 * 8 + 1: return fn.template operator()<NL, 2, 1>();
      case 2 * 8 + 2: return fn.template operator()<NL, 2, 2>();
      case 3 * 8 + 1: return fn.template operator()<NL, 3, 1>();
      case 3 * 8 + 3: return fn.template operator()<NL, 3, 3>();
      case 4 * 8 + 1: return fn.template operator()<NL, 4, 1>();
      case 4 * 8 + 2: return fn.template operator()<NL, 4, 2>();
      default: return fn.template operator()<NL, 4, 4>();
    }
  };
  switch (nl) {
    case 1: return with_shape.template operator()<1>();
    case 2: return with_shape.template operator()<2>();
    case 3: return with_shape.template operator()<3>();
    default: return with_shape.template operator()<4>();
  }
}

// heads of whole vectors and a row of at most four: the wide form applies
inline bool wide_shape(int32_t H, int32_t D) { return D % kW == 0 && H * D <= 4 * kW; }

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
  if (wide_shape(H, D))
    return dispatch_wide(L, C, D, [&]<int NL, int NC, int DV>() {
      for (int32_t b = b0; b < b1; ++b) {
        const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
        forward_sample<NL, NC, DV>(out + o, att + ao, q + o, k + o, v + o, L, causal, scale);
      }
    });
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
  if (wide_shape(H, D))
    return dispatch_wide(L, C, D, [&]<int NL, int NC, int DV>() {
      for (int32_t b = b0; b < b1; ++b) {
        const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
        backward_sample<NL, NC, DV>(dq ? dq + o : nullptr, dk ? dk + o : nullptr, dv ? dv + o : nullptr, dout + o,
                                    att + ao, q + o, k + o, v + o, L, causal, scale);
      }
    });
  dispatch(L, D, [&]<int NL, int ND>() {
    for_heads(L, H, D, b0, b1, [&](int64_t o, int64_t ao) {
      backward_head<NL, ND>(dq ? dq + o : nullptr, dk ? dk + o : nullptr, dv ? dv + o : nullptr, dout + o, att + ao,
                            q + o, k + o, v + o, L, D, C, causal, scale);
    });
  });
}

}  // namespace matgat::detail
