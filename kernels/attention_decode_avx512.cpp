// AVX-512 incremental decode step (attention_decode_step, kernels/attention.h) for L <= 64 keys
// and head width D <= 64. Per (sample, head): the i + 1 scores as dot products four keys at a time
// (one vhsum4 per four keys), the softmax over them as up to four vectors, and the weighted sum
// of values as broadcast x vector FMAs over ND = ceil(D / 16) vectors (two accumulator sets).
// Two passes over the cached rows 0..i instead of the reference's online rescaling: the scores
// fit in registers, and no exp is taken per key twice. Several heads of whole-vector width take
// all heads of a sample at once (decode_sample_wide). Rows > i of the caches are never read.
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

// o (D) = softmax_j(scale · q·k_j) weighted sum of v_j over j < n; k, v: row 0 of this head,
// row stride C
template <int ND>
void decode_head(float* o, const float* qh, const float* k, const float* v, int32_t C, int32_t D, int32_t n,
                 float scale) {
  const Mask tail = mask_n(D - (ND - 1) * kW);
  V q[ND];
  for (int t = 0; t < ND; ++t) q[t] = vmul(head_vec<ND>(qh, t, tail), vset1(scale));
  // scores, four keys per horizontal reduction
  alignas(64) float s[kAttnMaxL];  // (n)
  auto key_dot = [&](int32_t j) {
    const float* kr = k + int64_t(j) * C;  // (D)
    V p = vmul(q[0], head_vec<ND>(kr, 0, tail));
    for (int t = 1; t < ND; ++t) p = vfma(q[t], head_vec<ND>(kr, t, tail), p);
    return p;
  };
  int32_t j = 0;
  for (; j + 4 <= n; j += 4) vhsum4(key_dot(j), key_dot(j + 1), key_dot(j + 2), key_dot(j + 3), s + j);
  for (; j < n; ++j) s[j] = vhsum(key_dot(j));
  // softmax over the n scores (up to four vectors)
  const int nv = (n + kW - 1) / kW;
  V sv[kAttnMaxL / kW];
  V mx = vset1(-INFINITY);
  for (int t = 0; t < nv; ++t) {
    const Mask m = mask_n(n - t * kW < kW ? int(n - t * kW) : kW);
    sv[t] = vselect(m, vload_m(s + t * kW, m), vset1(-INFINITY));
    mx = vmax(mx, sv[t]);
  }
  const V vm = vset1(vhmax(mx));
  V sum = vzero();
  for (int t = 0; t < nv; ++t) {
    const V e = vkeep(vexp(vsub(sv[t], vm)), mask_n(n - t * kW < kW ? int(n - t * kW) : kW));
    vstore(s + t * kW, e);
    sum = vadd(sum, e);
  }
  const V inv = vset1(1.f / vhsum(sum));
  // o = Σ_j p_j v_j / Σ_j p_j, keys alternating between two accumulator sets
  V acc[2][ND];
  for (int t = 0; t < ND; ++t) acc[0][t] = vzero(), acc[1][t] = vzero();
  for (j = 0; j < n; ++j) {
    const V pj = vset1(s[j]);
    const float* vr = v + int64_t(j) * C;  // (D)
    for (int t = 0; t < ND; ++t) acc[j & 1][t] = vfma(pj, head_vec<ND>(vr, t, tail), acc[j & 1][t]);
  }
  for (int t = 0; t < ND; ++t) {
    const V r = vmul(vadd(acc[0][t], acc[1][t]), inv);
    if (t + 1 < ND)
      vstore(o + t * kW, r);
    else
      vstore_m(o + t * kW, r, tail);
  }
}

template <int ND>
void decode_step(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L, int32_t H,
                 int32_t D, int32_t i, int32_t b0, int32_t b1) {
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  for (int32_t b = b0; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h) {
      const int64_t base = int64_t(b) * L * C + h * D;
      decode_head<ND>(out_i + int64_t(b) * C + h * D, q_i + int64_t(b) * C + h * D, k_cache + base, v_cache + base, C,
                      D, i + 1, scale);
    }
}

