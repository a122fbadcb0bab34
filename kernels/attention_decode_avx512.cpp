// AVX-512 incremental decode step (attention_decode_step, kernels/attention.h) for L <= 64 keys
// and head width D <= 64. Two passes over the cached rows 0..i instead of the reference's online
// rescaling: scores, the softmax over them as whole vectors, then the weighted sum of values as
// broadcast x vector FMAs (two accumulator sets). Heads of whole vectors with H in 1, 2, 4 (the
// model's H1 D64 and H4 D16) take the tree form, one sample at a time: the (key, head) dot
// vectors of a block of 16 / H keys are folded into one score vector by a blend / shuffle tree,
// lane l = key l / H, head l % H, so all heads share one softmax. Other widths (D = 7, 17, 40,
// H = 3) take the per-head form, four keys per hsum tree, 2-4 samples per pass so that the
// per-sample chains overlap. A sample's arithmetic never depends on its neighbours (the same result
// at any [b0, b1) split). Rows > i of the caches are never read. H4 D16 rows in the head-interleaved
// column order (attention_decode_step_il) take a form of their own: four FMAs a key row and a
// block fold per four keys.
// No Eigen here (ODR, HELPER_RULES).
#include <immintrin.h>

#include <cmath>
#include <cstdint>

#include "kernels/attention_simd.h"

