// AVX-512 multi-head attention for short sequences (L <= 64 agents, head width D <= 64): one
// (sample, head) at a time, every product a broadcast-scalar x vector FMA on register tiles.
// A score row (up to 64 keys) is NL = ceil(L/16) vectors, a feature row (D) is ND = ceil(D/16)
// vectors with a masked tail; K (and V in backward) are transposed once per head into a (D, 64)
// stack tile so that a score row is D broadcast FMAs. Small products through Eigen spent more
// time packing than multiplying at these sizes. Heads of whole-vector width (D a multiple of 16,
// C <= 64: the model's H = 1 and H = 4 at C = 64) take all heads of a sample in one pass
// (forward_sample / backward_sample; four heads of 16 in head-interleaved lanes,
// forward_sample_il / backward_sample_il, also for rows already in that column order: cols_il,
// attention_forward_il / attention_backward_il); other widths go head by head. No Eigen here (ODR,
// HELPER_RULES).
#include <immintrin.h>

#include <algorithm>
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

// dq, dk, dv += (set: =) the head's gradients
template <int NL, int ND>
void backward_head(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q, const float* k,
                   const float* v, int32_t L, int32_t D, int32_t C, bool causal, float scale, bool set) {
  alignas(64) float vt[kAttnMaxD * kPad];    // (D, kPad) V of this head transposed
  alignas(64) float ds[kAttnMaxL * kPad];    // (L, kPad) score gradients
  transpose_head<NL>(vt, v, L, D, C);
  const Mask tail = lanes_below(D, ND - 1);
  const auto put = [&](float* g, const Row<ND>& r) { set ? row_store(g, r, tail) : row_add_to(g, r, tail); };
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
      put(dv + int64_t(j) * C, acc);
    }
    if (dk) {
      const Row<ND> acc = weighted_rows<ND>(
          i0, L, [&](int32_t i) { return ds[i * kPad + j]; }, [&](int32_t i) { return q + int64_t(i) * C; }, tail);
      put(dk + int64_t(j) * C, acc);
    }
  }
  // dQ_i += sum_j ds_ij k_j (j <= i when causal)
  if (dq)
    for (int32_t i = 0; i < L; ++i) {
      const int32_t n = causal ? i + 1 : L;
      const Row<ND> acc = weighted_rows<ND>(
          0, n, [&](int32_t j) { return ds[i * kPad + j]; }, [&](int32_t j) { return k + int64_t(j) * C; }, tail);
      put(dq + int64_t(i) * C, acc);
    }
}

// ---- all heads of a sample in one pass (heads of whole-vector width, C = H·D <= 64) ----
// The per-head form walks the sample's rows once per head, touching one cache line of each row
// per pass; here every row of q/k/v/dout/out/dq/dk/dv is read or written once per sample, whole
// (the rows stream in order, which the hardware prefetcher follows). Every product is a register
// tile of four rows: a score tile (4 rows x NT key vectors) loads each transposed-key vector once
// for four broadcast FMAs, and a weighted-sum tile (4 rows x C, vector t weighted by its head
// t / DV) loads each value / gradient row once for four rows, so loads per FMA drop from about
// two to below one, and 8-16 independent accumulators hide the FMA latency. Causal tiles stop at
// the tile's last row (the probabilities and dS are 0 above the diagonal).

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
      vtranspose(r);  // (the vocabulary's 16 x 16 transpose)
      for (int d = 0; d < kW; ++d) vstore(xt + (cb * kW + d) * kPad + rb * kW, r[d]);
    }
}

constexpr int kR = 4;  // rows of a register tile

// f.template operator()<NT>() for the nt <= NL at hand
template <int NL, typename F>
inline void with_nt(int nt, F&& f) {
  if constexpr (NL > 1)
    if (nt < NL) return with_nt<NL - 1>(nt, f);
  f.template operator()<NL>();
}

// the four floats at p in every 128-bit block
inline V vbcast4(const float* p) { return _mm512_broadcast_f32x4(_mm_loadu_ps(p)); }

// s (4 rows x NT vectors) = x_r (D) · xt (D, kPad) for the four rows x_r: one tile of scores,
// per d one load of each xt vector and a broadcast per row; two accumulator sets (even and odd
// d) when NT <= 2, so there are >= 8 independent FMA chains, 16 at NT = 2 (half the chain depth:
// B32 L27 full H1 / H4 1.01-1.04x)
// (always inlined: GCC 12 left it out of line in the H1 all-heads passes once the file's H4 paths
// called it more often, the tile then going through memory; harness B32 L27 H1 forward 35 -> 33 us).
// Quad: the head-interleaved form (below) - rows interleaved, xt (16, SG) in key groups, per d one
// 16-byte broadcast of the four heads' features x_r[4d .. 4d + 3] per row.
template <int NT, int D, int Stride = kPad, bool Quad = false>
[[gnu::always_inline]] inline void score_tile(V (*s)[NT], const float* const* x, const float* xt) {
  constexpr int P = NT <= 2 ? 2 : 1;
  V acc[P][kR][NT];
  for (int p = 0; p < P; ++p)
    for (int r = 0; r < kR; ++r)
      for (int t = 0; t < NT; ++t) acc[p][r][t] = vzero();
  for (int d = 0; d < D; d += P)
    for (int p = 0; p < P; ++p) {
      V kv[NT];
      for (int t = 0; t < NT; ++t) kv[t] = vload(xt + (d + p) * Stride + t * kW);
      for (int r = 0; r < kR; ++r) {
        const V a = Quad ? vbcast4(x[r] + 4 * (d + p)) : vset1(x[r][d + p]);
        for (int t = 0; t < NT; ++t) acc[p][r][t] = vfma(a, kv[t], acc[p][r][t]);
      }
    }
  for (int r = 0; r < kR; ++r)
    for (int t = 0; t < NT; ++t) s[r][t] = P == 1 ? acc[0][r][t] : vadd(acc[0][r][t], acc[P - 1][r][t]);
}

