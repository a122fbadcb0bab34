// AVX2 multi-head attention for short sequences (L <= 64 agents) whose heads are whole 8-lane
// vectors (D % 8 == 0, H <= 4, C = H·D <= 64: the model's H = 1, D = 64 and H = 4, D = 16): the
// all-heads form of attention_avx512.cpp at 8 lanes and 16 registers. Per sample, K (forward) or
// V (backward) is transposed once into a (C, kPad) stack tile by 8 x 8 register transposes; every
// product is a register tile of four rows: scores 4 rows x 2 key vectors (per d two loads and four
// broadcasts for eight FMAs), weighted sums 4 rows x 2 feature vectors (per key two loads and four
// broadcasts). A 4 x C tile of the AVX-512 form would need 32 accumulators here, so the feature
// columns go in chunks of two vectors (one head at H = 4). The four rows' softmaxes share one
// vhmax4 / vhsum4 tree and one division. Causal tiles stop at the tile's last row. Each sample's
// arithmetic is the same wherever [b0, b1) puts it. Replaces the Eigen per-(sample, head) products
// of attention.cpp on AVX2, which spent two thirds of the time in Eigen's packing and gebp kernel at
// these 27 x 27 x 64 sizes.
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "kernels/attention_simd.h"
#include "kernels/simd_math_avx2.h"