namespace matgat::detail {
namespace {

#include "kernels/vec_avx512.inc"

// feature vector t of a head row (the last one masked to D)
template <int ND>
inline V head_vec(const float* p, int t, Mask tail) {
  return t + 1 < ND ? vload(p + t * kW) : vload_m(p + t * kW, tail);
}

// vhsum4's reduction tree of a, b, c, d without its final permute: Σ lanes of the k-th in lane 4k
inline V hsum4_lanes(V a, V b, V c, V d) {
  const V ab = _mm512_add_ps(_mm512_shuffle_f32x4(a, b, 0x44), _mm512_shuffle_f32x4(a, b, 0xEE));
  const V cd = _mm512_add_ps(_mm512_shuffle_f32x4(c, d, 0x44), _mm512_shuffle_f32x4(c, d, 0xEE));
  const V x = _mm512_add_ps(_mm512_shuffle_f32x4(ab, cd, 0x88), _mm512_shuffle_f32x4(ab, cd, 0xDD));
  const V y = _mm512_add_ps(x, _mm512_permute_ps(x, 0x4E));
  return _mm512_add_ps(y, _mm512_permute_ps(y, 0xB1));
}

// acc with lanes [P·g, P·g + P) set to lanes 0, 4, .., 4(P - 1) of t (P = 2 or 4 sums per slot):
// score vectors are assembled in registers and stored whole, so the softmax's vector loads
// forward from one store instead of waiting for several narrow ones to retire
template <int P>
inline V place_sums(V acc, V t, int g) {
  const __m512i idx = P == 4 ? _mm512_setr_epi32(0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12)
                             : _mm512_setr_epi32(0, 4, 0, 4, 0, 4, 0, 4, 0, 4, 0, 4, 0, 4, 0, 4);
  return _mm512_mask_permutexvar_ps(acc, Mask(((1u << P) - 1u) << (P * g)), idx, t);
}

// Pointers of the S samples decoded together in one pass.
template <int S>
struct Group {
  float* o[S];        // (D) output row of each sample's head
  const float* q[S];  // (D) query of each sample's head
  const float* k[S];  // row 0 of each sample's head in the key cache, row stride C
  const float* v[S];  // row 0 of each sample's head in the value cache, row stride C
};

// Group g of S consecutive samples from b, head offset ho, sample strides of q/out (C) and of
// the caches (L·C)
template <int S>
inline Group<S> group_at(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int64_t L,
                         int64_t C, int32_t b, int64_t ho) {
  Group<S> g;
  for (int s = 0; s < S; ++s) {
    const int64_t bs = b + s;
    g.o[s] = out_i + bs * C + ho;
    g.q[s] = q_i + bs * C + ho;
    g.k[s] = k_cache + bs * L * C + ho;
    g.v[s] = v_cache + bs * L * C + ho;
  }
  return g;
}

// o (D) = softmax_j(scale · q·k_j) weighted sum of v_j over j < n, for S samples' heads at once:
// every step below is done for each sample before the next step, so the S dependent chains
// (dots -> max -> exp -> sum -> weighted values) of one decode step overlap. Each sample's
// arithmetic is the same sequence of operations at every S (bit-identical whatever the grouping).
template <int ND, int S>
void decode_heads(const Group<S>& g, int32_t C, int32_t D, int32_t n, float scale) {
  const Mask tail = mask_n(D - (ND - 1) * kW);
  V q[S][ND];
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < ND; ++t) q[s][t] = vmul(head_vec<ND>(g.q[s], t, tail), vset1(scale));
  // scores: four keys per horizontal reduction (keys >= n as 0, never read), sixteen per vector
  alignas(64) float sc[S][kAttnMaxL];  // (S, n)
  auto key_dot = [&](int s, int32_t j) {
    if (j >= n) return vzero();
    const float* kr = g.k[s] + int64_t(j) * C;  // (D)
    V p = vmul(q[s][0], head_vec<ND>(kr, 0, tail));
    for (int t = 1; t < ND; ++t) p = vfma(q[s][t], head_vec<ND>(kr, t, tail), p);
    return p;
  };
  const int nv = (n + kW - 1) / kW;
  for (int t = 0; t < nv; ++t) {
    V sv[S];
    for (int s = 0; s < S; ++s) sv[s] = vzero();
    for (int q4 = 0; q4 < 4 && t * kW + 4 * q4 < n; ++q4) {
      const int32_t j = t * kW + 4 * q4;
      for (int s = 0; s < S; ++s)
        sv[s] = place_sums<4>(sv[s], hsum4_lanes(key_dot(s, j), key_dot(s, j + 1), key_dot(s, j + 2), key_dot(s, j + 3)),
                              q4);
    }
    for (int s = 0; s < S; ++s) vstore(sc[s] + t * kW, sv[s]);
  }
  // softmax over the n scores (up to four vectors)
  V mx[S], sum[S], inv[S];
  for (int s = 0; s < S; ++s) mx[s] = vset1(-INFINITY), sum[s] = vzero();
  for (int t = 0; t < nv; ++t) {
    const Mask m = mask_n(n - t * kW < kW ? int(n - t * kW) : kW);
    for (int s = 0; s < S; ++s) mx[s] = vmax(mx[s], vselect(m, vload_m(sc[s] + t * kW, m), vset1(-INFINITY)));
  }
  for (int s = 0; s < S; ++s) mx[s] = vset1(vhmax(mx[s]));
  for (int t = 0; t < nv; ++t) {
    const Mask m = mask_n(n - t * kW < kW ? int(n - t * kW) : kW);
    for (int s = 0; s < S; ++s) {
      const V e = vkeep(vexp(vsub(vload_m(sc[s] + t * kW, m), mx[s])), m);
      vstore(sc[s] + t * kW, e);
      sum[s] = vadd(sum[s], e);
    }
  }
  for (int s = 0; s < S; ++s) inv[s] = vset1(1.f / vhsum(sum[s]));
  // o = Σ_j p_j v_j / Σ_j p_j, even and odd keys into two accumulator sets (the loop is unrolled
  // by two so that both sets stay in registers: indexed by j & 1 they went through the stack)
  V acc0[S][ND], acc1[S][ND];
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < ND; ++t) acc0[s][t] = vzero(), acc1[s][t] = vzero();
  auto add_key = [&](V(&acc)[S][ND], int32_t j) {
    for (int s = 0; s < S; ++s) {
      const V pj = vset1(sc[s][j]);
      const float* vr = g.v[s] + int64_t(j) * C;  // (D)
      for (int t = 0; t < ND; ++t) acc[s][t] = vfma(pj, head_vec<ND>(vr, t, tail), acc[s][t]);
    }
  };
  int32_t j = 0;
  for (; j + 2 <= n; j += 2) add_key(acc0, j), add_key(acc1, j + 1);
  if (j < n) add_key(acc0, j);
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < ND; ++t) {
      const V r = vmul(vadd(acc0[s][t], acc1[s][t]), inv[s]);
      if (t + 1 < ND)
        vstore(g.o[s] + t * kW, r);
      else
        vstore_m(g.o[s] + t * kW, r, tail);
    }
}