// s[h][r] (NT vectors) = softmax over the first n[r] lanes of scale · s[h][r], the H heads of a
// 4-row tile at once, so their chains (exps, sum tree, division: ~100 cycles each) interleave;
// one head at a time the out-of-order window did not hide them. The exps are shifted by each
// row's key-0 score (lane 0: always a key) instead of its max, which took a max tree on the
// chain, unless a score exceeds it by more than 30 (e^30 ~ 1e13: sums far from overflow), then
// by the max; the result depends on the shift only by rounding. Lanes from n[r] on are 0.
// (always inlined, as score_tile: GCC 12 called it out of line from the H4 forward)
template <int H, int NT>
[[gnu::always_inline]] inline void softmax_heads(V (*s)[kR][NT], const int32_t* n, float scale) {
  const V sc = vset1(scale), lim = vset1(30.f / scale);
  V sh[H][kR];  // scale x shift of each (head, row)
  Mask big = 0;
  for (int h = 0; h < H; ++h)
    for (int r = 0; r < kR; ++r) {
      const V s0 = _mm512_broadcastss_ps(_mm512_castps512_ps128(s[h][r][0]));
      const V top = vadd(s0, lim);
      for (int t = 0; t < NT; ++t)
        big = Mask(big | _mm512_mask_cmp_ps_mask(lanes_below(n[r], t), s[h][r][t], top, _CMP_GT_OQ));
      sh[h][r] = vmul(s0, sc);
    }
  // a spread of more than 30: the rows' maxima (one vhmax4 tree per head)
  if (big) [[unlikely]]
    for (int h = 0; h < H; ++h) {
      V mx[kR];
      for (int r = 0; r < kR; ++r) {
        mx[r] = vset1(-INFINITY);
        for (int t = 0; t < NT; ++t)
          mx[r] = vmax(mx[r], _mm512_mask_blend_ps(lanes_below(n[r], t), vset1(-INFINITY), s[h][r][t]));
      }
      const V m4 = vhmax4_v(mx[0], mx[1], mx[2], mx[3]);
      for (int r = 0; r < kR; ++r) sh[h][r] = vmul(vbroadcast_lane(m4, r), sc);
    }
  // e = exp(scale·s - scale·shift) (<= e^30 on the kept lanes: no upper clamp), the row sums, one
  // vhsum4 tree and one division per head
  V sum[H][kR], inv[H];
  for (int h = 0; h < H; ++h)
    for (int r = 0; r < kR; ++r) {
      sum[h][r] = vzero();
      for (int t = 0; t < NT; ++t) {
        s[h][r][t] = vexp_lut<false>(_mm512_fmsub_ps(s[h][r][t], sc, sh[h][r]), lanes_below(n[r], t));
        sum[h][r] = vadd(sum[h][r], s[h][r][t]);
      }
    }
  for (int h = 0; h < H; ++h) inv[h] = vdiv(vset1(1.f), vhsum4_v(sum[h][0], sum[h][1], sum[h][2], sum[h][3]));
  for (int h = 0; h < H; ++h)
    for (int r = 0; r < kR; ++r) {
      const V ir = vbroadcast_lane(inv[h], r);
      for (int t = 0; t < NT; ++t) s[h][r][t] = vmul(s[h][r][t], ir);
    }
}

// acc (4 rows x NC vectors) = Σ_{i in [i0, i1)} w(r, h, i) · x_i over C-wide rows x_i, vector t
// of row r weighted by its head h = t / DV, w(r, h, i) = w[i·step + r·RS + h·HS]: per i one load
// of each x_i vector and a broadcast per (row, head)
template <int NC, int DV, int RS, int HS>
inline void weighted_tile(V (*acc)[NC], int32_t i0, int32_t i1, const float* w, int64_t step, const float* x) {
  constexpr int H = NC / DV, C = NC * kW;
  for (int r = 0; r < kR; ++r)
    for (int t = 0; t < NC; ++t) acc[r][t] = vzero();
  for (int32_t i = i0; i < i1; ++i) {
    const float* xi = x + int64_t(i) * C;
    const float* wi = w + i * step;
    V xv[NC];
    for (int t = 0; t < NC; ++t) xv[t] = vload(xi + t * kW);
    for (int r = 0; r < kR; ++r)
      for (int h = 0; h < H; ++h) {
        const V wv = vset1(wi[r * RS + h * HS]);
        for (int u = 0; u < DV; ++u) acc[r][h * DV + u] = vfma(wv, xv[h * DV + u], acc[r][h * DV + u]);
      }
  }
}

// rows r0 + r (< L) of g (L, C) op= acc[r]: store (add = false) or accumulate
template <int NC>
inline void tile_to_rows(float* g, const V (*acc)[NC], int32_t r0, int32_t L, bool add) {
  for (int r = 0; r < kR && r0 + r < L; ++r) {
    float* gr = g + int64_t(r0 + r) * (NC * kW);
    for (int t = 0; t < NC; ++t) vstore(gr + t * kW, add ? vadd(vload(gr + t * kW), acc[r][t]) : acc[r][t]);
  }
}

// row r of a tile at r0 as a pointer into x (L, C), clamped to row L - 1 (rows past L are
// computed and dropped)
inline const float* tile_row(const float* x, int32_t r0, int r, int32_t L, int32_t C) {
  return x + int64_t(std::min(r0 + r, L - 1)) * C;
}

// rows r0 .. r0 + 3 (clamped to L - 1) of x (L, NC·16), one prefetch per cache line: the next
// sample's rows, a tile's worth at a time while this sample computes. (Char arithmetic and no
// early return: GCC 12 deleted these prefetches whole when the address stepped a float pointer,
// or when the helper began with a null check; objdump shows them.)
template <int NC>
inline void prefetch_tile_rows(const float* x, int32_t r0, int32_t L) {
  for (int r = 0; r < kR; ++r) {
    const char* xr = reinterpret_cast<const char*>(x + int64_t(std::min(r0 + r, L - 1)) * (NC * kW));
    for (int t = 0; t < NC; ++t) _mm_prefetch(xr + t * 64, _MM_HINT_T0);
  }
}
// part i0 / 4 of the ceil(L / 4) parts of the n floats at x, one prefetch per cache line
inline void prefetch_part(const float* x, int64_t n, int32_t i0, int32_t L) {
  const int64_t parts = (L + kR - 1) / kR, lo = n * (i0 / kR) / parts, hi = n * (i0 / kR + 1) / parts;
  const char* c = reinterpret_cast<const char*>(x);
  for (int64_t o = lo * 4 / 64 * 64; o < hi * 4; o += 64) _mm_prefetch(c + o, _MM_HINT_T0);
}

// The next sample's blocks (this sample's at the end of a range), prefetched by this sample's
// tiles: at B3200 the blocks come from DRAM, and the hardware prefetchers left the tiles waiting
// (one burst of all ~800 lines before the sample, as in session 5, stalled on the miss queue)
struct Next {
  const float *q, *k, *v, *dout, *att, *dq, *dk, *dv;
};

// rows r0 + r (< L) of g (L, C; rows of whole 64-byte lines, aligned) = acc[r], non-temporal
template <int NC>
inline void stream_rows(float* g, const V (*acc)[NC], int32_t r0, int32_t L) {
  for (int r = 0; r < kR && r0 + r < L; ++r) {
    float* gr = g + int64_t(r0 + r) * (NC * kW);
    for (int t = 0; t < NC; ++t) _mm512_stream_ps(gr + t * kW, acc[r][t]);
  }
}
// dst[0, n) = src[0, n): dst's whole 64-byte lines by non-temporal stores, the partial lines at
// either end (shared with the neighbouring samples' blocks) by masked stores
inline void stream_block(float* dst, const float* src, int64_t n) {
  int64_t i = std::min<int64_t>(n, ((64 - (reinterpret_cast<uintptr_t>(dst) & 63)) & 63) / 4);
  if (i) vstore_m(dst, vload_m(src, mask_n(int(i))), mask_n(int(i)));
  for (; i + kW <= n; i += kW) _mm512_stream_ps(dst + i, vload(src + i));
  if (i < n) vstore_m(dst + i, vload_m(src + i, mask_n(int(n - i))), mask_n(int(n - i)));
}