namespace matgat::detail {
namespace {

#include "kernels/vec_avx2.inc"

constexpr int32_t kPad = kAttnMaxL;  // row stride of the transposed and score tiles
constexpr int kR = 4;                // rows of a register tile
constexpr int kMaxH = 4;             // most heads of the tile path

// lanes [0, n) of vector t of a row of vectors
inline Mask lanes_below(int32_t n, int t) { return mask_n(std::clamp(n - t * kW, 0, kW)); }

// xt (C, kPad) = x (L, C) transposed by 8 x 8 blocks, columns [L, 8·ceil(L/8)) zero; C % 8 == 0
void transpose_sample(float* xt, const float* x, int32_t L, int32_t C) {
  for (int32_t j0 = 0; j0 < L; j0 += kW)
    for (int32_t c0 = 0; c0 < C; c0 += kW) {
      V r[kW];
      for (int l = 0; l < kW; ++l) r[l] = j0 + l < L ? vload(x + int64_t(j0 + l) * C + c0) : vzero();
      vtranspose8(r);
      for (int d = 0; d < kW; ++d) vstore(xt + (c0 + d) * kPad + j0, r[d]);
    }
}

// s (4, kPad) vectors [t0, t0 + 2) = x_r (D) · xt (D, kPad) for the four rows x_r: per d one load
// of each key vector and a broadcast per row, 8 independent FMA chains
inline void score_tile2(float* s, const float* const* x, const float* xt, int32_t D) {
  V acc[kR][2];
  for (int r = 0; r < kR; ++r) acc[r][0] = acc[r][1] = vzero();
  for (int32_t d = 0; d < D; ++d) {
    const V k0 = vload(xt + d * kPad), k1 = vload(xt + d * kPad + kW);
    for (int r = 0; r < kR; ++r) {
      const V a = vset1(x[r][d]);
      acc[r][0] = vfma(a, k0, acc[r][0]);
      acc[r][1] = vfma(a, k1, acc[r][1]);
    }
  }
  for (int r = 0; r < kR; ++r) {
    vstore(s + r * kPad, acc[r][0]);
    vstore(s + r * kPad + kW, acc[r][1]);
  }
}

// the same for one key vector, in two accumulator sets (even and odd d; D is even)
inline void score_tile1(float* s, const float* const* x, const float* xt, int32_t D) {
  V acc[2][kR];
  for (int r = 0; r < kR; ++r) acc[0][r] = acc[1][r] = vzero();
  for (int32_t d = 0; d < D; d += 2)
    for (int p = 0; p < 2; ++p) {
      const V kv = vload(xt + (d + p) * kPad);
      for (int r = 0; r < kR; ++r) acc[p][r] = vfma(vset1(x[r][d + p]), kv, acc[p][r]);
    }
  for (int r = 0; r < kR; ++r) vstore(s + r * kPad, vadd(acc[0][r], acc[1][r]));
}

// s (4, kPad), vectors [0, nv) = the four rows' scores against xt (unscaled)
inline void score_rows4(float* s, const float* const* x, const float* xt, int32_t D, int nv) {
  int t = 0;
  for (; t + 2 <= nv; t += 2) score_tile2(s + t * kW, x, xt + t * kW, D);
  if (t < nv) score_tile1(s + t * kW, x, xt + t * kW, D);
}

// p (4, H, kPad), vectors [0, nv) = the softmaxes over lanes [0, n[r]) of scale · s (H, 4, kPad)
// for the H heads of a tile's four rows; lanes from n[r] on 0. Each head's four maxima and sums
// take one vhmax4 / vhsum4 tree and one division, and each pass runs over every head before the
// next starts: one head's chain (max tree, exp, sum tree, division: ~150 cycles) was longer than
// the out-of-order window could hide behind the next head's score tile, so per head the softmax
// had cost ~3x its arithmetic (H = 4); now the 4·H rows' chains overlap.
inline void softmax_tile(float* p, float* s, const int32_t* n, int nv, int32_t H, float scale) {
  const V vs = vset1(scale), ninf = vset1(-INFINITY);
  V m4[kMaxH], inv4[kMaxH];  // per head, lanes 0..3: the rows' maxima, then the sums' inverses
  for (int32_t h = 0; h < H; ++h) {
    const float* sh = s + h * kR * kPad;  // (4, kPad)
    V mx[kR];
    for (int r = 0; r < kR; ++r) mx[r] = ninf;
    for (int t = 0; t < nv; ++t)
      for (int r = 0; r < kR; ++r)
        mx[r] = vmax(mx[r], vselect(lanes_below(n[r], t), vmul(vload(sh + r * kPad + t * kW), vs), ninf));
    m4[h] = vhmax4_v(mx[0], mx[1], mx[2], mx[3]);
  }
  for (int32_t h = 0; h < H; ++h) {
    float* sh = s + h * kR * kPad;  // (4, kPad)
    V mr[kR], sum[kR];
    for (int r = 0; r < kR; ++r) mr[r] = vbroadcast_lane(m4[h], r), sum[r] = vzero();
    for (int t = 0; t < nv; ++t)
      for (int r = 0; r < kR; ++r) {
        float* st = sh + r * kPad + t * kW;
        const V e = vkeep(vexp_fast(vsub(vmul(vload(st), vs), mr[r])), lanes_below(n[r], t));
        vstore(st, e);
        sum[r] = vadd(sum[r], e);
      }
    inv4[h] = vdiv(vset1(1.f), vhsum4_v(sum[0], sum[1], sum[2], sum[3]));
  }
  for (int32_t h = 0; h < H; ++h) {
    const float* sh = s + h * kR * kPad;  // (4, kPad)
    for (int r = 0; r < kR; ++r) {
      const V ir = vbroadcast_lane(inv4[h], r);
      for (int t = 0; t < nv; ++t) vstore(p + (r * H + h) * kPad + t * kW, vmul(vload(sh + r * kPad + t * kW), ir));
    }
  }
}

// row i of one head's (L, L) block of att = p (nl = ceil(L / 8) vectors); the vector crossing
// the row end is stored whole when the lanes past it fall in later rows of the block (written
// after this one), else masked (the block's last rows)
inline void store_att_row(float* ar, const float* p, int nl, int32_t i, int32_t L) {
  for (int t = 0; t < nl - 1; ++t) vstore(ar + t * kW, vload(p + t * kW));
  const V last = vload(p + (nl - 1) * kW);
  if (int64_t(i + 1) * L + (nl * kW - L) <= int64_t(L) * L) vstore(ar + (nl - 1) * kW, last);
  else vstore_m(ar + (nl - 1) * kW, last, lanes_below(L, nl - 1));
}

// acc (4 rows x CW vectors: feature columns [8·t0, 8·(t0 + CW))) = Σ_{i in [i0, i1)} w_i(r, u) x_i
// over rows x_i (row stride C), w_i(r, u) = w[i·step + r·rs + ho[u]] (ho: the head's offset of
// vector u; one broadcast per row when both vectors are of one head); CW = 1 alternates two
// accumulator sets over i, so there are always 8 independent FMA chains
template <int CW, bool kOneHead>
inline void weighted_tile(V (*acc)[CW], int32_t i0, int32_t i1, const float* w, int64_t step, int64_t rs,
                          const int64_t* ho, const float* x, int32_t C, int32_t t0) {
  const float* xc = x + t0 * kW;
  if constexpr (CW == 2) {
    for (int r = 0; r < kR; ++r) acc[r][0] = acc[r][1] = vzero();
    for (int32_t i = i0; i < i1; ++i) {
      const float* xi = xc + int64_t(i) * C;
      const float* wi = w + i * step;
      const V x0 = vload(xi), x1 = vload(xi + kW);
      for (int r = 0; r < kR; ++r) {
        const V w0 = vset1(wi[r * rs + ho[0]]);
        acc[r][0] = vfma(w0, x0, acc[r][0]);
        acc[r][1] = vfma(kOneHead ? w0 : vset1(wi[r * rs + ho[1]]), x1, acc[r][1]);
      }
    }
  } else {
    V b[kR];
    for (int r = 0; r < kR; ++r) acc[r][0] = b[r] = vzero();
    int32_t i = i0;
    for (; i + 1 < i1; i += 2) {
      const float* xi = xc + int64_t(i) * C;
      const float* wi = w + i * step;
      const V x0 = vload(xi), x1 = vload(xi + C);
      for (int r = 0; r < kR; ++r) {
        acc[r][0] = vfma(vset1(wi[r * rs + ho[0]]), x0, acc[r][0]);
        b[r] = vfma(vset1(wi[step + r * rs + ho[0]]), x1, b[r]);
      }
    }
    if (i < i1)
      for (int r = 0; r < kR; ++r)
        acc[r][0] = vfma(vset1(w[i * step + r * rs + ho[0]]), vload(xc + int64_t(i) * C), acc[r][0]);
    for (int r = 0; r < kR; ++r) acc[r][0] = vadd(acc[r][0], b[r]);
  }
}

// rows r0 + r (< L) of g (L, C), columns [8·t0, 8·(t0 + CW)) op= acc[r]: store or accumulate
template <int CW>
inline void tile_to_rows(float* g, const V (*acc)[CW], int32_t r0, int32_t L, int32_t C, int32_t t0, bool add) {
  for (int r = 0; r < kR && r0 + r < L; ++r) {
    float* gr = g + int64_t(r0 + r) * C + t0 * kW;
    for (int u = 0; u < CW; ++u) vstore(gr + u * kW, add ? vadd(vload(gr + u * kW), acc[r][u]) : acc[r][u]);
  }
}

// g rows [r0, r0 + 4) (+)= Σ_{i in [i0, i1)} w_i(r, head) x_i over all C columns, in chunks of two
// vectors (one when C / 8 is odd, for the last); head h's weights at w + h·hs
void weighted_rows4(float* g, int32_t r0, int32_t L, int32_t C, int32_t D, int32_t i0, int32_t i1, const float* w,
                    int64_t step, int64_t rs, int64_t hs, const float* x, bool add) {
  const int nc = C / kW, dv = D / kW;
  int t0 = 0;
  for (; t0 + 2 <= nc; t0 += 2) {
    const int64_t ho[2] = {t0 / dv * hs, (t0 + 1) / dv * hs};
    V acc[kR][2];
    if (ho[0] == ho[1]) weighted_tile<2, true>(acc, i0, i1, w, step, rs, ho, x, C, t0);
    else weighted_tile<2, false>(acc, i0, i1, w, step, rs, ho, x, C, t0);
    tile_to_rows<2>(g, acc, r0, L, C, t0, add);
  }
  if (t0 < nc) {
    const int64_t ho[1] = {t0 / dv * hs};
    V acc[kR][1];
    weighted_tile<1, true>(acc, i0, i1, w, step, rs, ho, x, C, t0);
    tile_to_rows<1>(g, acc, r0, L, C, t0, add);
  }
}

// row r of a tile at r0 as a pointer into x (L, C), clamped to row L - 1 (rows past L are
// computed and dropped)
inline const float* tile_row(const float* x, int32_t r0, int r, int32_t L, int32_t C) {
  return x + int64_t(std::min(r0 + r, L - 1)) * C;
}

inline int vectors_for(int32_t n) { return (n + kW - 1) / kW; }

// forward of one sample, all heads, four query rows at a time: every head's scores of the tile,
// their softmaxes (into att and a (4, H, kPad) stack tile), then the four output rows. q/k/v/out (L, C),
// a (H, L, L).
void forward_sample(float* out, float* a, const float* q, const float* k, const float* v, int32_t L, int32_t H,
                    int32_t D, bool causal, float scale) {
  const int32_t C = H * D;
  const int nl = vectors_for(L);
  alignas(32) float kt[kAttnMaxD * kPad];     // (C, kPad) K transposed, all heads
  alignas(32) float s[kMaxH * kR * kPad];    // (H, 4, kPad) the tile's scores
  alignas(32) float p[kR * kMaxH * kPad];     // (4, H, kPad) probabilities of the tile's rows
  transpose_sample(kt, k, L, C);
  // p's vectors past a tile's keys stay 0: a causal tile has at least its predecessor's keys
  std::fill(p, p + kR * H * kPad, 0.f);
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    int32_t n[kR];  // keys of each row's softmax
    for (int r = 0; r < kR; ++r) n[r] = causal ? std::min(i0 + r + 1, L) : L;
    const int nv = vectors_for(n[kR - 1]);
    for (int32_t h = 0; h < H; ++h) {
      const float* qr[kR];
      for (int r = 0; r < kR; ++r) qr[r] = tile_row(q, i0, r, L, C) + h * D;
      score_rows4(s + h * kR * kPad, qr, kt + h * D * kPad, D, nv);
    }
    softmax_tile(p, s, n, nv, H, scale);
    for (int32_t h = 0; h < H; ++h)
      for (int r = 0; r < kR && i0 + r < L; ++r)
        store_att_row(a + (int64_t(h) * L + i0 + r) * L, p + (r * H + h) * kPad, nl, i0 + r, L);
    // out_i = Σ_j a_ij v_j over the keys of the tile's last row (the others' extra weights are 0)
    weighted_rows4(out, i0, L, C, D, 0, n[kR - 1], p, 1, H * kPad, kPad, v, false);
  }
}

// backward of one sample, all heads, in 4-row register tiles: dS for every (row, head) into a
// stack tile (with a copy of the probabilities in the same layout), then dV and dK four rows at
// a time and dQ four rows at a time. A causal tile writes only its rows' vectors up to its last
// row's keys: the later products read no lane past them (dV / dK rows j read rows i >= j, whose
// tiles have at least j's keys; dQ reads a tile's own keys), and above the diagonal att is 0.
void backward_sample(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q,
                     const float* k, const float* v, int32_t L, int32_t H, int32_t D, bool causal, float scale) {
  const int32_t C = H * D;
  const int nl = vectors_for(L);
  const int32_t S = nl * kW;
  const int64_t kRow = int64_t(H) * S;                   // row stride of ds and at
  alignas(32) float vt[kAttnMaxD * kPad];                // (C, kPad) V transposed, all heads
  alignas(32) float sp[kMaxH * kR * kPad];               // (H, 4, kPad) the tile's dO·V^T
  alignas(32) float ds[kAttnMaxL * kMaxH * kAttnMaxL];   // (L, H, S) score gradients, rows to a multiple of 4
  alignas(32) float at[kAttnMaxL * kMaxH * kAttnMaxL];   // (L, H, S) probabilities (att) in the same layout
  transpose_sample(vt, v, L, C);
  // dS = A .* (dO V^T - rowsum(A .* dO V^T)) * scale; zero outside the causal band
  const V sc = vset1(scale);
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    const int nv = vectors_for(causal ? std::min(i0 + kR, L) : L);
    for (int32_t h = 0; h < H; ++h) {
      const float* dr[kR];
      for (int r = 0; r < kR; ++r) dr[r] = tile_row(dout, i0, r, L, C) + h * D;
      score_rows4(sp + h * kR * kPad, dr, vt + h * D * kPad, D, nv);
    }
    // per head: the tile's probabilities (rows past L as zeros) into at, their dot with dP per
    // row (one vhsum4 tree), then dS; every head's dots before any head's dS, so the trees overlap
    V dot4[kMaxH];
    for (int32_t h = 0; h < H; ++h) {
      const float* sh = sp + h * kR * kPad;  // (4, kPad)
      float* atr = at + i0 * kRow + h * S;   // (4, S) with row stride kRow
      V dot[kR];
      for (int r = 0; r < kR; ++r) dot[r] = vzero();
      for (int t = 0; t < nv; ++t)
        for (int r = 0; r < kR; ++r) {
          const float* x = a + (int64_t(h) * L + std::min(i0 + r, L - 1)) * L + t * kW;  // (8) of att's row
          const V at_rt = i0 + r >= L ? vzero() : t < nl - 1 ? vload(x) : vload_m(x, lanes_below(L, t));
          vstore(atr + r * kRow + t * kW, at_rt);
          dot[r] = vfma(at_rt, vload(sh + r * kPad + t * kW), dot[r]);
        }
      dot4[h] = vhsum4_v(dot[0], dot[1], dot[2], dot[3]);
    }
    for (int32_t h = 0; h < H; ++h) {
      const float* sh = sp + h * kR * kPad;  // (4, kPad)
      const float* atr = at + i0 * kRow + h * S;
      float* dsr = ds + i0 * kRow + h * S;
      for (int r = 0; r < kR; ++r) {
        const V dr4 = vbroadcast_lane(dot4[h], r);
        for (int t = 0; t < nv; ++t) {
          const V dp = vsub(vload(sh + r * kPad + t * kW), dr4);
          vstore(dsr + r * kRow + t * kW, vmul(vmul(vload(atr + r * kRow + t * kW), dp), sc));
        }
      }
    }
  }
  // dV_j += Σ_i a_ij dO_i; dK_j += Σ_i ds_ij q_i (i >= j when causal; a and ds are 0 above the
  // diagonal, so a tile's rows share its first row's range)
  for (int32_t j0 = 0; j0 < L; j0 += kR) {
    const int32_t i0 = causal ? j0 : 0;
    if (dv) weighted_rows4(dv, j0, L, C, D, i0, L, at + j0, kRow, 1, S, dout, true);
    if (dk) weighted_rows4(dk, j0, L, C, D, i0, L, ds + j0, kRow, 1, S, q, true);
  }
  // dQ_i += Σ_j ds_ij k_j (j <= i when causal: up to the tile's last row)
  if (dq)
    for (int32_t i0 = 0; i0 < L; i0 += kR)
      weighted_rows4(dq, i0, L, C, D, 0, causal ? std::min(i0 + kR, L) : L, ds + i0 * kRow, 1, kRow, S, k, true);
}

