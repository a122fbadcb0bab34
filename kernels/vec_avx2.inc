// AVX2+FMA vector vocabulary for the kernel templates (gat_simd_impl.inc, dense_simd_impl.inc).
// Include inside an anonymous namespace of an AVX2 TU (internal linkage, see vec_avx512.inc).
// Needs <immintrin.h> and kernels/simd_math_avx2.h.

using V = __m256;
using Mask = __m256i;
constexpr int kW = 8;
alignas(32) constexpr int32_t kTailBits[16] = {-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0};
inline V vzero() { return _mm256_setzero_ps(); }
inline V vset1(float a) { return _mm256_set1_ps(a); }
inline V vload(const float* p) { return _mm256_loadu_ps(p); }
inline void vstore(float* p, V v) { _mm256_storeu_ps(p, v); }
inline V vfma(V a, V b, V c) { return _mm256_fmadd_ps(a, b, c); }
inline V vfnma(V a, V b, V c) { return _mm256_fnmadd_ps(a, b, c); }  // c - a·b
inline V vadd(V a, V b) { return _mm256_add_ps(a, b); }
inline V vsub(V a, V b) { return _mm256_sub_ps(a, b); }
inline V vmul(V a, V b) { return _mm256_mul_ps(a, b); }
inline V vdiv(V a, V b) { return _mm256_div_ps(a, b); }
inline V vmax(V a, V b) { return _mm256_max_ps(a, b); }
inline V vmin(V a, V b) { return _mm256_min_ps(a, b); }
inline V vabs(V a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.f), a); }
inline V vcopysign(V a, V s) { return _mm256_or_ps(vabs(a), _mm256_and_ps(s, _mm256_set1_ps(-0.f))); }
inline V vexp(V x) { return simd_avx2::exp_ps(x); }
inline V vexp_fast(V x) { return simd_avx2::exp_fast_ps(x); }  // ~3 ulp, two FMAs and the round / convert fewer
// lanes [0, n) of a vector, n in [0, kW]
inline Mask mask_n(int n) { return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(kTailBits + 8 - n)); }
inline V vload_m(const float* p, Mask m) { return _mm256_maskload_ps(p, m); }
inline void vstore_m(float* p, V v, Mask m) { _mm256_maskstore_ps(p, m, v); }
inline V vkeep(V v, Mask m) { return _mm256_and_ps(v, _mm256_castsi256_ps(m)); }  // lanes outside m zeroed
inline V vload_n(const float* p, int n) { return vload_m(p, mask_n(n)); }
inline void vstore_n(float* p, V v, int n) { vstore_m(p, v, mask_n(n)); }
inline float vhsum(V v) {
  const __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  const __m128 t = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
}
// the horizontal sums of four vectors at once: out[k] = Σ lanes of v_k
inline void vhsum4(V a, V b, V c, V d, float* out) {
  const V t = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));  // per 128-bit half: a b c d
  _mm_storeu_ps(out, _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps(t, 1)));
}
inline float fsqrt(float x) { return _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(x))); }
// ---- masks, selects, log (distributions) ----
inline Mask mand(Mask a, Mask b) { return _mm256_and_si256(a, b); }
inline bool many(Mask a) { return !_mm256_testz_si256(a, a); }
inline Mask vgt(V a, V b) { return _mm256_castps_si256(_mm256_cmp_ps(a, b, _CMP_GT_OQ)); }
inline V vselect(Mask m, V a, V b) { return _mm256_blendv_ps(b, a, _mm256_castsi256_ps(m)); }  // a where m, else b
inline float vhmax(V v) {
  const __m128 s = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  const __m128 t = _mm_max_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_max_ss(t, _mm_shuffle_ps(t, t, 1)));
}
// the horizontal maxima of four vectors at once, in lanes 0..3 of the result (the same reduction
// tree for each of the four)
inline V vhmax4_v(V a, V b, V c, V d) {
  // per 128-bit half: [max(a0,a1), max(a2,a3), max(b0,b1), max(b2,b3)], then of the pairs
  const V ab = _mm256_max_ps(_mm256_shuffle_ps(a, b, 0x88), _mm256_shuffle_ps(a, b, 0xDD));
  const V cd = _mm256_max_ps(_mm256_shuffle_ps(c, d, 0x88), _mm256_shuffle_ps(c, d, 0xDD));
  const V t = _mm256_max_ps(_mm256_shuffle_ps(ab, cd, 0x88), _mm256_shuffle_ps(ab, cd, 0xDD));  // a b c d per half
  return _mm256_zextps128_ps256(_mm_max_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps(t, 1)));
}
// vhsum4's sums in lanes 0..3 of the result (no round trip through memory)
inline V vhsum4_v(V a, V b, V c, V d) {
  const V t = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));  // per 128-bit half: a b c d
  return _mm256_zextps128_ps256(_mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps(t, 1)));
}
// lane s of v in every lane; lane s of v as a float
inline V vbroadcast_lane(V v, int s) { return _mm256_permutevar8x32_ps(v, _mm256_set1_epi32(s)); }
inline float vlane(V v, int s) { return _mm256_cvtss_f32(vbroadcast_lane(v, s)); }
inline int mask_bits(Mask m) { return _mm256_movemask_ps(_mm256_castsi256_ps(m)); }
// lane j alone (none when j is outside [0, kW))
inline Mask lane_eq(int j) {
  return _mm256_cmpeq_epi32(_mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), _mm256_set1_epi32(j));
}
// lanes k < n whose byte p[k] is non-zero (a uint8 availability mask); bytes >= n are not read
inline Mask mask_bytes(const uint8_t* p, int n) {
  uint64_t bytes = 0;
  if (n == 8)
    __builtin_memcpy(&bytes, p, 8);  // one load (a memcpy of a variable size is a library call)
  else
    for (int k = 0; k < n; ++k) bytes |= uint64_t(p[k]) << (8 * k);
  const __m256i wide = _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(int64_t(bytes)));
  return _mm256_andnot_si256(_mm256_cmpeq_epi32(wide, _mm256_setzero_si256()), mask_n(n));
}
// log(x) for x > 0: Cephes logf (Moshier, Cephes Math Library, logf.c): x = m·2^e with m in
// [√½, √2), degree-8 polynomial in m - 1, ln2 split in two; ~1 ulp.
inline V vlog(V x) {
  const __m256i xi = _mm256_castps_si256(x);
  V e = _mm256_cvtepi32_ps(_mm256_sub_epi32(_mm256_srli_epi32(xi, 23), _mm256_set1_epi32(126)));
  V m = _mm256_castsi256_ps(
      _mm256_or_si256(_mm256_and_si256(xi, _mm256_set1_epi32(0x007FFFFF)), _mm256_set1_epi32(0x3F000000)));  // [0.5, 1)
  const V small = _mm256_cmp_ps(m, _mm256_set1_ps(0.707106781186547524f), _CMP_LT_OQ);
  e = _mm256_sub_ps(e, _mm256_and_ps(small, _mm256_set1_ps(1.f)));
  m = _mm256_add_ps(m, _mm256_and_ps(small, m));
  m = _mm256_sub_ps(m, _mm256_set1_ps(1.f));
#include "kernels/vlog_poly.inc"
}
// ---- int lanes, gathers, per-head folds (GAT's (edges x heads) blocks) ----
using VI = __m256i;
inline VI vi_iota() { return _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7); }
inline VI vi_set1(int a) { return _mm256_set1_epi32(a); }
inline VI vi_load_n(const int32_t* p, int n) { return _mm256_maskload_epi32(reinterpret_cast<const int*>(p), mask_n(n)); }
inline VI vi_add(VI a, VI b) { return _mm256_add_epi32(a, b); }
inline VI vi_and(VI a, VI b) { return _mm256_and_si256(a, b); }
inline VI vi_shl(VI a, int k) { return _mm256_sllv_epi32(a, _mm256_set1_epi32(k)); }
inline VI vi_shr(VI a, int k) { return _mm256_srlv_epi32(a, _mm256_set1_epi32(k)); }
inline VI vi_permute(VI v, VI idx) { return _mm256_permutevar8x32_epi32(v, idx); }  // lane l = v[idx[l]]
inline V vpermute(V v, VI idx) { return _mm256_permutevar8x32_ps(v, idx); }         // lane l = v[idx[l]]
// base[idx[l]] on lanes of m, 0 elsewhere (nothing outside m is read)
inline V vgather_m(const float* base, VI idx, Mask m) {
  return _mm256_mask_i32gather_ps(vzero(), base, idx, _mm256_castsi256_ps(m), 4);
}
// every lane l = the sum (max) over the lanes l' with l' % H == l % H (H in 1, 2, 4, 8); each lane
// of a class gets the same value
template <int H>
inline V vfold_heads_sum(V v) {
  if constexpr (H <= 4) v = _mm256_add_ps(v, _mm256_permute2f128_ps(v, v, 1));
  if constexpr (H <= 2) v = _mm256_add_ps(v, _mm256_permute_ps(v, 0x4E));
  if constexpr (H <= 1) v = _mm256_add_ps(v, _mm256_permute_ps(v, 0xB1));
  return v;
}
template <int H>
inline V vfold_heads_max(V v) {
  if constexpr (H <= 4) v = _mm256_max_ps(v, _mm256_permute2f128_ps(v, v, 1));
  if constexpr (H <= 2) v = _mm256_max_ps(v, _mm256_permute_ps(v, 0x4E));
  if constexpr (H <= 1) v = _mm256_max_ps(v, _mm256_permute_ps(v, 0xB1));
  return v;
}
// ---- 8 x 8 transpose (attention tiles, the linear backward's Wᵀ) ----
// r[l] lane k -> r[k] lane l (8 x 8 floats): 32-bit interleave, 64-bit shuffle, 128-bit swap
inline void vtranspose8(V* r) {
  V t[kW], u[kW];
  for (int k = 0; k < kW; k += 2) {
    t[k] = _mm256_unpacklo_ps(r[k], r[k + 1]);
    t[k + 1] = _mm256_unpackhi_ps(r[k], r[k + 1]);
  }
  // u[4g + c] = column c (low half) and column c + 4 (high half) of rows 4g .. 4g + 3
  for (int g = 0; g < 2; ++g) {
    const V* tg = t + 4 * g;
    u[4 * g + 0] = _mm256_shuffle_ps(tg[0], tg[2], 0x44);
    u[4 * g + 1] = _mm256_shuffle_ps(tg[0], tg[2], 0xEE);
    u[4 * g + 2] = _mm256_shuffle_ps(tg[1], tg[3], 0x44);
    u[4 * g + 3] = _mm256_shuffle_ps(tg[1], tg[3], 0xEE);
  }
  for (int c = 0; c < 4; ++c) {
    r[c] = _mm256_permute2f128_ps(u[c], u[4 + c], 0x20);
    r[c + 4] = _mm256_permute2f128_ps(u[c], u[4 + c], 0x31);
  }
}
// the vocabulary's name for it (kW x kW)
inline void vtranspose(V* r) { vtranspose8(r); }
// ---- quads: kW/4 rows' 4-float pieces in one vector (the categorical's last column piece) ----
// lanes [4b, 4b + 4) = p[b·stride + c], c < 4, b < 2 (p, stride in floats)
inline V vload_quads(const float* p, int64_t stride) {
  return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p)), _mm_loadu_ps(p + stride), 1);
}
// lane 4b + c = (p[b·stride + c] != 0), the mask bytes in vload_quads' lanes
inline Mask mask_quads(const uint8_t* p, int64_t stride) {
  int32_t d[2];
  for (int b = 0; b < 2; ++b) __builtin_memcpy(d + b, p + b * stride, 4);
  const __m256i wide = _mm256_cvtepu8_epi32(_mm_setr_epi32(d[0], d[1], 0, 0));
  return _mm256_xor_si256(_mm256_cmpeq_epi32(wide, _mm256_setzero_si256()), _mm256_set1_epi32(-1));
}
// a 4 x 4 transpose inside every 4-lane quad: q[c] lane 4b + g -> q[g] lane 4b + c
inline void vtranspose_quads(V* q) {
  const V t0 = _mm256_unpacklo_ps(q[0], q[1]), t1 = _mm256_unpackhi_ps(q[0], q[1]);
  const V t2 = _mm256_unpacklo_ps(q[2], q[3]), t3 = _mm256_unpackhi_ps(q[2], q[3]);
  q[0] = _mm256_shuffle_ps(t0, t2, 0x44);
  q[1] = _mm256_shuffle_ps(t0, t2, 0xEE);
  q[2] = _mm256_shuffle_ps(t1, t3, 0x44);
  q[3] = _mm256_shuffle_ps(t1, t3, 0xEE);
}