// A forward whose range writes more than this much att, and at least as much att as out per
// sample (H·L >= C), streams att and out past the caches (non-temporal stores: no read for
// ownership of the lines it overwrites). From there on the backward reads them from memory anyway;
// below it they are still cached when it comes (harness, H4 fwd + bwd: B256 = 3 MB of att 1.04x
// slower streamed, B512 = 6 MB 1.08x faster). bench_kernels B3200 L27: H4 1.04-1.05x (causal and
// dense), H1 (att 0.42x out) 0.96-1.04x, so H1 at L27 is not streamed; streaming att or out alone
// gained nothing at H4.
constexpr int64_t kStreamAttBytes = int64_t(4) << 20;

// forward of one sample, all H = NC / DV heads, four query rows at a time, in two sweeps: first
// per tile the H heads' 4-row score tiles and their softmaxes (probabilities into att and a
// stack tile of the sample's rows; the heads together while the tile's keys fit one vector, one
// by one beyond), each tile prefetching four rows of the next sample's q, k, v; then per tile the
// four output rows as one 4 x C register tile. A tile's softmax chain (exps, sum tree, division)
// then overlaps the next tile's score FMAs instead of stalling the output tile that reads it
// (harness B32 L27 H1: the softmax took ~20% of the one-sweep forward). Streamed (Stream), att
// goes to a stack copy of the sample's block first and out rows straight to memory. q/k/v/out
// (L, C), a (H, L, L).
template <int NL, int NC, int DV, bool Stream>
void forward_sample(float* out, float* a, const float* q, const float* k, const float* v, int32_t L, bool causal,
                    float scale, const Next& nx) {
  constexpr int H = NC / DV, C = NC * kW, D = DV * kW;
  alignas(64) float kt[C * kPad];               // (C, kPad) K transposed, all heads
  alignas(64) float p[NL * kW * H * kPad];      // (R, H, kPad) probabilities of the sample's rows
  alignas(64) float stage[Stream ? H * NL * kW * NL * kW : 1];  // (H, L, L) att of the sample when streamed
  float* as = Stream ? stage : a;
  transpose_sample<NL, NC>(kt, k, L);
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    float* pt = p + i0 * H * kPad;  // (4, H, kPad) the tile's rows
    prefetch_tile_rows<NC>(nx.q, i0, L);
    prefetch_tile_rows<NC>(nx.k, i0, L);
    prefetch_tile_rows<NC>(nx.v, i0, L);
    int32_t n[kR];  // keys of each row's softmax
    for (int r = 0; r < kR; ++r) n[r] = causal ? std::min(i0 + r + 1, L) : L;
    with_nt<NL>((n[kR - 1] + kW - 1) / kW, [&]<int NT>() {
      // heads per softmax group: all of them while a row's scores are one vector (4 x H vectors
      // live), one at a time from two on (a head's tile has 8 chains already; four heads' 32
      // vectors spilled: harness B32 L27 H4 full forward 68 -> 64-65 us, one head vs all four)
      constexpr int G = NT == 1 ? H : 1;
      for (int g0 = 0; g0 < H; g0 += G) {
        V s[G][kR][NT];
        for (int g = 0; g < G; ++g) {
          const float* qr[kR];
          for (int r = 0; r < kR; ++r) qr[r] = tile_row(q, i0, r, L, C) + (g0 + g) * D;
          score_tile<NT, D>(s[g], qr, kt + (g0 + g) * D * kPad);
        }
        softmax_heads<G, NT>(s, n, scale);
        // p's vectors from NT on are never read (the weighted tile stops at the last row's keys)
        for (int g = 0; g < G; ++g)
          for (int r = 0; r < kR; ++r)
            for (int t = 0; t < NL; ++t) {
              const int h = g0 + g;
              const V pv = t < NT ? s[g][r][t] : vzero();
              if (t < NT) vstore(pt + (r * H + h) * kPad + t * kW, pv);
              if (i0 + r < L) vstore_m(as + (int64_t(h) * L + i0 + r) * L + t * kW, pv, lanes_below(L, t));
            }
      }
    });
  }
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    // out_i = Σ_j a_ij v_j over the keys of the tile's last row (the others' extra weights are 0)
    V o[kR][NC];
    weighted_tile<NC, DV, H * kPad, kPad>(o, 0, causal ? std::min(i0 + kR, L) : L, p + i0 * H * kPad, 1, v);
    if constexpr (Stream) stream_rows<NC>(out, o, i0, L);
    else tile_to_rows<NC>(out, o, i0, L, false);
  }
  if constexpr (Stream) stream_block(a, stage, int64_t(H) * L * L);
}

// How the all-heads backward puts a tile into dq, dk, dv: accumulated (Dx::Add), written (Dx::Set)
// or written by non-temporal stores (a large Set call; the rows whole aligned lines)
enum class Put { Add, Set, Stream };

// rows r0 + r (< L) of a gradient g (L, C) from acc, as W says
template <int NC, Put W>
inline void put_rows(float* g, const V (*acc)[NC], int32_t r0, int32_t L) {
  if constexpr (W == Put::Stream) stream_rows<NC>(g, acc, r0, L);
  else tile_to_rows<NC>(g, acc, r0, L, W == Put::Add);
}

// A Set backward whose range writes more than this much of dq, dk, dv streams them (aligned,
// non-temporal): no read for ownership of lines the caches would only evict unread
constexpr int64_t kStreamGradBytes = int64_t(8) << 20;

