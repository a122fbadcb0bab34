// AVX-512 incremental decode step (attention_decode_step, kernels/attention.h) for L <= 64 keys
// and head width D <= 64. Per (sample, head): the i + 1 scores as dot products four keys at a time
// (one vhsum4 per four keys), the softmax over them as up to four vectors, and the weighted sum
// of values as broadcast x vector FMAs over ND = ceil(D / 16) vectors (two accumulator sets).
// Two passes over the cached rows 0..i instead of the reference's online rescaling: the scores
// fit in registers, and no exp is taken per key twice. Several heads of whole-vector width take
// all heads of a sample at once (decode_samples_wide). Both forms decode 2-4 samples (envs) per
// pass, step by step, so that the per-sample dependent chains overlap; a sample's arithmetic does
// not depend on its group (the same result at any [b0, b1) split). Rows > i of the caches are
// never read.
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

// All H heads of S samples at once when the heads are whole vectors (D = VPF·16, C = NV·16 <=
// 64, H = NV / VPF in {2, 4}): per key one pass over the C-wide row (the heads' products reduced
// together), the scores stored key-major (s[j·H + h]) so that lane l of a score vector is head
// l % H, one softmax over that block (per-head max and sum by lane folds) instead of H small
// ones, and the values as one C-wide pass per key with each head's probability broadcast to its
// vectors (the GAT wide form's layout, kernels/gat_simd_impl.inc). As in decode_heads, each step
// is done for every sample of the group before the next, with the same per-sample arithmetic.
template <int NV, int VPF, int S>
void decode_samples_wide(const Group<S>& g, int32_t n, float scale) {
  constexpr int H = NV / VPF, C = NV * kW;
  V q[S][NV];
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < NV; ++t) q[s][t] = vmul(vload(g.q[s] + t * kW), vset1(scale));
  alignas(64) float sc[S][kAttnMaxL * H + kW];  // (S, n, H) scores, then probabilities
  constexpr int KPV = kW / H;                     // keys per score vector
  V sv[S];
  for (int s = 0; s < S; ++s) sv[s] = vzero();
  for (int32_t j = 0; j < n; ++j) {
    for (int s = 0; s < S; ++s) {
      const float* kr = g.k[s] + int64_t(j) * C;  // (C)
      V hs[4];
      for (int h = 0; h < 4; ++h) hs[h] = vzero();
      for (int t = 0; t < NV; ++t) hs[t / VPF] = vfma(q[s][t], vload(kr + t * kW), hs[t / VPF]);
      sv[s] = place_sums<H>(sv[s], hsum4_lanes(hs[0], hs[1], hs[2], hs[3]), j % KPV);
    }
    // a full score vector (or the last one) stored whole
    if (j % KPV == KPV - 1 || j + 1 == n)
      for (int s = 0; s < S; ++s) vstore(sc[s] + (j / KPV) * kW, sv[s]), sv[s] = vzero();
  }
  // softmax over keys for every head at once
  const int32_t m = n * H;
  V mx[S], sum[S], inv[S];
  for (int s = 0; s < S; ++s) mx[s] = vset1(-INFINITY), sum[s] = vzero();
  for (int32_t x = 0; x < m; x += kW) {
    const Mask a = mask_n(m - x < kW ? int(m - x) : kW);
    for (int s = 0; s < S; ++s) mx[s] = vmax(mx[s], vselect(a, vload_m(sc[s] + x, a), vset1(-INFINITY)));
  }
  for (int s = 0; s < S; ++s) mx[s] = vfold_heads_max<H>(mx[s]);
  for (int32_t x = 0; x < m; x += kW) {
    const Mask a = mask_n(m - x < kW ? int(m - x) : kW);
    for (int s = 0; s < S; ++s) {
      const V e = vkeep(vexp(vsub(vload_m(sc[s] + x, a), mx[s])), a);
      vstore(sc[s] + x, e);
      sum[s] = vadd(sum[s], e);
    }
  }
  for (int s = 0; s < S; ++s) inv[s] = vdiv(vset1(1.f), vfold_heads_sum<H>(sum[s]));
  for (int32_t x = 0; x < m; x += kW)
    for (int s = 0; s < S; ++s) vstore(sc[s] + x, vmul(vload(sc[s] + x), inv[s]));
  // o = Σ_j p_j,h v_j,h, even and odd keys into two accumulator sets (unrolled by two, as above)
  V acc0[S][NV], acc1[S][NV];
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < NV; ++t) acc0[s][t] = vzero(), acc1[s][t] = vzero();
  auto add_key = [&](V(&acc)[S][NV], int32_t j) {
    for (int s = 0; s < S; ++s) {
      const float* vr = g.v[s] + int64_t(j) * C;  // (C)
      V al[H];
      for (int h = 0; h < H; ++h) al[h] = vset1(sc[s][j * H + h]);
      for (int t = 0; t < NV; ++t) acc[s][t] = vfma(al[t / VPF], vload(vr + t * kW), acc[s][t]);
    }
  };
  int32_t j = 0;
  for (; j + 2 <= n; j += 2) add_key(acc0, j), add_key(acc1, j + 1);
  if (j < n) add_key(acc0, j);
  for (int s = 0; s < S; ++s)
    for (int t = 0; t < NV; ++t) vstore(g.o[s] + t * kW, vadd(acc0[s][t], acc1[s][t]));
}

template <int NV, int VPF>
void decode_step_wide(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L,
                      int32_t i, int32_t b0, int32_t b1) {
  constexpr int C = NV * kW, S = kGroup<NV>;
  const float scale = 1.f / std::sqrt(float(VPF * kW));
  int32_t b = b0;
  for (; b + S <= b1; b += S)
    decode_samples_wide<NV, VPF, S>(group_at<S>(out_i, q_i, k_cache, v_cache, L, C, b, 0), i + 1, scale);
  for (; b < b1; ++b)
    decode_samples_wide<NV, VPF, 1>(group_at<1>(out_i, q_i, k_cache, v_cache, L, C, b, 0), i + 1, scale);
}

}  // namespace

void attention_decode_step_avx512(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                                  int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  // whole-vector heads, several per sample: all heads at once
  if (H > 1 && D % kW == 0 && H * D <= 4 * kW) {
    if (H * D == 4 * kW && D == kW) return decode_step_wide<4, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
    if (H * D == 4 * kW && D == 2 * kW) return decode_step_wide<4, 2>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
    if (H * D == 2 * kW) return decode_step_wide<2, 1>(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
  }
  switch ((D + kW - 1) / kW) {
    case 1: return decode_step<1>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    case 2: return decode_step<2>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    case 3: return decode_step<3>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
    default: return decode_step<4>(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
  }
}

}  // namespace matgat::detail
