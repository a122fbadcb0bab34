// AVX-512 vector vocabulary for the kernel templates (gat_simd_impl.inc, dense_simd_impl.inc).
// Include inside an anonymous namespace of an *_avx512.cpp file only: every function here then
// has internal linkage, so no ISA-specific inline code is shared between TUs (ODR, HELPER_RULES).
// Needs <immintrin.h>.

using V = __m512;
using Mask = __mmask16;
constexpr int kW = 16;
constexpr Mask kAllLanes = 0xFFFF;
inline V vzero() { return _mm512_setzero_ps(); }
inline V vset1(float a) { return _mm512_set1_ps(a); }
inline V vload(const float* p) { return _mm512_loadu_ps(p); }
inline void vstore(float* p, V v) { _mm512_storeu_ps(p, v); }
inline V vfma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
inline V vfnma(V a, V b, V c) { return _mm512_fnmadd_ps(a, b, c); }  // c - a·b
inline V vadd(V a, V b) { return _mm512_add_ps(a, b); }
inline V vsub(V a, V b) { return _mm512_sub_ps(a, b); }
inline V vmul(V a, V b) { return _mm512_mul_ps(a, b); }
inline V vdiv(V a, V b) { return _mm512_div_ps(a, b); }
inline V vmax(V a, V b) { return _mm512_maskz_max_ps(kAllLanes, a, b); }
inline V vmin(V a, V b) { return _mm512_maskz_min_ps(kAllLanes, a, b); }
inline V vabs(V a) { return _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(a), _mm512_set1_epi32(0x7FFFFFFF))); }
// sign bit of s onto |a|
inline V vcopysign(V a, V s) {
  const __m512i sign = _mm512_and_si512(_mm512_castps_si512(s), _mm512_set1_epi32(int(0x80000000u)));
  return _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(vabs(a)), sign));
}
// exp(x), the kernels' exp (session 12; it replaced a Cephes expf form: 7 FMA-pipe operations
// against its 12, rounding and scalef included, 1.23x the throughput on Zen 5):
// x = (k/16)·ln2 + r, |r| <= ln2/32, exp(x) = 2^(k>>4) · 2^((k&15)/16) · e^r. k = round(16x/ln2)
// comes from adding 1.5·2^23 in the FMA (k is then the low mantissa bits), 2^(j/16) from a
// 16-entry table by one permute (its index is the low 4 bits), e^r by the degree-3 Taylor
// polynomial (truncation <= (ln2/32)^4/24 = 9.2e-9), and 2^(k>>4) by adding k>>4 to the exponent
// bits. The lower clamp is -87 (Cephes': -87.34) so that the exponent add never reaches the
// subnormals: exp(x) for x < -87 is exp(-87) = 1.6e-38, which no sum of these kernels can see.
// Relative error vs double <= 2e-7 over the range (Distributions.LutExpIsAccurate checks it).
// Upper = false drops the upper clamp, for callers whose lanes that count hold x <= 88.37 (the
// softmax family's x - max <= 0): other lanes may then come out as junk, so they must be outside
// keep or thrown away after. Lanes outside keep are 0 (the zero-masking is the last add's).
// Lower = false drops the lower clamp as well, for callers whose keep lanes all hold x > -87.
template <bool Upper = true, bool Lower = true>
inline V vexp_lut(V x, Mask keep = kAllLanes) {
  if constexpr (Upper) x = _mm512_maskz_min_ps(kAllLanes, x, _mm512_set1_ps(88.3762626647949f));
  if constexpr (Lower) x = _mm512_maskz_max_ps(kAllLanes, x, _mm512_set1_ps(-87.f));
  const V shift = _mm512_set1_ps(12582912.f);  // 1.5·2^23
  const V t = _mm512_fmadd_ps(x, _mm512_set1_ps(23.0831206542234f), shift);  // 16 / ln2
  const V k = _mm512_sub_ps(t, shift);
  // ln2/16 split in two (the high part has 12 significant bits: k·hi is exact for |k| < 2^11)
  V r = _mm512_fnmadd_ps(k, _mm512_set1_ps(0x1.62ep-5f), x);
  r = _mm512_fnmadd_ps(k, _mm512_set1_ps(0x1.0bfbe8p-19f), r);
  V p = _mm512_fmadd_ps(_mm512_set1_ps(1.f / 6.f), r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  // 2^(j/16), j = 0..15, rounded to float
  const V tab = _mm512_setr_ps(0x1p+0f, 0x1.0b5586p+0f, 0x1.172b84p+0f, 0x1.2387a6p+0f, 0x1.306fep+0f, 0x1.3dea64p+0f,
                               0x1.4bfdaep+0f, 0x1.5ab07ep+0f, 0x1.6a09e6p+0f, 0x1.7a1148p+0f, 0x1.8ace54p+0f,
                               0x1.9c4918p+0f, 0x1.ae89fap+0f, 0x1.c199bep+0f, 0x1.d5818ep+0f, 0x1.ea4afap+0f);
  const __m512i ti = _mm512_castps_si512(t);
  const V y = _mm512_mul_ps(p, _mm512_permutexvar_ps(ti, tab));
  const __m512i e = _mm512_slli_epi32(_mm512_srai_epi32(ti, 4), 23);  // (k >> 4) in the exponent field
  return _mm512_castsi512_ps(_mm512_maskz_add_epi32(keep, _mm512_castps_si512(y), e));
}
inline V vexp(V x) { return vexp_lut(x); }
// lanes [0, n) of a vector, n in [0, kW]
inline Mask mask_n(int n) { return static_cast<Mask>((1u << n) - 1u); }
inline V vload_m(const float* p, Mask m) { return _mm512_maskz_loadu_ps(m, p); }
inline void vstore_m(float* p, V v, Mask m) { _mm512_mask_storeu_ps(p, m, v); }
inline V vkeep(V v, Mask m) { return _mm512_maskz_mov_ps(m, v); }  // lanes outside m zeroed
inline V vload_n(const float* p, int n) { return vload_m(p, mask_n(n)); }
inline void vstore_n(float* p, V v, int n) { vstore_m(p, v, mask_n(n)); }
// (not _mm512_reduce_add_ps: GCC 12 warns maybe-uninitialized inside it)
inline float vhsum(V v) {
  const __m256 h = _mm256_add_ps(_mm512_maskz_extractf32x8_ps(0xFF, v, 0), _mm512_maskz_extractf32x8_ps(0xFF, v, 1));
  const __m128 s = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  const __m128 t = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
}
// the horizontal sums of four vectors at once: out[k] = Σ lanes of v_k
inline void vhsum4(V a, V b, V c, V d, float* out) {
  // 512 -> 256: add the halves of a|b and c|d pairwise in 128-bit blocks
  const V ab = _mm512_add_ps(_mm512_shuffle_f32x4(a, b, 0x44), _mm512_shuffle_f32x4(a, b, 0xEE));
  const V cd = _mm512_add_ps(_mm512_shuffle_f32x4(c, d, 0x44), _mm512_shuffle_f32x4(c, d, 0xEE));
  // blocks: a, b, c, d partial sums of 4 lanes each
  const V s = _mm512_add_ps(_mm512_shuffle_f32x4(ab, cd, 0x88), _mm512_shuffle_f32x4(ab, cd, 0xDD));
  // within each 128-bit block: 4 -> 1
  V t = _mm512_add_ps(s, _mm512_permute_ps(s, 0x4E));
  t = _mm512_add_ps(t, _mm512_permute_ps(t, 0xB1));
  const __m512i idx = _mm512_setr_epi32(0, 4, 8, 12, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
  _mm_storeu_ps(out, _mm512_castps512_ps128(_mm512_permutexvar_ps(idx, t)));
}
inline float fsqrt(float x) { return _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(x))); }
// ---- masks, selects, log (distributions) ----
inline Mask mand(Mask a, Mask b) { return static_cast<Mask>(a & b); }
inline bool many(Mask a) { return a != 0; }
inline Mask vgt(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_GT_OQ); }
inline V vselect(Mask m, V a, V b) { return _mm512_mask_blend_ps(m, b, a); }  // a where m, else b
inline float vhmax(V v) {
  const __m256 h = _mm256_max_ps(_mm512_maskz_extractf32x8_ps(0xFF, v, 0), _mm512_maskz_extractf32x8_ps(0xFF, v, 1));
  const __m128 s = _mm_max_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  const __m128 t = _mm_max_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_max_ss(t, _mm_shuffle_ps(t, t, 1)));
}
// the horizontal maxima of four vectors at once, in lanes 0..3 of the result (the same reduction
// tree for each of the four, as vhsum4)
inline V vhmax4_v(V a, V b, V c, V d) {
  const V ab = _mm512_maskz_max_ps(kAllLanes, _mm512_shuffle_f32x4(a, b, 0x44), _mm512_shuffle_f32x4(a, b, 0xEE));
  const V cd = _mm512_maskz_max_ps(kAllLanes, _mm512_shuffle_f32x4(c, d, 0x44), _mm512_shuffle_f32x4(c, d, 0xEE));
  const V s = _mm512_maskz_max_ps(kAllLanes, _mm512_shuffle_f32x4(ab, cd, 0x88), _mm512_shuffle_f32x4(ab, cd, 0xDD));
  V t = _mm512_maskz_max_ps(kAllLanes, s, _mm512_permute_ps(s, 0x4E));
  t = _mm512_maskz_max_ps(kAllLanes, t, _mm512_permute_ps(t, 0xB1));
  return _mm512_permutexvar_ps(_mm512_setr_epi32(0, 4, 8, 12, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), t);
}
// vhsum4's sums in lanes 0..3 of the result (no round trip through memory)
inline V vhsum4_v(V a, V b, V c, V d) {
  const V ab = _mm512_add_ps(_mm512_shuffle_f32x4(a, b, 0x44), _mm512_shuffle_f32x4(a, b, 0xEE));
  const V cd = _mm512_add_ps(_mm512_shuffle_f32x4(c, d, 0x44), _mm512_shuffle_f32x4(c, d, 0xEE));
  const V s = _mm512_add_ps(_mm512_shuffle_f32x4(ab, cd, 0x88), _mm512_shuffle_f32x4(ab, cd, 0xDD));
  V t = _mm512_add_ps(s, _mm512_permute_ps(s, 0x4E));
  t = _mm512_add_ps(t, _mm512_permute_ps(t, 0xB1));
  return _mm512_permutexvar_ps(_mm512_setr_epi32(0, 4, 8, 12, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), t);
}
// lane s of v in every lane; lane s of v as a float
inline V vbroadcast_lane(V v, int s) { return _mm512_permutexvar_ps(_mm512_set1_epi32(s), v); }
inline float vlane(V v, int s) { return _mm512_cvtss_f32(vbroadcast_lane(v, s)); }
inline int mask_bits(Mask m) { return int(m); }
// lane j alone (none when j is outside [0, kW))
inline Mask lane_eq(int j) {
  return _mm512_cmpeq_epi32_mask(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15), _mm512_set1_epi32(j));
}
// lanes k < n whose byte p[k] is non-zero (a uint8 availability mask); bytes >= n are not read
inline Mask mask_bytes(const uint8_t* p, int n) {
  return _mm_mask_cmpneq_epi8_mask(mask_n(n), _mm_maskz_loadu_epi8(mask_n(n), p), _mm_setzero_si128());
}
// log(x) for x > 0: Cephes logf (Moshier, Cephes Math Library, logf.c): x = m·2^e with m in
// [√½, √2), degree-8 polynomial in m - 1, ln2 split in two; ~1 ulp.
inline V vlog(V x) {
  V m = _mm512_getmant_ps(x, _MM_MANT_NORM_p5_1, _MM_MANT_SIGN_zero);  // [0.5, 1)
  V e = _mm512_add_ps(_mm512_getexp_ps(x), _mm512_set1_ps(1.f));
  const Mask small = _mm512_cmp_ps_mask(m, _mm512_set1_ps(0.707106781186547524f), _CMP_LT_OQ);
  e = _mm512_mask_sub_ps(e, small, e, _mm512_set1_ps(1.f));
  m = _mm512_mask_add_ps(m, small, m, m);
  m = _mm512_sub_ps(m, _mm512_set1_ps(1.f));
#include "kernels/vlog_poly.inc"
}
// ---- kW x kW transpose ----
// r[l] lane k -> r[k] lane l (16 x 16 floats): 32-bit interleave, 64-bit shuffle, then two
// 128-bit block shuffles
inline void vtranspose(V* r) {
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
// ---- quads: kW/4 rows' 4-float pieces in one vector (the categorical's last column piece) ----
// lanes [4b, 4b + 4) = p[b·stride + c], c < 4, b < 4 (p, stride in floats)
inline V vload_quads(const float* p, int64_t stride) {
  V x = _mm512_castps128_ps512(_mm_loadu_ps(p));
  x = _mm512_insertf32x4(x, _mm_loadu_ps(p + stride), 1);
  x = _mm512_insertf32x4(x, _mm_loadu_ps(p + 2 * stride), 2);
  return _mm512_insertf32x4(x, _mm_loadu_ps(p + 3 * stride), 3);
}
// bit 4b + c = (p[b·stride + c] != 0), the mask bytes in vload_quads' lanes
inline Mask mask_quads(const uint8_t* p, int64_t stride) {
  int32_t d[4];
  for (int b = 0; b < 4; ++b) __builtin_memcpy(d + b, p + b * stride, 4);
  const __m128i x = _mm_setr_epi32(d[0], d[1], d[2], d[3]);
  return _mm_cmpneq_epi8_mask(x, _mm_setzero_si128());
}
// a 4 x 4 transpose inside every 4-lane quad: q[c] lane 4b + g -> q[g] lane 4b + c
inline void vtranspose_quads(V* q) {
  const V t0 = _mm512_unpacklo_ps(q[0], q[1]), t1 = _mm512_unpackhi_ps(q[0], q[1]);
  const V t2 = _mm512_unpacklo_ps(q[2], q[3]), t3 = _mm512_unpackhi_ps(q[2], q[3]);
  q[0] = _mm512_shuffle_ps(t0, t2, 0x44);
  q[1] = _mm512_shuffle_ps(t0, t2, 0xEE);
  q[2] = _mm512_shuffle_ps(t1, t3, 0x44);
  q[3] = _mm512_shuffle_ps(t1, t3, 0xEE);
}
// ---- int lanes, gathers, per-head folds (GAT's (edges x heads) blocks) ----
using VI = __m512i;
inline VI vi_iota() { return _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15); }
inline VI vi_set1(int a) { return _mm512_set1_epi32(a); }
inline VI vi_load_n(const int32_t* p, int n) { return _mm512_maskz_loadu_epi32(mask_n(n), p); }
inline VI vi_add(VI a, VI b) { return _mm512_add_epi32(a, b); }
inline VI vi_and(VI a, VI b) { return _mm512_and_si512(a, b); }
inline VI vi_shl(VI a, int k) { return _mm512_sllv_epi32(a, _mm512_set1_epi32(k)); }
inline VI vi_shr(VI a, int k) { return _mm512_srlv_epi32(a, _mm512_set1_epi32(k)); }
inline VI vi_permute(VI v, VI idx) { return _mm512_permutexvar_epi32(idx, v); }  // lane l = v[idx[l]]
inline V vpermute(V v, VI idx) { return _mm512_permutexvar_ps(idx, v); }          // lane l = v[idx[l]]
// base[idx[l]] on lanes of m, 0 elsewhere (nothing outside m is read)
inline V vgather_m(const float* base, VI idx, Mask m) { return _mm512_mask_i32gather_ps(vzero(), m, idx, base, 4); }
// every lane l = the sum (max) over the lanes l' with l' % H == l % H (H in 1, 2, 4, 8, 16): the
// per-head totals of a block whose lane l belongs to head l % H; each lane of a class gets the
// same value (pairwise folds are commutative)
template <int H>
inline V vfold_heads_sum(V v) {
  if constexpr (H <= 8) v = _mm512_add_ps(v, _mm512_shuffle_f32x4(v, v, 0x4E));
  if constexpr (H <= 4) v = _mm512_add_ps(v, _mm512_shuffle_f32x4(v, v, 0xB1));
  if constexpr (H <= 2) v = _mm512_add_ps(v, _mm512_permute_ps(v, 0x4E));
  if constexpr (H <= 1) v = _mm512_add_ps(v, _mm512_permute_ps(v, 0xB1));
  return v;
}
template <int H>
inline V vfold_heads_max(V v) {
  if constexpr (H <= 8) v = vmax(v, _mm512_shuffle_f32x4(v, v, 0x4E));
  if constexpr (H <= 4) v = vmax(v, _mm512_shuffle_f32x4(v, v, 0xB1));
  if constexpr (H <= 2) v = vmax(v, _mm512_permute_ps(v, 0x4E));
  if constexpr (H <= 1) v = vmax(v, _mm512_permute_ps(v, 0xB1));
  return v;
}