// ---- the decode step: the query of position i against cached keys / values 0..i ----
// Units are (sample, head) pairs, decoded U at a time in lockstep (U·NV <= 8 accumulators), so
// the short dependent chains of one head (its n-key softmax, its n FMAs per value vector) overlap
// those of the others: at H = 4 one head alone was latency-bound (perf: the value FMA chain 30%,
// a scalar max / exp-tail / normalise softmax 43%). The softmax is whole vectors with lanes past
// n selected away; the values are weighted by exp(s - max) and divided by the sum at the end,
// as in the reference. A unit's operations do not depend on its group, so results do not depend
// on [b0, b1).

// hsum of four vectors in the lanes of one (pairwise: two hadds, then the halves)
inline __m128 vhsum_x4(V a, V b, V c, V d) {
  const V t = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));
  return _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps(t, 1));
}

// Σ_d x[d]·y[d] over D = 8·NV floats before the horizontal sum: two FMA chains
template <int NV>
inline V dot_vec(const float* x, const float* y) {
  V a = vmul(vload(x), vload(y)), b = NV > 1 ? vmul(vload(x + kW), vload(y + kW)) : vzero();
  for (int t = 2; t < NV; ++t) {
    if (t % 2 == 0) a = vfma(vload(x + t * kW), vload(y + t * kW), a);
    else b = vfma(vload(x + t * kW), vload(y + t * kW), b);
  }
  return vadd(a, b);
}

