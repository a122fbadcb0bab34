// Internal: the ISA-specific dense kernels (dense_avx2.cpp, dense_avx512.cpp), chosen in dense.cpp.
// Same arguments and meaning as the public functions in kernels/dense.h (without the unused M;
// set_dx is Dx::Set).
#pragma once

#include <cstdint>

namespace matgat::detail {

void layernorm_forward_avx512(float* y, float* mean, float* rstd, const float* x, const float* gamma,
                              const float* beta, int32_t C, int32_t r0, int32_t r1);
void layernorm_forward_avx2(float* y, float* mean, float* rstd, const float* x, const float* gamma,
                            const float* beta, int32_t C, int32_t r0, int32_t r1);
void layernorm_backward_avx512(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                               const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                               int32_t r1, bool set_dx);
void layernorm_backward_avx2(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                             int32_t r1, bool set_dx);
void gelu_forward_avx512(float* y, const float* x, int64_t i0, int64_t i1);
void gelu_forward_avx2(float* y, const float* x, int64_t i0, int64_t i1);
void gelu_backward_avx512(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1);
void gelu_backward_avx2(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1);
void gelu_forward_train_avx512(float* y, float* x_slope, int64_t i0, int64_t i1);
void gelu_forward_train_avx2(float* y, float* x_slope, int64_t i0, int64_t i1);
void gelu_backward_slope_avx512(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1, bool set_dx);
void gelu_backward_slope_avx2(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1, bool set_dx);

}  // namespace matgat::detail