// backward of one sample, all heads, in 4-row register tiles: dS for every (row, head) into a
// stack tile (with a copy of the probabilities in the same layout), then dV and dK four rows at
// a time and dQ four rows at a time; each row of every gradient is put (W) once, C wide; each
// phase's tiles prefetch the rows (and a part of att) the next sample's same phase reads first
// (not the gradients when they are streamed)
template <int NL, int NC, int DV, Put W>
void backward_sample(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q,
                     const float* k, const float* v, int32_t L, bool causal, float scale, const Next& nx) {
  constexpr bool Stream = W == Put::Stream;
  constexpr int H = NC / DV, C = NC * kW, D = DV * kW, S = NL * kW;
  constexpr int64_t kRow = H * S;             // row stride of ds and at
  alignas(64) float vt[C * kPad];             // (C, kPad) V transposed, all heads
  alignas(64) float ds[kAttnMaxL * H * S];    // (L, H, S) score gradients, rows past L zero
  alignas(64) float at[kAttnMaxL * H * S];    // (L, H, S) probabilities (att) in the same layout
  transpose_sample<NL, NC>(vt, v, L);
  // dS = A .* (dO V^T - rowsum(A .* dO V^T)) * scale; zero outside the causal band
  const V sc = vset1(scale);
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    prefetch_tile_rows<NC>(nx.dout, i0, L);
    prefetch_tile_rows<NC>(nx.v, i0, L);
    prefetch_part(nx.att, int64_t(H) * L * L, i0, L);
    const int32_t nmax = causal ? std::min(i0 + kR, L) : L;
    with_nt<NL>((nmax + kW - 1) / kW, [&]<int NT>() {
      for (int h = 0; h < H; ++h) {
        const float* dr[kR];
        for (int r = 0; r < kR; ++r) dr[r] = tile_row(dout, i0, r, L, C) + h * D;
        V dp[kR][NT], art[kR][NT], dot[kR];
        score_tile<NT, D>(dp, dr, vt + h * D * kPad);
        for (int r = 0; r < kR; ++r) {
          const float* ar = a + (int64_t(h) * L + std::min(i0 + r, L - 1)) * L;  // (L)
          dot[r] = vzero();
          for (int t = 0; t < NT; ++t) {
            art[r][t] = i0 + r < L ? vload_m(ar + t * kW, lanes_below(L, t)) : vzero();
            dot[r] = vfma(art[r][t], dp[r][t], dot[r]);
          }
        }
        const V dot4 = vhsum4_v(dot[0], dot[1], dot[2], dot[3]);
        for (int r = 0; r < kR; ++r) {
          const V dr4 = vbroadcast_lane(dot4, r);
          float* dsr = ds + (i0 + r) * kRow + h * S;  // (S)
          float* atr = at + (i0 + r) * kRow + h * S;  // (S)
          for (int t = 0; t < NL; ++t) {
            vstore(dsr + t * kW, t < NT ? vmul(vmul(art[r][t], vsub(dp[r][t], dr4)), sc) : vzero());
            vstore(atr + t * kW, t < NT ? art[r][t] : vzero());
          }
        }
      }
    });
  }
  V acc[kR][NC];
  // dV_j += Σ_i a_ij dO_i; dK_j += Σ_i ds_ij q_i (i >= j when causal; a and ds are 0 above the
  // diagonal, so a tile's rows share its first row's range)
  for (int32_t j0 = 0; j0 < L; j0 += kR) {
    prefetch_tile_rows<NC>(nx.q, j0, L);
    if constexpr (!Stream) {
      prefetch_tile_rows<NC>(nx.dv, j0, L);
      prefetch_tile_rows<NC>(nx.dk, j0, L);
    }
    const int32_t i0 = causal ? j0 : 0;
    if (dv) {
      weighted_tile<NC, DV, 1, S>(acc, i0, L, at + j0, kRow, dout);
      put_rows<NC, W>(dv, acc, j0, L);
    }
    if (dk) {
      weighted_tile<NC, DV, 1, S>(acc, i0, L, ds + j0, kRow, q);
      put_rows<NC, W>(dk, acc, j0, L);
    }
  }
  // dQ_i += Σ_j ds_ij k_j (j <= i when causal: up to the tile's last row)
  if (dq)
    for (int32_t i0 = 0; i0 < L; i0 += kR) {
      prefetch_tile_rows<NC>(nx.k, i0, L);
      if constexpr (!Stream) prefetch_tile_rows<NC>(nx.dq, i0, L);
      weighted_tile<NC, DV, kRow, S>(acc, 0, causal ? std::min(i0 + kR, L) : L, ds + i0 * kRow, 1, k);
      put_rows<NC, W>(dq, acc, i0, L);
    }
}

// ---- four heads of 16 (C = 64) in head-interleaved lanes ----
// An interleaved row holds feature d of head h at 4d + h: vector g has features 4g .. 4g + 3 of
// the four heads, lane 4f + h. A weighted tile's four head weights of one (row, key) step, stored
// (i, j, h)-contiguous, are then one 16-byte broadcast serving the row's four FMAs (4 row loads +
// 4 broadcasts per 16 FMAs, where the per-head form takes 4 + 16), and a score row's (key, head)
// pairs fill whole vectors, 4 keys x 4 heads each. Rows are permuted in and out by two levels of
// two-source permutes (8 per 64-float row).

struct Idx {
  int32_t v[kW];
};
template <typename F>
constexpr Idx make_idx(F f) {
  Idx r{};
  for (int l = 0; l < kW; ++l) r.v[l] = f(l);
  return r;
}
inline VI vi_load(const Idx& x) { return _mm512_loadu_si512(x.v); }
inline V vperm2(V a, const Idx& x, V b) { return _mm512_permutex2var_ps(a, vi_load(x), b); }  // lane l = (a, b)[x[l]]

// to the interleaved order: pairs of heads first (lane 8·(g % 2) + 2f + h of heads 2p, 2p + 1 for
// g / 2 = 0 or 1), then the two pairs
constexpr Idx kPairLo = make_idx([](int l) { return (l % 2) * kW + 4 * (l / 8) + (l % 8) / 2; });
constexpr Idx kPairHi = make_idx([](int l) { return (l % 2) * kW + 8 + 4 * (l / 8) + (l % 8) / 2; });
constexpr Idx kQuadEven = make_idx([](int l) { return (l % 4 >= 2 ? kW : 0) + 2 * (l / 4) + l % 2; });
constexpr Idx kQuadOdd = make_idx([](int l) { return (l % 4 >= 2 ? kW : 0) + 8 + 2 * (l / 4) + l % 2; });
// back: y[2G], y[2G + 1] -> the pair halves, then each head's 16 features
constexpr Idx kUnPair01 = make_idx([](int l) { return kW * (l / 8) + 4 * ((l % 8) / 2) + l % 2; });
constexpr Idx kUnPair23 = make_idx([](int l) { return kW * (l / 8) + 4 * ((l % 8) / 2) + 2 + l % 2; });
constexpr Idx kUnHead0 = make_idx([](int l) { return kW * (l / 8) + 8 * ((l / 4) % 2) + 2 * (l % 4); });
constexpr Idx kUnHead1 = make_idx([](int l) { return kW * (l / 8) + 8 * ((l / 4) % 2) + 2 * (l % 4) + 1; });