struct DecodeUnit {
  float* o;        // (D) output row of the head
  const float* q;  // (D) query
  const float* k;  // (n, D) cached keys, row stride C
  const float* v;  // (n, D) cached values, row stride C
};

template <int NV, int U>
void decode_units(const DecodeUnit* u, int32_t n, int32_t C, float scale) {
  alignas(32) float p[U][kAttnMaxL + kW];  // (U, n) scores, then exp(s - max), whole vectors
  const int nv = vectors_for(n);
  // scores, four keys per hsum tree (keys past n score 0 and are selected away below)
  for (int x = 0; x < U; ++x) vstore(p[x] + (nv - 1) * kW, vzero());
  const __m128 vs = _mm_set1_ps(scale);
  for (int32_t j = 0; j < n; j += 4)
    for (int x = 0; x < U; ++x) {
      V d[4];
      for (int m = 0; m < 4; ++m) d[m] = j + m < n ? dot_vec<NV>(u[x].q, u[x].k + int64_t(j + m) * C) : vzero();
      _mm_storeu_ps(p[x] + j, _mm_mul_ps(vhsum_x4(d[0], d[1], d[2], d[3]), vs));
    }
  // softmax numerators and sums over the whole vectors
  const V ninf = vset1(-INFINITY), nf = vset1(float(n));
  V mx[U], sum[U];
  for (int x = 0; x < U; ++x) mx[x] = ninf, sum[x] = vzero();
  for (int t = 0; t < nv; ++t) {
    const V live = _mm256_cmp_ps(vadd(_mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7), vset1(float(t * kW))), nf, _CMP_LT_OQ);
    for (int x = 0; x < U; ++x) mx[x] = vmax(mx[x], _mm256_blendv_ps(ninf, vload(p[x] + t * kW), live));
  }
  for (int x = 0; x < U; ++x) mx[x] = vset1(vhmax(mx[x]));
  for (int t = 0; t < nv; ++t) {
    const V live = _mm256_cmp_ps(vadd(_mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7), vset1(float(t * kW))), nf, _CMP_LT_OQ);
    for (int x = 0; x < U; ++x) {
      const V e = _mm256_and_ps(vexp_fast(vsub(vload(p[x] + t * kW), mx[x])), live);
      vstore(p[x] + t * kW, e);
      sum[x] = vadd(sum[x], e);
    }
  }
  // o = Σ_j e_j v_j / Σ_j e_j
  V acc[U][NV];
  for (int x = 0; x < U; ++x)
    for (int t = 0; t < NV; ++t) acc[x][t] = vzero();
  for (int32_t j = 0; j < n; ++j)
    for (int x = 0; x < U; ++x) {
      const V w = vset1(p[x][j]);
      const float* vj = u[x].v + int64_t(j) * C;  // (D)
      for (int t = 0; t < NV; ++t) acc[x][t] = vfma(w, vload(vj + t * kW), acc[x][t]);
    }
  for (int x = 0; x < U; ++x) {
    const V inv = vset1(1.f / vhsum(sum[x]));
    for (int t = 0; t < NV; ++t) vstore(u[x].o + t * kW, vmul(acc[x][t], inv));
  }
}

