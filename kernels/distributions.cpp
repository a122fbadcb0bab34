// Softmax family and categorical through the AVX-512 / AVX2 kernels (distributions_*.cpp,
// vectorised exp/log over a row's actions with availability lane masks); MATGAT_SIMD=scalar takes
// the references. Gaussian stays the reference loop (per element, GCC vectorises it).
#include "kernels/distributions.h"

#include "core/cpu.h"
#include "kernels/distributions_simd.h"
#include "kernels/ref/distributions_ref.h"

namespace matgat {

void softmax_forward(float* p, const float* z, const uint8_t* mask, int32_t M, int32_t K, int32_t r0, int32_t r1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::softmax_forward_avx512(p, z, mask, K, r0, r1);
    case SimdLevel::Avx2: return detail::softmax_forward_avx2(p, z, mask, K, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::softmax_forward(p, z, mask, M, K, r0, r1);
}
void softmax_backward(float* dz, const float* dp, const float* p, int32_t M, int32_t K, int32_t r0, int32_t r1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::softmax_backward_avx512(dz, dp, p, K, r0, r1);
    case SimdLevel::Avx2: return detail::softmax_backward_avx2(dz, dp, p, K, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::softmax_backward(dz, dp, p, M, K, r0, r1);
}
void log_softmax_forward(float* logp, const float* z, const uint8_t* mask, int32_t M, int32_t K, int32_t r0,
                         int32_t r1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::log_softmax_forward_avx512(logp, z, mask, K, r0, r1);
    case SimdLevel::Avx2: return detail::log_softmax_forward_avx2(logp, z, mask, K, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::log_softmax_forward(logp, z, mask, M, K, r0, r1);
}
void log_softmax_backward(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t M,
                          int32_t K, int32_t r0, int32_t r1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::log_softmax_backward_avx512(dz, dlogp, logp, mask, K, r0, r1);
    case SimdLevel::Avx2: return detail::log_softmax_backward_avx2(dz, dlogp, logp, mask, K, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::log_softmax_backward(dz, dlogp, logp, mask, M, K, r0, r1);
}
void categorical_forward(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                         const int32_t* actions, int32_t M, int32_t K, int32_t r0, int32_t r1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::categorical_forward_avx512(logp_a, entropy, lse, z, mask, actions, K, r0, r1);
    case SimdLevel::Avx2: return detail::categorical_forward_avx2(logp_a, entropy, lse, z, mask, actions, K, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::categorical_forward(logp_a, entropy, lse, z, mask, actions, M, K, r0, r1);
}
void categorical_backward(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                          const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t M, int32_t K,
                          int32_t r0, int32_t r1, Dx dx_mode) {
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::categorical_backward_avx512(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1, dx_mode);
    case SimdLevel::Avx2:
      return detail::categorical_backward_avx2(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1, dx_mode);
    case SimdLevel::Scalar: break;
  }
  ref::categorical_backward(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, M, K, r0, r1, dx_mode);
}
void gaussian_forward(float* logp, float* entropy, const float* action, const float* mean, const float* std,
                      int32_t M, int32_t D, int32_t r0, int32_t r1) {
  ref::gaussian_forward(logp, entropy, action, mean, std, M, D, r0, r1);
}
void gaussian_backward(float* dmean, float* dstd, const float* dlogp, const float* dentropy, const float* action,
                       const float* mean, const float* std, int32_t M, int32_t D, int32_t r0, int32_t r1) {
  ref::gaussian_backward(dmean, dstd, dlogp, dentropy, action, mean, std, M, D, r0, r1);
}

}  // namespace matgat