// y[g] lane 4f + h = x[h] lane 4g + f
inline void interleave4(V* y, V x0, V x1, V x2, V x3) {
  const V a0 = vperm2(x0, kPairLo, x1), a1 = vperm2(x0, kPairHi, x1);
  const V b0 = vperm2(x2, kPairLo, x3), b1 = vperm2(x2, kPairHi, x3);
  y[0] = vperm2(a0, kQuadEven, b0);
  y[1] = vperm2(a0, kQuadOdd, b0);
  y[2] = vperm2(a1, kQuadEven, b1);
  y[3] = vperm2(a1, kQuadOdd, b1);
}
// x[h] lane 4g + f = y[g] lane 4f + h (interleave4's inverse)
inline void deinterleave4(V* x, const V* y) {
  const V a0 = vperm2(y[0], kUnPair01, y[1]), a1 = vperm2(y[2], kUnPair01, y[3]);
  const V b0 = vperm2(y[0], kUnPair23, y[1]), b1 = vperm2(y[2], kUnPair23, y[3]);
  x[0] = vperm2(a0, kUnHead0, a1);
  x[1] = vperm2(a0, kUnHead1, a1);
  x[2] = vperm2(b0, kUnHead0, b1);
  x[3] = vperm2(b0, kUnHead1, b1);
}
// one 64-float row (L, 64) -> interleaved
inline void interleave_row(float* dst, const float* src) {
  V y[4];
  interleave4(y, vload(src), vload(src + kW), vload(src + 2 * kW), vload(src + 3 * kW));
  for (int g = 0; g < 4; ++g) vstore(dst + g * kW, y[g]);
}

// xt (16, SG) = x (L, 64) transposed in key groups: xt[d][16m + 4j + h] = x[4m + j][16h + d]
// for the groups m < ceil(L / 4) (keys from L on zero): per group one 16 x 16 transpose
template <int SG>
void transpose_groups(float* xt, const float* x, int32_t L) {
  for (int32_t m = 0; 4 * m < L; ++m) {
    V r[kW];
    for (int j = 0; j < 4; ++j)
      for (int h = 0; h < 4; ++h) r[4 * j + h] = 4 * m + j < L ? vload(x + int64_t(4 * m + j) * 64 + h * kW) : vzero();
    vtranspose(r);
    for (int d = 0; d < kW; ++d) vstore(xt + d * SG + m * kW, r[d]);
  }
}

// the same xt (16, SG) from x in the interleaved column order (x[j][4d + h] = feature d of head h):
// per group and vector g of the four rows one 4 x 4 transpose of 128-bit blocks (block f of row
// j's vector g, the four heads' feature 4g + f, to block j of xt row 4g + f)
template <int SG>
void transpose_groups_from_il(float* xt, const float* x, int32_t L) {
  for (int32_t m = 0; 4 * m < L; ++m)
    for (int g = 0; g < 4; ++g) {
      V r[4];
      for (int j = 0; j < 4; ++j) r[j] = 4 * m + j < L ? vload(x + int64_t(4 * m + j) * 64 + g * kW) : vzero();
      const V a0 = _mm512_shuffle_f32x4(r[0], r[1], 0x44), a1 = _mm512_shuffle_f32x4(r[0], r[1], 0xEE);
      const V b0 = _mm512_shuffle_f32x4(r[2], r[3], 0x44), b1 = _mm512_shuffle_f32x4(r[2], r[3], 0xEE);
      vstore(xt + (4 * g + 0) * SG + m * kW, _mm512_shuffle_f32x4(a0, b0, 0x88));
      vstore(xt + (4 * g + 1) * SG + m * kW, _mm512_shuffle_f32x4(a0, b0, 0xDD));
      vstore(xt + (4 * g + 2) * SG + m * kW, _mm512_shuffle_f32x4(a1, b1, 0x88));
      vstore(xt + (4 * g + 3) * SG + m * kW, _mm512_shuffle_f32x4(a1, b1, 0xDD));
    }
}

// acc (4 rows x 4 vectors, interleaved) = Σ_{i in [i0, i1)} w(r, i) · x_i over interleaved rows
// x_i, w(r, i) = the four head weights at w + i·step + r·RS: per i four row loads and a 16-byte
// broadcast per row
template <int RS>
inline void weighted_tile_il(V (*acc)[4], int32_t i0, int32_t i1, const float* w, int64_t step, const float* x) {
  for (int r = 0; r < kR; ++r)
    for (int g = 0; g < 4; ++g) acc[r][g] = vzero();
  for (int32_t i = i0; i < i1; ++i) {
    const float* xi = x + int64_t(i) * 64;
    const float* wi = w + i * step;
    V xv[4];
    for (int g = 0; g < 4; ++g) xv[g] = vload(xi + g * kW);
    for (int r = 0; r < kR; ++r) {
      const V wv = vbcast4(wi + r * RS);
      for (int g = 0; g < 4; ++g) acc[r][g] = vfma(wv, xv[g], acc[r][g]);
    }
  }
}

// weighted_tile_il<4> for a tile of which only rows r < live are kept: rows from live on take
// row live - 1's weights (read in bounds; their sums are dropped). A copy of its own: one function
// with a live argument ran the il lines 5-10% and natural B32 H4 ~5% slower (session 24 review)
inline void weighted_tile_il_last(V (*acc)[4], int32_t i0, int32_t i1, const float* w, int64_t step, const float* x,
                                  int live) {
  for (int r = 0; r < kR; ++r)
    for (int g = 0; g < 4; ++g) acc[r][g] = vzero();
  for (int32_t i = i0; i < i1; ++i) {
    const float* xi = x + int64_t(i) * 64;
    const float* wi = w + i * step;
    V xv[4];
    for (int g = 0; g < 4; ++g) xv[g] = vload(xi + g * kW);
    for (int r = 0; r < kR; ++r) {
      const V wv = vbcast4(wi + 4 * std::min(r, live - 1));
      for (int g = 0; g < 4; ++g) acc[r][g] = vfma(wv, xv[g], acc[r][g]);
    }
  }
}

// rows r0 + r (< L) of g (L, 64) from an interleaved tile, as W says
// (In: g in the interleaved column order, the tile put as it is)
template <Put W, bool In>
inline void put_rows_il(float* g, const V (*acc)[4], int32_t r0, int32_t L) {
  if constexpr (In) return put_rows<4, W>(g, acc, r0, L);
  V rows[kR][4];
  for (int r = 0; r < kR; ++r) deinterleave4(rows[r], acc[r]);
  put_rows<4, W>(g, rows, r0, L);
}