// every (sample, head) of [b0, b1) in groups of U, the rest one at a time
template <int NV>
void decode_all(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L, int32_t H,
                int32_t i, int32_t b0, int32_t b1) {
  constexpr int U = NV <= 2 ? 4 : NV <= 4 ? 2 : 1;
  constexpr int32_t D = NV * kW;
  const int32_t C = H * D, n = i + 1;
  const float scale = 1.f / std::sqrt(float(D));
  const int64_t units = int64_t(b1 - b0) * H;
  auto unit = [&](int64_t x) {
    const int32_t b = b0 + int32_t(x / H), h = int32_t(x % H);
    const int64_t kv = int64_t(b) * L * C + h * D;
    return DecodeUnit{out_i + int64_t(b) * C + h * D, q_i + int64_t(b) * C + h * D, k_cache + kv, v_cache + kv};
  };
  int64_t x = 0;
  for (; x + U <= units; x += U) {
    DecodeUnit g[U];
    for (int m = 0; m < U; ++m) g[m] = unit(x + m);
    decode_units<NV, U>(g, n, C, scale);
  }
  for (; x < units; ++x) {
    const DecodeUnit g = unit(x);
    decode_units<NV, 1>(&g, n, C, scale);
  }
}

}  // namespace

bool attention_decode_avx2_shape(int32_t i, int32_t D) {
  return i >= 0 && i < kAttnMaxL && D % kW == 0 && D >= kW && D <= kAttnMaxD;
}