// All H heads of one sample at once when the heads are whole vectors (D = VPF·16, C = NV·16 <=
// 64, H = NV / VPF in {2, 4}): per key one pass over the C-wide row (the heads' products reduced
// together), the scores stored key-major (s[j·H + h]) so that lane l of a score vector is head
// l % H, one softmax over that block (per-head max and sum by lane folds) instead of H small
// ones, and the values as one C-wide pass per key with each head's probability broadcast to its
// vectors (the GAT wide form's layout, kernels/gat_simd_impl.inc).
template <int NV, int VPF>
void decode_sample_wide(float* o, const float* q_i, const float* k, const float* v, int32_t n, float scale) {
  constexpr int H = NV / VPF, C = NV * kW;
  V q[NV];
  for (int t = 0; t < NV; ++t) q[t] = vmul(vload(q_i + t * kW), vset1(scale));
  alignas(64) float s[kAttnMaxL * H + kW];  // (n, H) scores, then probabilities
  for (int32_t j = 0; j < n; ++j) {
    const float* kr = k + int64_t(j) * C;  // (C)
    V hs[4];
    for (int h = 0; h < 4; ++h) hs[h] = vzero();
    for (int t = 0; t < NV; ++t) hs[t / VPF] = vfma(q[t], vload(kr + t * kW), hs[t / VPF]);
    float t4[4];
    vhsum4(hs[0], hs[1], hs[2], hs[3], t4);
    for (int h = 0; h < H; ++h) s[j * H + h] = t4[h];
  }
  // softmax over keys for every head at once
  const int32_t m = n * H;
  V mx = vset1(-INFINITY);
  for (int32_t x = 0; x < m; x += kW) {
    const Mask a = mask_n(m - x < kW ? int(m - x) : kW);
    mx = vmax(mx, vselect(a, vload_m(s + x, a), vset1(-INFINITY)));
  }
  const V vm = vfold_heads_max<H>(mx);
  V sum = vzero();
  for (int32_t x = 0; x < m; x += kW) {
    const Mask a = mask_n(m - x < kW ? int(m - x) : kW);
    const V e = vkeep(vexp(vsub(vload_m(s + x, a), vm)), a);
    vstore(s + x, e);
    sum = vadd(sum, e);
  }
  const V inv = vdiv(vset1(1.f), vfold_heads_sum<H>(sum));
  for (int32_t x = 0; x < m; x += kW) vstore(s + x, vmul(vload(s + x), inv));
  // o = Σ_j p_j,h v_j,h, keys alternating between two accumulator sets
  V acc[2][NV];
  for (int t = 0; t < NV; ++t) acc[0][t] = vzero(), acc[1][t] = vzero();
  for (int32_t j = 0; j < n; ++j) {
    const float* vr = v + int64_t(j) * C;  // (C)
    V al[H];
    for (int h = 0; h < H; ++h) al[h] = vset1(s[j * H + h]);
    for (int t = 0; t < NV; ++t) acc[j & 1][t] = vfma(al[t / VPF], vload(vr + t * kW), acc[j & 1][t]);
  }
  for (int t = 0; t < NV; ++t) vstore(o + t * kW, vadd(acc[0][t], acc[1][t]));
}

template <int NV, int VPF>
void decode_step_wide(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L,
                      int32_t i, int32_t b0, int32_t b1) {
  constexpr int C = NV * kW;
  const float scale = 1.f / std::sqrt(float(VPF * kW));
  for (int32_t b = b0; b < b1; ++b) {
    const int64_t base = int64_t(b) * L * C;
    decode_sample_wide<NV, VPF>(out_i + int64_t(b) * C, q_i + int64_t(b) * C, k_cache + base, v_cache + base, i + 1,
                                scale);
  }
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
