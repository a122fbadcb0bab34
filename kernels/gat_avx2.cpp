// AVX2 + FMA instantiation of the fused GAT kernels (gat_simd_impl.inc).
#include <immintrin.h>
#include <math.h>

#include "kernels/gat.h"
#include "kernels/gat_simd.h"
#include "kernels/simd_math_avx2.h"

namespace matgat::detail {
namespace {

using V = __m256;
constexpr int kW = 8;
constexpr float kSlope = kGatNegativeSlope;
alignas(32) constexpr int32_t kTailBits[16] = {-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0};
inline V vzero() { return _mm256_setzero_ps(); }
inline V vset1(float a) { return _mm256_set1_ps(a); }
inline V vload(const float* p) { return _mm256_loadu_ps(p); }
inline void vstore(float* p, V v) { _mm256_storeu_ps(p, v); }
inline V vfma(V a, V b, V c) { return _mm256_fmadd_ps(a, b, c); }
inline V vadd(V a, V b) { return _mm256_add_ps(a, b); }
inline V vsub(V a, V b) { return _mm256_sub_ps(a, b); }
inline V vmul(V a, V b) { return _mm256_mul_ps(a, b); }
inline V vexp(V x) { return simd_avx2::exp_ps(x); }
inline __m256i tail_mask(int n) { return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(kTailBits + 8 - n)); }
inline V vload_n(const float* p, int n) { return _mm256_maskload_ps(p, tail_mask(n)); }
inline void vstore_n(float* p, V v, int n) { _mm256_maskstore_ps(p, tail_mask(n), v); }
inline float vhsum(V v) {
  const __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  const __m128 t = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
}

#include "kernels/gat_simd_impl.inc"

}  // namespace

void gat_aggregate_forward_avx2(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_rows_avx2(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                      const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                      int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_cols_avx2(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                      const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                      const float* a_r, const CsrTransposeView& gt, int32_t H, int32_t F,
                                      bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_cols(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1);
}

}  // namespace matgat::detail