// backward of one sample at H = 4, D = 16 in interleaved lanes: dO, q, k, att permuted into stack
// copies and V transposed in key groups; then dS for the four heads of four rows at a time (the
// dO·V^T tile over 4 x 4 (key, head) lanes: causal tiles stop at the last row's key group), then
// dV and dK four rows at a time and dQ four rows at a time, each row put (W) once. In: dout, q, k,
// v, dq, dk, dv in the interleaved column order already (attention_backward_il), read and put as
// they are, and a in the (L, L, 4) order: read in place, not copied.
template <int NL, Put W, bool In>
void backward_sample_il(float* dq, float* dk, float* dv, const float* dout, const float* a, const float* q,
                        const float* k, const float* v, int32_t L, bool causal, float scale, const Next& nx) {
  constexpr bool Stream = W == Put::Stream;
  constexpr int C = 64, R = NL * kW, SG = NL * 64;  // rows of the tiles, row stride of ati / dsi
  alignas(64) float vt[kW * SG];   // (16, SG) V transposed in key groups
  alignas(64) float ati[In ? 1 : R * SG];  // (R, L/4, 4, 4) probabilities, (i, j, h); rows from L on zero
  alignas(64) float dsi[R * SG];   // (R, L/4, 4, 4) score gradients in the same order
  alignas(64) float doc[In ? 1 : R * C];  // (L, 64) dO rows interleaved
  alignas(64) float qc[In ? 1 : R * C];   // (L, 64) q rows interleaved
  alignas(64) float kc[In ? 1 : R * C];   // (L, 64) k rows interleaved
  const float* doi = In ? dout : doc;
  const float* qi = In ? q : qc;
  const float* ki = In ? k : kc;
  const int32_t ngl = (L + 3) / 4;  // key groups
  // the probabilities in (i, j, h) order and their row stride: In, a itself (L, L, 4)
  const float* at = In ? a : ati;
  const int64_t ast = In ? 4 * L : SG;
  const Mask lastg = mask_n(4 * (L - 4 * (ngl - 1)));  // lanes of a row's last key group
  // key group m of row i of a (In: the last group masked, rows from L on as row L - 1)
  const auto at_group = [&](int32_t i, int32_t m) {
    return vload_m(at + std::min(i, L - 1) * ast + m * kW, m + 1 < ngl ? kAllLanes : lastg);
  };
  if constexpr (In) transpose_groups_from_il<SG>(vt, v, L);
  else transpose_groups<SG>(vt, v, L);
  for (int32_t i = 0; i < L; ++i) {
    if constexpr (!In) {
      interleave_row(doc + i * C, dout + int64_t(i) * C);
      if (dk) interleave_row(qc + i * C, q + int64_t(i) * C);
      if (dq) interleave_row(kc + i * C, k + int64_t(i) * C);
      for (int t = 0; t < NL; ++t) {
        V y[4];
        const Mask m = lanes_below(L, t);
        const float* ar = a + int64_t(i) * L + t * kW;  // (L) of head 0
        const int64_t hs = int64_t(L) * L;
        interleave4(y, vload_m(ar, m), vload_m(ar + hs, m), vload_m(ar + 2 * hs, m), vload_m(ar + 3 * hs, m));
        for (int u = 0; u < 4; ++u) vstore(ati + i * SG + (4 * t + u) * kW, y[u]);
      }
    }
  }
  if constexpr (!In)
    for (int32_t i = L; i < (L + kR - 1) / kR * kR; ++i)
      for (int32_t m = 0; m < ngl; ++m) vstore(ati + i * SG + m * kW, vzero());
  // dS = A .* (dO V^T - rowsum(A .* dO V^T)) * scale (per head: lanes h of the key groups); ati
  // and dsi are 0 above the diagonal
  const V sc = vset1(scale);
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    prefetch_tile_rows<4>(nx.dout, i0, L);
    prefetch_tile_rows<4>(nx.v, i0, L);
    prefetch_part(nx.att, int64_t(4) * L * L, i0, L);
    const int32_t ng = causal ? (std::min(i0 + kR, L) + 3) / 4 : ngl;
    const float* dr[kR];
    for (int r = 0; r < kR; ++r) dr[r] = doi + std::min(i0 + r, L - 1) * C;
    V dot[kR];
    for (int r = 0; r < kR; ++r) dot[r] = vzero();
    // dO·V^T in blocks of up to 4 key groups into dsi, A .* dO·V^T summed into dot
    for (int32_t m0 = 0; m0 < ng; m0 += 4)
      with_nt<4>(std::min(4, ng - m0), [&]<int MB>() {
        V dp[kR][MB];
        score_tile<MB, kW, SG, true>(dp, dr, vt + m0 * kW);
        for (int r = 0; r < kR; ++r)
          for (int t = 0; t < MB; ++t) {
            const int64_t o = (i0 + r) * SG + (m0 + t) * kW;
            dot[r] = vfma(In ? at_group(i0 + r, m0 + t) : vload(ati + o), dp[r][t], dot[r]);
            vstore(dsi + o, dp[r][t]);
          }
      });
    for (int r = 0; r < kR; ++r) {
      const V dr4 = vfold_heads_sum<4>(dot[r]);  // every 128-bit block: the four heads' sums
      for (int32_t m = 0; m < ng; ++m) {
        const int64_t o = (i0 + r) * SG + m * kW;
        vstore(dsi + o, vmul(vmul(In ? at_group(i0 + r, m) : vload(ati + o), vsub(vload(dsi + o), dr4)), sc));
      }
    }
  }
  V acc[kR][4];
  // dV_j += Σ_i a_ij dO_i; dK_j += Σ_i ds_ij q_i (i >= j when causal)
  for (int32_t j0 = 0; j0 < L; j0 += kR) {
    prefetch_tile_rows<4>(nx.q, j0, L);
    if constexpr (!Stream) {
      prefetch_tile_rows<4>(nx.dv, j0, L);
      prefetch_tile_rows<4>(nx.dk, j0, L);
    }
    const int32_t i0 = causal ? j0 : 0;
    if (dv) {
      if (!In) weighted_tile_il<4>(acc, i0, L, ati + j0 * 4, SG, doi);
      else if (j0 + kR > L) weighted_tile_il_last(acc, i0, L, at + j0 * 4, ast, doi, L - j0);
      else weighted_tile_il<4>(acc, i0, L, at + j0 * 4, ast, doi);
      put_rows_il<W, In>(dv, acc, j0, L);
    }
    if (dk) {
      weighted_tile_il<4>(acc, i0, L, dsi + j0 * 4, SG, qi);
      put_rows_il<W, In>(dk, acc, j0, L);
    }
  }
  // dQ_i += Σ_j ds_ij k_j (j <= i when causal: up to the tile's last row)
  if (dq)
    for (int32_t i0 = 0; i0 < L; i0 += kR) {
      prefetch_tile_rows<4>(nx.k, i0, L);
      if constexpr (!Stream) prefetch_tile_rows<4>(nx.dq, i0, L);
      weighted_tile_il<SG>(acc, 0, causal ? std::min(i0 + kR, L) : L, dsi + i0 * SG, 4, ki);
      put_rows_il<W, In>(dq, acc, i0, L);
    }
}

// lanes of key group m (keys 4m .. 4m + 3, four heads each) holding one of the first n keys
inline Mask group_keys(int32_t n, int32_t m) {
  const int32_t k = n - 4 * m;
  return k >= 4 ? kAllLanes : k <= 0 ? Mask(0) : Mask((1u << (4 * k)) - 1u);
}

