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