// Samples per pass: enough independent chains to hide the latencies, few enough that the
// accumulators (S·2·ND vectors) and queries (S·ND) stay in the 32 registers.
template <int ND>
constexpr int kGroup = ND <= 2 ? 4 : 2;

template <int ND>
void decode_step(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L, int32_t H,
                 int32_t D, int32_t i, int32_t b0, int32_t b1) {
  constexpr int S = kGroup<ND>;
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  int32_t b = b0;
  for (; b + S <= b1; b += S)
    for (int32_t h = 0; h < H; ++h)
      decode_heads<ND, S>(group_at<S>(out_i, q_i, k_cache, v_cache, L, C, b, h * D), C, D, i + 1, scale);
  for (; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h)
      decode_heads<ND, 1>(group_at<1>(out_i, q_i, k_cache, v_cache, L, C, b, h * D), C, D, i + 1, scale);
}

// ---- the tree form: sixteen dot-product vectors reduced into one score vector ----
// For heads of whole vectors (D = VPF·16, C = NV·16 <= 64, H = NV / VPF in {1, 2, 4}) each
// (key, head) dot q_h·k_j,h is first a vector of 16 partial sums (VPF FMAs); sixteen of them (a
// block of KPV = 16 / H keys) are then folded into one vector of their sums by a four-level tree
// in which each step halves two vectors into one with one shuffle, two blends and one add (the
// lanes a keeps and the lanes b keeps are blended, then the crossed halves swapped in), about one
// shuffle per score where the hsum4 form spent over two. Pairs of keys past n are not folded.
// The tree leaves input s in lane bitrev4(s); one permute per block puts the scores back in key
// order (lane l = key t·KPV + l / H, head l % H), so one softmax serves all heads, each head's max
// and sum a fold of the lanes l % H (vfold_heads_*).

// a and b halved at level Lv (0: 256-bit halves .. 3: neighbouring lanes): lane x of the result
// is a's pair sum where bit (3 - Lv) of x is clear, b's where it is set
template <int Lv>
inline V fold_pair(V a, V b) {
  constexpr Mask m = Lv == 0 ? 0xFF00 : Lv == 1 ? 0xF0F0 : Lv == 2 ? 0xCCCC : 0xAAAA;
  const V keep = _mm512_mask_blend_ps(m, a, b);   // a's own lanes, b's own lanes
  const V cross = _mm512_mask_blend_ps(m, b, a);  // the lanes each must take from its partner
  V sw;
  if constexpr (Lv == 0) sw = _mm512_shuffle_f32x4(cross, cross, 0x4E);
  else if constexpr (Lv == 1) sw = _mm512_shuffle_f32x4(cross, cross, 0xB1);
  else if constexpr (Lv == 2) sw = _mm512_permute_ps(cross, 0x4E);
  else sw = _mm512_permute_ps(cross, 0xB1);
  return vadd(keep, sw);
}