// p rows r (SG apart, ng key groups) = exp(scale · p - shift) per (row, head) over the keys < n[r]
// and ir[r] = the inverses of their sums (lane 4f + h: head h's), so ir[r] · p row r is the softmax:
// the heads are the lanes h of every 128-bit block, so a row's four softmaxes are one sweep over
// its groups, with the sums and maxima folded over the blocks; the four rows go together so their
// exp / sum / division chains interleave. Shift: each (row, head)'s key-0 score (block 0 of group
// 0), unless a score exceeds it by more than 30 (then the maxima, for the whole tile). Lanes from
// n[r] on are 0; the groups [ng, NG) are left as they are.
template <int SG>
[[gnu::always_inline]] inline void exp_sums_il(float* p, V* ir, int32_t ng, const int32_t* n, float scale) {
  const V sc = vset1(scale), lim = vset1(30.f / scale);
  V sh[kR];
  Mask big = 0;
  for (int r = 0; r < kR; ++r) {
    const V s0 = vload(p + r * SG);
    const V b0 = _mm512_shuffle_f32x4(s0, s0, 0);
    const V top = vadd(b0, lim);
    for (int32_t m = 0; m < ng; ++m)
      big = Mask(big | _mm512_mask_cmp_ps_mask(group_keys(n[r], m), vload(p + r * SG + m * kW), top, _CMP_GT_OQ));
    sh[r] = vmul(b0, sc);
  }
  if (big) [[unlikely]]
    for (int r = 0; r < kR; ++r) {
      V mx = vset1(-INFINITY);
      for (int32_t m = 0; m < ng; ++m)
        mx = vmax(mx, _mm512_mask_blend_ps(group_keys(n[r], m), vset1(-INFINITY), vload(p + r * SG + m * kW)));
      sh[r] = vmul(vfold_heads_max<4>(mx), sc);
    }
  V sum[kR];
  for (int r = 0; r < kR; ++r) sum[r] = vzero();
  for (int32_t m = 0; m < ng; ++m)
    for (int r = 0; r < kR; ++r) {
      float* pm = p + r * SG + m * kW;
      const V e = vexp_lut<false>(_mm512_fmsub_ps(vload(pm), sc, sh[r]), group_keys(n[r], m));
      vstore(pm, e);
      sum[r] = vadd(sum[r], e);
    }
  // block r of all = row r's four head sums: one division for the tile's 16 (row, head) pairs
  V all = vfold_heads_sum<4>(sum[0]);
  all = _mm512_mask_blend_ps(0x00F0, all, vfold_heads_sum<4>(sum[1]));
  all = _mm512_mask_blend_ps(0x0F00, all, vfold_heads_sum<4>(sum[2]));
  all = _mm512_mask_blend_ps(0xF000, all, vfold_heads_sum<4>(sum[3]));
  const V inv = vdiv(vset1(1.f), all);
  ir[0] = _mm512_shuffle_f32x4(inv, inv, 0x00);
  ir[1] = _mm512_shuffle_f32x4(inv, inv, 0x55);
  ir[2] = _mm512_shuffle_f32x4(inv, inv, 0xAA);
  ir[3] = _mm512_shuffle_f32x4(inv, inv, 0xFF);
}

// rows i0 + r (< L) of a (L, L, 4) (attention_forward_il) = the tile's probabilities p (rows SG
// apart, ng key groups; the rest 0) times the inverse sums ir, the key groups as they are, the
// last one masked to the keys below L
template <int SG>
inline void put_att_rows_packed(float* a, const float* p, const V* ir, int32_t i0, int32_t ng, int32_t L) {
  const int32_t ngl = (L + 3) / 4;
  for (int r = 0; r < kR && i0 + r < L; ++r) {
    float* ar = a + int64_t(i0 + r) * 4 * L;  // (L, 4)
    for (int32_t m = 0; m < ngl; ++m) {
      const V x = m < ng ? vmul(vload(p + r * SG + m * kW), ir[r]) : vzero();
      vstore_m(ar + m * kW, x, m + 1 < ngl ? kAllLanes : mask_n(4 * (L - 4 * m)));
    }
  }
}

