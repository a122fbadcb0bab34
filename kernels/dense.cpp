// Dense layers: linear through our AVX-512 / AVX2 micro-kernels (linear_avx512.cpp,
// linear_avx2.cpp); MATGAT_SIMD=scalar, and the input gradient of layers wider than the
// micro-kernel's stack tile, through Eigen's GEMM over row-major Maps (blocked by rows so a block of
// activations stays in L2);
// layernorm and GELU through the AVX-512 / AVX2 kernels (dense_avx512.cpp, dense_avx2.cpp);
// MATGAT_SIMD=scalar takes the references in kernels/ref/dense_ref.h.
#include "kernels/dense.h"

#include <Eigen/Core>
#include <algorithm>

#include "core/cpu.h"
#include "core/error.h"
#include "kernels/linear_simd.h"
#include "kernels/dense_simd.h"
#include "kernels/ref/dense_ref.h"

namespace matgat {
namespace {

using MatR = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MapR = Eigen::Map<MatR>;
using CMapR = Eigen::Map<const MatR>;
using CVec = Eigen::Map<const Eigen::Matrix<float, 1, Eigen::Dynamic>>;
using Vec = Eigen::Map<Eigen::Matrix<float, 1, Eigen::Dynamic>>;

// Rows per GEMM block: 256 rows of 64 floats in and out (128 KiB) stay in L2 beside W.
constexpr int32_t kLinearBlockRows = 256;

}  // namespace

void linear_forward(float* y, const float* x, const float* W, const float* b, int32_t M, int32_t K, int32_t N,
                    int32_t r0, int32_t r1) {
  MATGAT_DCHECK(0 <= r0 && r0 <= r1 && r1 <= M);
  (void)M;
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::linear_forward_avx512(y, x, W, b, K, N, r0, r1);
    case SimdLevel::Avx2: return detail::linear_forward_avx2(y, x, W, b, K, N, r0, r1);
    case SimdLevel::Scalar: break;
  }
  const CMapR w(W, K, N);
  for (int32_t i = r0; i < r1; i += kLinearBlockRows) {
    const int32_t n = std::min(kLinearBlockRows, r1 - i);
    MapR yb(y + int64_t(i) * N, n, N);
    const CMapR xb(x + int64_t(i) * K, n, K);
    yb.noalias() = xb * w;
    if (b) yb.rowwise() += CVec(b, N);
  }
}

void linear_backward(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W, int32_t M,
                     int32_t K, int32_t N, int32_t r0, int32_t r1, Dx dx_mode) {
  MATGAT_DCHECK(0 <= r0 && r0 <= r1 && r1 <= M);
  (void)M;
  // the micro-kernel's dx product needs Wᵀ in a stack tile; dW and db alone work at any size
  const bool set_dx = dx_mode == Dx::Set;
  if (!dx || int64_t(K) * N <= detail::kLinearSimdMaxWeights) {
    switch (active_simd()) {
      case SimdLevel::Avx512: return detail::linear_backward_avx512(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx);
      case SimdLevel::Avx2: return detail::linear_backward_avx2(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx);
      case SimdLevel::Scalar: break;
    }
  }
  const CMapR w(W, K, N);
  for (int32_t i = r0; i < r1; i += kLinearBlockRows) {
    const int32_t n = std::min(kLinearBlockRows, r1 - i);
    const CMapR dyb(dy + int64_t(i) * N, n, N);
    if (dx && set_dx) MapR(dx + int64_t(i) * K, n, K).setZero();
    if (dx) MapR(dx + int64_t(i) * K, n, K).noalias() += dyb * w.transpose();
    if (dW) MapR(dW, K, N).noalias() += CMapR(x + int64_t(i) * K, n, K).transpose() * dyb;
    if (db) Vec(db, N) += dyb.colwise().sum();
  }
}

void layernorm_forward(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                       int32_t M, int32_t C, int32_t r0, int32_t r1) {
  MATGAT_DCHECK(0 <= r0 && r0 <= r1 && r1 <= M && C > 0);
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::layernorm_forward_avx512(y, mean, rstd, x, gamma, beta, C, r0, r1);
    case SimdLevel::Avx2: return detail::layernorm_forward_avx2(y, mean, rstd, x, gamma, beta, C, r0, r1);
    case SimdLevel::Scalar: break;
  }
  ref::layernorm_forward(y, mean, rstd, x, gamma, beta, M, C, r0, r1, kLayerNormEps);
}

void layernorm_backward(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                        const float* rstd, const float* gamma, int32_t M, int32_t C, int32_t r0, int32_t r1,
                        Dx dx_mode) {
  MATGAT_DCHECK(0 <= r0 && r0 <= r1 && r1 <= M && C > 0);
  const bool set_dx = dx_mode == Dx::Set;
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::layernorm_backward_avx512(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r0, r1, set_dx);
    case SimdLevel::Avx2:
      return detail::layernorm_backward_avx2(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r0, r1, set_dx);
    case SimdLevel::Scalar: break;
  }
  if (dx && set_dx) std::fill(dx + int64_t(r0) * C, dx + int64_t(r1) * C, 0.f);
  ref::layernorm_backward(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, M, C, r0, r1);
}

// GELU through the SIMD exp / A&S erf (dense_simd_impl.inc); MATGAT_SIMD=scalar takes the
// reference (std::erf).
void gelu_forward(float* y, const float* x, int64_t i0, int64_t i1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::gelu_forward_avx512(y, x, i0, i1);
    case SimdLevel::Avx2: return detail::gelu_forward_avx2(y, x, i0, i1);
    case SimdLevel::Scalar: break;
  }
  ref::gelu_forward(y, x, i0, i1);
}

void gelu_backward(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::gelu_backward_avx512(dx, dy, x, i0, i1);
    case SimdLevel::Avx2: return detail::gelu_backward_avx2(dx, dy, x, i0, i1);
    case SimdLevel::Scalar: break;
  }
  ref::gelu_backward(dx, dy, x, i0, i1);
}

void gelu_forward_train(float* y, float* x_slope, int64_t i0, int64_t i1) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::gelu_forward_train_avx512(y, x_slope, i0, i1);
    case SimdLevel::Avx2: return detail::gelu_forward_train_avx2(y, x_slope, i0, i1);
    case SimdLevel::Scalar: break;
  }
  ref::gelu_forward_train(y, x_slope, i0, i1);
}

void gelu_backward_slope(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1, Dx dx_mode) {
  const bool set_dx = dx_mode == Dx::Set;
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::gelu_backward_slope_avx512(dx, dy, slope, i0, i1, set_dx);
    case SimdLevel::Avx2: return detail::gelu_backward_slope_avx2(dx, dy, slope, i0, i1, set_dx);
    case SimdLevel::Scalar: break;
  }
  if (set_dx) std::fill(dx + i0, dx + i1, 0.f);
  ref::gelu_backward_slope(dx, dy, slope, i0, i1);
}

void add_inplace(float* y, const float* x, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) y[i] += x[i];
}

}  // namespace matgat