// x[0..16) -> the vector whose lane l holds Σ lanes of x[s] for s = bitrev4(l) (in key order after
// the permute); inputs s >= live are zero and pairs of them are skipped
inline V fold_tree(V (&x)[16], int live) {
  for (int p = 0; p < 8; ++p) x[p] = 2 * p < live ? fold_pair<0>(x[2 * p], x[2 * p + 1]) : vzero();
  for (int p = 0; p < 4; ++p) x[p] = 4 * p < live ? fold_pair<1>(x[2 * p], x[2 * p + 1]) : vzero();
  for (int p = 0; p < 2; ++p) x[p] = 8 * p < live ? fold_pair<2>(x[2 * p], x[2 * p + 1]) : vzero();
  const V r = fold_pair<3>(x[0], x[1]);
  return _mm512_permutexvar_ps(_mm512_setr_epi32(0, 8, 4, 12, 2, 10, 6, 14, 1, 9, 5, 13, 3, 11, 7, 15), r);
}

// the score vector of block t (keys t·KPV + l / H, heads l % H; lanes past the live keys 0) of
// one sample: the (key, head) dot vectors, then the tree
template <int NV, int H>
inline V score_block(const V (&q)[NV], const float* k, int32_t t, int keys) {
  constexpr int VPF = NV / H, C = NV * kW, KPV = kW / H;
  V x[16];
  for (int r = 0; r < KPV; ++r) {
    const float* kr = k + int64_t(t * KPV + r) * C;  // (C)
    for (int h = 0; h < H; ++h) {
      V d = vzero();
      if (r < keys) {
        d = vmul(q[h * VPF], vload(kr + h * VPF * kW));
        for (int u = 1; u < VPF; ++u) d = vfma(q[h * VPF + u], vload(kr + (h * VPF + u) * kW), d);
      }
      x[r * H + h] = d;
    }
  }
  return fold_tree(x, keys * H);
}

// largest score above the key-0 score the softmax may exponentiate (tree_probs)
constexpr float kMaxShift = 30.f;

// One sample's softmax numerators e (n, H), key-major, and Σ_j e_j,h in lanes h mod H.
template <int H>
struct TreeProbs {
  alignas(64) float e[kAttnMaxL * H + kW];  // (n, H)
  V sum;
};

// scores of query qp (C floats) against keys 0..n-1 at k (row stride C), then their exps
// relative to each head's key-0 score or max
template <int NV, int H>
inline void tree_probs(TreeProbs<H>& p, const float* qp, const float* k, int32_t n, float scale) {
  constexpr int KPV = kW / H;
  V q[NV];
  for (int t = 0; t < NV; ++t) q[t] = vmul(vload(qp + t * kW), vset1(scale));
  const int nv = (n + KPV - 1) / KPV;  // score vectors
  V mx = vset1(-INFINITY);
  for (int t = 0; t < nv; ++t) {
    const int keys = n - t * KPV < KPV ? n - t * KPV : KPV;  // live keys of the block
    const V sv = score_block<NV, H>(q, k, t, keys);
    vstore(p.e + t * kW, sv);
    mx = vmax(mx, vselect(mask_n(keys * H), sv, vset1(-INFINITY)));
  }
  // softmax numerators for every head at once (lane l of a block is head l % H)
  // each head's shift is its key-0 score unless a score exceeds that by more than kMaxShift,
  // then its max: the fold's latency leaves the chain (the softmax depends on the shift only by
  // rounding, and e^30 ~ 1e13 keeps the sums and weighted values far from overflow)
  const V m0 = vpermute(vload(p.e), vi_and(vi_iota(), vi_set1(H - 1)));  // (key 0, head l % H)
  mx = many(vgt(vsub(mx, m0), vset1(kMaxShift))) ? vfold_heads_max<H>(mx) : m0;
  V sum = vzero();
  for (int t = 0; t < nv; ++t) {
    const Mask live = mask_n(n - t * KPV < KPV ? (n - t * KPV) * H : kW);
    const V e = vkeep(vexp(vsub(vload(p.e + t * kW), mx)), live);
    vstore(p.e + t * kW, e);
    sum = vadd(sum, e);
  }
  p.sum = vfold_heads_sum<H>(sum);
}

