// AVX2 + FMA instantiation of the SIMD softmax family and categorical kernels
// (distributions_simd_impl.inc). No Eigen; everything ISA-compiled here is in an anonymous namespace.
#include <immintrin.h>
#include <math.h>

#include <cfloat>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "kernels/distributions.h"
#include "kernels/distributions_simd.h"
#include "kernels/simd_math_avx2.h"

namespace matgat::detail {
namespace {

#include "kernels/vec_avx2.inc"
inline V vexp_dist(V x) { return vexp_fast(x); }  // the exp of the template's kernels
inline V vexp_dist(V x, Mask keep) { return vkeep(vexp_dist(x), keep); }  // 0 outside keep
inline V vexp_dist_in(V x, Mask keep) { return vexp_dist(x, keep); }     // keep lanes hold x > -87
#include "kernels/distributions_simd_impl.inc"

}  // namespace

void softmax_forward_avx2(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  softmax_forward_impl(p, z, mask, K, r0, r1);
}
void softmax_backward_avx2(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1) {
  softmax_backward_impl(dz, dp, p, K, r0, r1);
}
void log_softmax_forward_avx2(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  log_softmax_forward_impl(logp, z, mask, K, r0, r1);
}
void log_softmax_backward_avx2(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1) {
  log_softmax_backward_impl(dz, dlogp, logp, mask, K, r0, r1);
}
void categorical_forward_avx2(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  categorical_forward_impl(logp_a, entropy, lse, z, mask, actions, K, r0, r1);
}
void categorical_backward_avx2(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                               const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t K, int32_t r0,
                               int32_t r1, Dx dx_mode) {
  categorical_backward_impl(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1, dx_mode);
}

}  // namespace matgat::detail
