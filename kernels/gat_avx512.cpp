// AVX-512 instantiation of the fused GAT kernels (gat_simd_impl.inc). No Eigen, no shared
// inline/template code: everything ISA-compiled here is in an anonymous namespace.
#include <immintrin.h>
#include <math.h>

#include "kernels/gat.h"
#include "kernels/gat_simd.h"

namespace matgat::detail {
namespace {

using V = __m512;
constexpr int kW = 16;
constexpr float kSlope = kGatNegativeSlope;
inline V vzero() { return _mm512_setzero_ps(); }
inline V vset1(float a) { return _mm512_set1_ps(a); }
inline V vload(const float* p) { return _mm512_loadu_ps(p); }
inline void vstore(float* p, V v) { _mm512_storeu_ps(p, v); }
inline V vfma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
inline V vadd(V a, V b) { return _mm512_add_ps(a, b); }
inline V vsub(V a, V b) { return _mm512_sub_ps(a, b); }
inline V vmul(V a, V b) { return _mm512_mul_ps(a, b); }
// exp(x) for float lanes: Cephes expf's range reduction (x = n ln2 + r, ln2 split in two) and
// degree-6 polynomial (Moshier, Cephes Math Library, expf.c), ~1 ulp; inputs here are <= 0.
inline V vexp(V x) {
  // (maskz forms: GCC 12 warns maybe-uninitialized inside the unmasked ones)
  constexpr __mmask16 all = 0xFFFF;
  x = _mm512_maskz_max_ps(all, _mm512_maskz_min_ps(all, x, _mm512_set1_ps(88.3762626647949f)), _mm512_set1_ps(-87.3365447504f));
  const V n = _mm512_maskz_roundscale_ps(all, _mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                         _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  V r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  V p = _mm512_set1_ps(1.9875691500e-4f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
  p = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, _mm512_set1_ps(1.f)));
  return _mm512_maskz_scalef_ps(all, p, n);
}
inline __mmask16 tail_mask(int n) { return static_cast<__mmask16>((1u << n) - 1u); }
inline V vload_n(const float* p, int n) { return _mm512_maskz_loadu_ps(tail_mask(n), p); }
inline void vstore_n(float* p, V v, int n) { _mm512_mask_storeu_ps(p, tail_mask(n), v); }
// (not _mm512_reduce_add_ps: GCC 12 warns maybe-uninitialized inside it)
inline float vhsum(V v) {
  const __m256 h = _mm256_add_ps(_mm512_maskz_extractf32x8_ps(0xFF, v, 0), _mm512_maskz_extractf32x8_ps(0xFF, v, 1));
  const __m128 s = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  const __m128 t = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
}

#include "kernels/gat_simd_impl.inc"

}  // namespace

void gat_aggregate_forward_avx512(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                  const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_rows_avx512(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                        const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                        int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_cols_avx512(float* dwh, float* da_l, float* da_r, const float* dout,
                                        const float* alpha, const float* dpre, const float* ds_l, const float* wh,
                                        const float* a_l, const float* a_r, const CsrTransposeView& gt, int32_t H,
                                        int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_cols(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1);
}

}  // namespace matgat::detail