// o_h = Σ_j e_j,h v_j,h / Σ_j e_j,h over keys 0..n-1 at v (row stride C); even and odd keys into
// two accumulator sets
template <int NV, int H>
inline void tree_values(float* o, const TreeProbs<H>& p, const float* v, int32_t n) {
  constexpr int VPF = NV / H, C = NV * kW;
  V acc[2][NV];
  for (int a = 0; a < 2; ++a)
    for (int t = 0; t < NV; ++t) acc[a][t] = vzero();
  auto add_key = [&](V(&ac)[NV], int32_t j) {
    const float* vr = v + int64_t(j) * C;  // (C)
    for (int h = 0; h < H; ++h) {
      const V w = vset1(p.e[j * H + h]);
      for (int u = 0; u < VPF; ++u) ac[h * VPF + u] = vfma(w, vload(vr + (h * VPF + u) * kW), ac[h * VPF + u]);
    }
  };
  int32_t j = 0;
  for (; j + 2 <= n; j += 2) add_key(acc[0], j), add_key(acc[1], j + 1);
  if (j < n) add_key(acc[0], j);
  const V inv = vdiv(vset1(1.f), p.sum);
  for (int h = 0; h < H; ++h) {
    const V ih = H == 1 ? inv : vbroadcast_lane(inv, h);
    for (int u = 0; u < VPF; ++u) {
      const int t = h * VPF + u;
      vstore(o + t * kW, vmul(vadd(acc[0][t], acc[1][t]), ih));
    }
  }
}

// one sample: its probabilities, then its weighted values (kept out of line: inlined into the
// sample loop it ran ~5% slower at B32 H1)
template <int NV, int H>
__attribute__((noinline)) void decode_sample_tree(float* o, const float* q, const float* k, const float* v,
                                                  int32_t n, float scale) {
  TreeProbs<H> p;
  tree_probs<NV, H>(p, q, k, n, scale);
  tree_values<NV, H>(o, p, v, n);
}

template <int NV, int H>
void decode_step_tree(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L,
                      int32_t i, int32_t b0, int32_t b1) {
  constexpr int C = NV * kW;
  const float scale = 1.f / std::sqrt(float(C / H));
  const int64_t cs = int64_t(L) * C;  // sample stride of the caches
  for (int32_t b = b0; b < b1; ++b)
    decode_sample_tree<NV, H>(out_i + int64_t(b) * C, q_i + int64_t(b) * C, k_cache + b * cs, v_cache + b * cs, i + 1,
                              scale);
}

// ---- H = 4, D = 16 with the rows in the head-interleaved column order (attention_decode_step_il) ----
// A row's vector g holds features 4g + f of the four heads at lane 4f + h, so the dot of a query and
// a key row is four FMAs into one vector (lane 4f + h: head h's partial sum over the features
// = f mod 4) and the four heads' dots come out of a block fold; the weighted values take one
// 16-byte broadcast of a key's four head weights per row (acc lane 4f + h: head h's weight).

// lane 4r + h = Σ_f x_r lane 4f + h (the block sums of x_0 .. x_3, a 4 x 4 transpose of blocks)
inline V fold_blocks4(V x0, V x1, V x2, V x3) {
  const V s01 = vadd(_mm512_shuffle_f32x4(x0, x1, 0x44), _mm512_shuffle_f32x4(x0, x1, 0xEE));
  const V s23 = vadd(_mm512_shuffle_f32x4(x2, x3, 0x44), _mm512_shuffle_f32x4(x2, x3, 0xEE));
  return vadd(_mm512_shuffle_f32x4(s01, s23, 0x88), _mm512_shuffle_f32x4(s01, s23, 0xDD));
}