void attention_decode_step_avx2(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L,
                                int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  switch (D / kW) {
    case 1: return decode_all<1>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 2: return decode_all<2>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 3: return decode_all<3>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 4: return decode_all<4>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 5: return decode_all<5>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 6: return decode_all<6>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    case 7: return decode_all<7>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
    default: return decode_all<8>(out_i, q_i, k_cache, v_cache, L, H, i, b0, b1);
  }
}

bool attention_avx2_tile_shape(int32_t L, int32_t H, int32_t D) {
  return L >= 1 && L <= kAttnMaxL && D % kW == 0 && D >= kW && H >= 1 && H <= kMaxH && H * D <= kAttnMaxD;
}

void attention_forward_avx2(float* out, float* att, const float* q, const float* k, const float* v, int32_t L,
                            int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1) {
  const int64_t C = int64_t(H) * D;
  const float scale = 1.f / std::sqrt(float(D));
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
    forward_sample(out + o, att + ao, q + o, k + o, v + o, L, H, D, causal, scale);
  }
}

void attention_backward_avx2(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                             const float* k, const float* v, int32_t L, int32_t H, int32_t D, bool causal, int32_t b0,
                             int32_t b1) {
  const int64_t C = int64_t(H) * D;
  const float scale = 1.f / std::sqrt(float(D));
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
    backward_sample(dq ? dq + o : nullptr, dk ? dk + o : nullptr, dv ? dv + o : nullptr, dout + o, att + ao, q + o,
                    k + o, v + o, L, H, D, causal, scale);
  }
}

}  // namespace matgat::detail
