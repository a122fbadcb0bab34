// AVX2+FMA elementary functions for kernel TUs compiled at x86-64-v3 or with AVX2 flags.
// Everything is `static inline` (internal linkage): no symbol is shared between TUs, so there is
// no ODR hazard with the AVX-512 TUs. Never include this from an *_avx512.cpp file.
#pragma once

#include <immintrin.h>

namespace matgat::simd_avx2 {

// exp(x): Cephes expf's range reduction (x = n ln2 + r, ln2 split in two) and degree-6
// polynomial (S. Moshier, Cephes Math Library, expf.c), ~1 ulp over the clamped range.
static inline __m256 exp_ps(__m256 x) {
  x = _mm256_max_ps(_mm256_min_ps(x, _mm256_set1_ps(88.3762626647949f)), _mm256_set1_ps(-87.3365447504f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_set1_ps(1.9875691500e-4f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
  p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.f)));
  // 2^n through the exponent bits
  const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
}

// exp(x) with two FP-pipe operations fewer per vector than exp_ps, for the softmaxes of the
// attention and GAT tiles (Zen 1 ran exp_ps at ~24 cycles per 8 floats, the H = 4 softmax's
// bound): n = round(x·log2 e) by adding 1.5·2^23 + 127 in the FMA (its low mantissa bits are then
// n + 127, shifted into the exponent of 2^n: no vroundps / vcvtps2dq), the Cody-Waite reduction of
// exp_ps, and 1 + r + r²·(c2 + c3 r + c4 r² + c5 r³) with coefficients fitted here by least
// squares of the relative error over |r| <= ln2 / 2 (1.2e-7 in exact arithmetic). Max relative
// error vs double over [-87.3, 88.3] is checked by a test (within 4e-7, ~3 ulp; exp_ps ~1 ulp).
static inline __m256 exp_fast_ps(__m256 x) {
  x = _mm256_max_ps(_mm256_min_ps(x, _mm256_set1_ps(88.3762626647949f)), _mm256_set1_ps(-87.3365447504f));
  const __m256 shift = _mm256_set1_ps(12582912.f + 127.f);  // 1.5·2^23 + 127
  const __m256 t = _mm256_fmadd_ps(x, _mm256_set1_ps(1.44269504088896341f), shift);
  const __m256 n = _mm256_sub_ps(t, shift);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_fmadd_ps(_mm256_set1_ps(8.333837613e-3f), r, _mm256_set1_ps(4.189857841e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.666688621e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.999914169e-1f));
  p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.f)));
  // 2^n: the low bits of t are n + 127
  return _mm256_mul_ps(p, _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_castps_si256(t), 23)));
}

// Φ(x) = ½(1 + erf(x/√2)) and φ(x) = exp(-x²/2)/√(2π) together. erf by Abramowitz & Stegun
// 7.1.26 (|error| <= 1.5e-7): erf(z) = 1 - t(a1 + t(a2 + t(a3 + t(a4 + t a5)))) e^{-z²},
// t = 1/(1 + p z), z >= 0, odd symmetry for z < 0.
static inline void normal_cdf_pdf_ps(__m256 x, __m256* cdf, __m256* pdf) {
  const __m256 z = _mm256_mul_ps(x, _mm256_set1_ps(0.70710678118654752f));
  const __m256 sign = _mm256_and_ps(z, _mm256_set1_ps(-0.f));
  const __m256 az = _mm256_andnot_ps(_mm256_set1_ps(-0.f), z);
  const __m256 t = _mm256_div_ps(_mm256_set1_ps(1.f), _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), az, _mm256_set1_ps(1.f)));
  __m256 poly = _mm256_set1_ps(1.061405429f);
  poly = _mm256_fmadd_ps(poly, t, _mm256_set1_ps(-1.453152027f));
  poly = _mm256_fmadd_ps(poly, t, _mm256_set1_ps(1.421413741f));
  poly = _mm256_fmadd_ps(poly, t, _mm256_set1_ps(-0.284496736f));
  poly = _mm256_fmadd_ps(poly, t, _mm256_set1_ps(0.254829592f));
  poly = _mm256_mul_ps(poly, t);
  const __m256 g = exp_ps(_mm256_mul_ps(_mm256_set1_ps(-1.f), _mm256_mul_ps(az, az)));  // e^{-z²} = e^{-x²/2}
  const __m256 erf_abs = _mm256_fnmadd_ps(poly, g, _mm256_set1_ps(1.f));
  const __m256 erf = _mm256_or_ps(erf_abs, sign);
  *cdf = _mm256_mul_ps(_mm256_set1_ps(0.5f), _mm256_add_ps(_mm256_set1_ps(1.f), erf));
  *pdf = _mm256_mul_ps(g, _mm256_set1_ps(0.39894228040143267794f));
}

}  // namespace matgat::simd_avx2
