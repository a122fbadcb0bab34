// Internal: the linear micro-kernels (linear_avx512.cpp, linear_avx2.cpp), chosen in dense.cpp.
#pragma once

#include <cstdint>

namespace matgat::detail {

// Largest K·N the backward's stack copy of Wᵀ takes (64 KiB); larger layers use Eigen for dx
// (dW and db alone, dx == nullptr, use the micro-kernel at any size: the obs layer, O up to 1288).
constexpr int32_t kLinearSimdMaxWeights = 16384;

// set_dx: dx = dy·Wᵀ instead of dx += dy·Wᵀ (Dx::Set of kernels/dense.h).
// A register tile of the micro-kernels (kernels/linear_driver.inc):
// tile(c, ldc, a, lda_r, lda_t, b, ldb, T, ncols, accumulate, bias)
using TileFn = void (*)(float*, int64_t, const float*, int64_t, int64_t, const float*, int64_t, int32_t, int32_t, bool,
                        const float*);

void linear_forward_avx512(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                           int32_t r1);
void linear_backward_avx512(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W,
                            int32_t K, int32_t N, int32_t r0, int32_t r1, bool set_dx);
void linear_forward_avx2(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                         int32_t r1);
void linear_backward_avx2(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W, int32_t K,
                          int32_t N, int32_t r0, int32_t r1, bool set_dx);

}  // namespace matgat::detail