// one sample: scores of q (64) against keys 0..n-1 (rows of 64) four keys a vector (lane 4r + h:
// key 4t + r, head h), their exps relative to each head's key-0 score (its max beyond
// kMaxShift), then the exp-weighted values over the sum, o (64)
__attribute__((noinline)) void decode_sample_il(float* o, const float* qp, const float* k, const float* v,
                                                int32_t n, float scale) {
  alignas(64) float e[kAttnMaxL * 4 + kW];  // (n, 4) exps, key-major
  V q[4];
  for (int g = 0; g < 4; ++g) q[g] = vmul(vload(qp + g * kW), vset1(scale));
  const int nv = (n + 3) / 4;  // score vectors
  V mx = vset1(-INFINITY);
  for (int t = 0; t < nv; ++t) {
    const int keys = n - 4 * t < 4 ? n - 4 * t : 4;
    V x[4];
    for (int r = 0; r < 4; ++r) {
      x[r] = vzero();
      if (r < keys) {
        const float* kr = k + int64_t(4 * t + r) * 64;  // (64)
        x[r] = vmul(q[0], vload(kr));
        for (int g = 1; g < 4; ++g) x[r] = vfma(q[g], vload(kr + g * kW), x[r]);
      }
    }
    const V sv = fold_blocks4(x[0], x[1], x[2], x[3]);
    vstore(e + t * kW, sv);
    mx = vmax(mx, vselect(mask_n(keys * 4), sv, vset1(-INFINITY)));
  }
  const V e0 = vload(e);
  const V m0 = _mm512_shuffle_f32x4(e0, e0, 0);  // (key 0, head l % 4)
  mx = many(vgt(vsub(mx, m0), vset1(kMaxShift))) ? vfold_heads_max<4>(mx) : m0;
  V sum = vzero();
  for (int t = 0; t < nv; ++t) {
    const Mask live = mask_n(n - 4 * t < 4 ? (n - 4 * t) * 4 : kW);
    const V x = vkeep(vexp(vsub(vload(e + t * kW), mx)), live);
    vstore(e + t * kW, x);
    sum = vadd(sum, x);
  }
  V acc[2][4];
  for (int a = 0; a < 2; ++a)
    for (int g = 0; g < 4; ++g) acc[a][g] = vzero();
  auto add_key = [&](V(&ac)[4], int32_t j) {
    const float* vr = v + int64_t(j) * 64;  // (64)
    const V w = _mm512_broadcast_f32x4(_mm_load_ps(e + 4 * j));
    for (int g = 0; g < 4; ++g) ac[g] = vfma(w, vload(vr + g * kW), ac[g]);
  };
  int32_t j = 0;
  for (; j + 2 <= n; j += 2) add_key(acc[0], j), add_key(acc[1], j + 1);
  if (j < n) add_key(acc[0], j);
  const V inv = vdiv(vset1(1.f), vfold_heads_sum<4>(sum));  // lane 4f + h: head h's
  for (int g = 0; g < 4; ++g) vstore(o + g * kW, vmul(vadd(acc[0][g], acc[1][g]), inv));
}

}  // namespace

void attention_decode_step_il_avx512(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                                     int32_t L, int32_t i, int32_t b0, int32_t b1) {
  const float scale = 0.25f;  // 1 / √16
  const int64_t cs = int64_t(L) * 64;  // sample stride of the caches
  for (int32_t b = b0; b < b1; ++b)
    decode_sample_il(out_i + int64_t(b) * 64, q_i + int64_t(b) * 64, k_cache + b * cs, v_cache + b * cs, i + 1, scale);
}

void attention_decode_step_avx512(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                                  int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  // heads of whole vectors, H in 1, 2, 4: the tree form
  const int NV = H * D / kW;
  if (D % kW == 0 && NV <= 4 && NV % H == 0) {
    switch (H * 8 + NV) {
      case 9: return decode_step_tree<1, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 10: return decode_step_tree<2, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 11: return decode_step_tree<3, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 12: return decode_step_tree<4, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 18: return decode_step_tree<2, 2>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 20: return decode_step_tree<4, 2>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      case 36: return decode_step_tree<4, 4>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
      default: break;
    }
  }
  switch ((D + kW - 1) / kW) {
    case 1: return decode_step<1>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    case 2: return decode_step<2>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    case 3: return decode_step<3>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    default: return decode_step<4>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
  }
}

}  // namespace matgat::detail