// forward of one sample at H = 4, D = 16 in interleaved lanes: q and v permuted into stack copies,
// K transposed in key groups; per 4-row tile the scores of the four heads over 4 x 4 (key, head)
// lanes (causal tiles stop at the last row's key group) into a stack tile, their exps and inverse
// sums, att = exps x inverse sums written back per head (8 permutes per 16 keys of a row), then
// the four output rows as one interleaved register tile of exp-weighted v rows times the inverse
// sums (the normalisation in the two passes that read the exps, not a pass of its own); each
// tile prefetches four rows of the next sample's q, k, v.
// Streamed (Stream), att goes to a stack copy of the sample's block first and out rows straight
// to memory. q/k/v/out (L, 64), a (4, L, L). In: q, k, v, out in the interleaved column order already
// (attention_forward_il): q, v read as they are, out's tile stored as it is, and a (L, L, 4) written
// in the tile's own (i, j, h) order.
template <int NL, bool Stream, bool In>
void forward_sample_il(float* out, float* a, const float* q, const float* k, const float* v, int32_t L, bool causal,
                       float scale, const Next& nx) {
  constexpr int C = 64, R = NL * kW, SG = NL * 64;
  alignas(64) float kt[kW * SG];  // (16, SG) K transposed in key groups
  alignas(64) float p[kR * SG];   // (4, L/4, 4, 4) scores, then probabilities, of the tile's rows
  alignas(64) float qc[In ? 1 : R * C];  // (L, 64) q rows interleaved
  alignas(64) float vc[In ? 1 : R * C];  // (L, 64) v rows interleaved
  const float* qi = In ? q : qc;
  const float* vi = In ? v : vc;
  alignas(64) float stage[Stream ? 4 * R * R : 1];  // (4, L, L) att of the sample when streamed
  float* as = Stream ? stage : a;
  const int32_t ngl = (L + 3) / 4;  // key groups
  const int64_t hs = int64_t(L) * L;
  if constexpr (In) {
    transpose_groups_from_il<SG>(kt, k, L);
  } else {
    transpose_groups<SG>(kt, k, L);
    for (int32_t i = 0; i < L; ++i) {
      interleave_row(qc + i * C, q + int64_t(i) * C);
      interleave_row(vc + i * C, v + int64_t(i) * C);
    }
  }
  for (int32_t i0 = 0; i0 < L; i0 += kR) {
    prefetch_tile_rows<4>(nx.q, i0, L);
    prefetch_tile_rows<4>(nx.k, i0, L);
    prefetch_tile_rows<4>(nx.v, i0, L);
    int32_t n[kR];  // keys of each row's softmax
    for (int r = 0; r < kR; ++r) n[r] = causal ? std::min(i0 + r + 1, L) : L;
    const int32_t ng = causal ? (n[kR - 1] + 3) / 4 : ngl;
    const float* qr[kR];
    for (int r = 0; r < kR; ++r) qr[r] = qi + std::min(i0 + r, L - 1) * C;
    for (int32_t m0 = 0; m0 < ng; m0 += 4)
      with_nt<4>(std::min(4, ng - m0), [&]<int MB>() {
        V s[kR][MB];
        score_tile<MB, kW, SG, true>(s, qr, kt + m0 * kW);
        for (int r = 0; r < kR; ++r)
          for (int t = 0; t < MB; ++t) vstore(p + r * SG + (m0 + t) * kW, s[r][t]);
      });
    V ir[kR];  // (4) inverse sums, lane 4f + h: head h's
    exp_sums_il<SG>(p, ir, ng, n, scale);
    // att rows (the groups from ng on 0): head by head, or (In) in (i, j, h) order as they are
    if constexpr (In) {
      put_att_rows_packed<SG>(as, p, ir, i0, ng, L);
    } else {
      for (int r = 0; r < kR && i0 + r < L; ++r)
        for (int t = 0; t < NL; ++t) {
          V x[4], y[4];
          for (int u = 0; u < 4; ++u)
            y[u] = 4 * t + u < ng ? vmul(vload(p + r * SG + (4 * t + u) * kW), ir[r]) : vzero();
          deinterleave4(x, y);
          for (int h = 0; h < 4; ++h) vstore_m(as + h * hs + int64_t(i0 + r) * L + t * kW, x[h], lanes_below(L, t));
        }
    }
    // out_i = Σ_j a_ij v_j over the keys of the tile's last row (the others' extra weights are 0)
    V o[kR][4], rows[kR][4];
    weighted_tile_il<SG>(o, 0, n[kR - 1], p, 4, vi);
    for (int r = 0; r < kR; ++r) {
      for (int g = 0; g < 4; ++g) o[r][g] = vmul(o[r][g], ir[r]);
      if constexpr (In) for (int g = 0; g < 4; ++g) rows[r][g] = o[r][g];
      else deinterleave4(rows[r], o[r]);
    }
    if constexpr (Stream) stream_rows<4>(out, rows, i0, L);
    else tile_to_rows<4>(out, rows, i0, L, false);
  }
  if constexpr (Stream) stream_block(a, stage, 4 * hs);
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
                              int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1, bool cols_il) {
  (void)B;
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  // streamed: out's rows are whole 64-byte lines (C = NC·16), aligned when out is
  const bool stream = (reinterpret_cast<uintptr_t>(out) & 63) == 0 && H * L >= C &&
                      int64_t(b1 - b0) * H * L * L * 4 > kStreamAttBytes;
  if (wide_shape(H, D))
    return dispatch_wide(L, C, D, [&]<int NL, int NC, int DV>() {
      for (int32_t b = b0; b < b1; ++b) {
        const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
        const int64_t on = b + 1 < b1 ? o + int64_t(L) * C : o;
        const Next nx{q + on, k + on, v + on, nullptr, nullptr, nullptr, nullptr, nullptr};  // q, k, v read
        if constexpr (NC == 4 && DV == 1) {
          const auto run = [&]<bool S, bool In>() {
            forward_sample_il<NL, S, In>(out + o, att + ao, q + o, k + o, v + o, L, causal, scale, nx);
          };
          if (cols_il) stream ? run.template operator()<true, true>() : run.template operator()<false, true>();
          else stream ? run.template operator()<true, false>() : run.template operator()<false, false>();
        } else if (stream) {
          forward_sample<NL, NC, DV, true>(out + o, att + ao, q + o, k + o, v + o, L, causal, scale, nx);
        } else {
          forward_sample<NL, NC, DV, false>(out + o, att + ao, q + o, k + o, v + o, L, causal, scale, nx);
        }
      }
      if (stream) _mm_sfence();  // the streamed stores ordered before whatever reads them next
    });
  dispatch(L, D, [&]<int NL, int ND>() {
    for_heads(L, H, D, b0, b1, [&](int64_t o, int64_t ao) {
      forward_head<NL, ND>(out + o, att + ao, q + o, k + o, v + o, L, D, C, causal, scale);
    });
  });
}

void attention_backward_avx512(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                               const float* k, const float* v, int32_t B, int32_t L, int32_t H, int32_t D,
                               bool causal, int32_t b0, int32_t b1, bool set, bool cols_il) {
  (void)B;
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  // streamed: a Set range of more than kStreamGradBytes of gradients, each asked-for one aligned
  const auto unaligned = [](const float* g) { return g && (reinterpret_cast<uintptr_t>(g) & 63) != 0; };
  const int64_t grads = (dq != nullptr) + (dk != nullptr) + (dv != nullptr);
  const bool stream = set && wide_shape(H, D) && !unaligned(dq) && !unaligned(dk) && !unaligned(dv) &&
                      grads * (b1 - b0) * L * C * 4 > kStreamGradBytes;
  if (wide_shape(H, D))
    return dispatch_wide(L, C, D, [&]<int NL, int NC, int DV>() {
      for (int32_t b = b0; b < b1; ++b) {
        const int64_t o = int64_t(b) * L * C, ao = int64_t(b) * H * L * L;
        const int64_t on = b + 1 < b1 ? o + int64_t(L) * C : o, an = b + 1 < b1 ? ao + int64_t(H) * L * L : ao;
        // (a gradient not asked for prefetches q's rows again: a null check inside the prefetch
        // helper made GCC 12 delete its prefetches)
        const Next nx{q + on, k + on, v + on, dout + on, att + an, (dq ? dq : q) + on, (dk ? dk : q) + on,
                      (dv ? dv : q) + on};
        float *gq = dq ? dq + o : nullptr, *gk = dk ? dk + o : nullptr, *gv = dv ? dv + o : nullptr;
        const auto run = [&]<Put W>() {
          if constexpr (NC == 4 && DV == 1) {
            const auto il = [&]<bool In>() {
              backward_sample_il<NL, W, In>(gq, gk, gv, dout + o, att + ao, q + o, k + o, v + o, L, causal, scale, nx);
            };
            cols_il ? il.template operator()<true>() : il.template operator()<false>();
          } else
            backward_sample<NL, NC, DV, W>(gq, gk, gv, dout + o, att + ao, q + o, k + o, v + o, L, causal, scale, nx);
        };
        if (stream) run.template operator()<Put::Stream>();
        else if (set) run.template operator()<Put::Set>();
        else run.template operator()<Put::Add>();
      }
      if (stream) _mm_sfence();  // the streamed stores ordered before whatever reads them next
    });
  dispatch(L, D, [&]<int NL, int ND>() {
    for_heads(L, H, D, b0, b1, [&](int64_t o, int64_t ao) {
      backward_head<NL, ND>(dq ? dq + o : nullptr, dk ? dk + o : nullptr, dv ? dv + o : nullptr, dout + o, att + ao,
                            q + o, k + o, v + o, L, D, C, causal, scale, set);
    });
  });
}

}  // namespace matgat::detail
