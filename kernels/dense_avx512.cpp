// AVX-512 instantiation of the SIMD dense kernels (dense_simd_impl.inc): layernorm and GELU.
// No Eigen; everything ISA-compiled here is in an anonymous namespace.
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

#include "kernels/dense.h"
#include "kernels/dense_simd.h"

namespace matgat::detail {
namespace {

constexpr float kEps = kLayerNormEps;
#include "kernels/vec_avx512.inc"
inline V vsqrt(V a) { return _mm512_sqrt_ps(a); }  // dense_simd_impl.inc's one extra
#include "kernels/dense_simd_impl.inc"

}  // namespace

void layernorm_forward_avx512(float* y, float* mean, float* rstd, const float* x, const float* gamma,
                            const float* beta, int32_t C, int32_t r0, int32_t r1) {
  layernorm_forward_impl(y, mean, rstd, x, gamma, beta, C, r0, r1);
}
void layernorm_backward_avx512(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                             int32_t r1, bool set_dx) {
  layernorm_backward_impl(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r0, r1, set_dx);
}
void gelu_forward_avx512(float* y, const float* x, int64_t i0, int64_t i1) { gelu_forward_impl(y, x, i0, i1); }
void gelu_backward_avx512(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1) {
  gelu_backward_impl(dx, dy, x, i0, i1);
}
void gelu_forward_train_avx512(float* y, float* x_slope, int64_t i0, int64_t i1) {
  gelu_forward_train_impl(y, x_slope, i0, i1);
}
void gelu_backward_slope_avx512(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1, bool set_dx) {
  gelu_backward_slope_impl(dx, dy, slope, i0, i1, set_dx);
}

}  // namespace matgat::detail
