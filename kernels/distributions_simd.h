// Internal: the ISA-specific softmax family and categorical kernels (distributions_avx2.cpp,
// distributions_avx512.cpp), chosen in distributions.cpp. Same meaning as kernels/distributions.h.
#pragma once

#include <cstdint>

#include "kernels/dx.h"

namespace matgat::detail {

void softmax_forward_avx512(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1);
void softmax_backward_avx512(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1);
void log_softmax_forward_avx512(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1);
void log_softmax_backward_avx512(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1);
void categorical_forward_avx512(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1);
void categorical_backward_avx512(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                               const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t K, int32_t r0,
                               int32_t r1, Dx dx_mode);
// y = vexp_lut(x) for n floats, or (upper_clamp false) the distributions' form of it (no upper
// clamp: x <= 88.37), exposed for their accuracy test
void exp_lut_avx512(float* y, const float* x, int64_t n, bool upper_clamp = true);
void softmax_forward_avx2(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1);
void softmax_backward_avx2(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1);
void log_softmax_forward_avx2(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1);
void log_softmax_backward_avx2(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1);
void categorical_forward_avx2(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1);
void categorical_backward_avx2(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                               const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t K, int32_t r0,
                               int32_t r1, Dx dx_mode);

}  // namespace matgat::detail
