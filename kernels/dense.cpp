// Dense layers: linear through our AVX-512 micro-kernel (linear_avx512.cpp) when the CPU has it,
// else Eigen's GEMM over row-major Maps (blocked by rows so a block of activations stays in L2);
// GELU with AVX2 exp/erf; the rest through the reference loops compiled at the baseline ISA
// (x86-64-v3; GCC vectorises them), which are short and memory-bound at our widths.
#include "kernels/dense.h"

#include <Eigen/Core>
#include <algorithm>

#include "core/cpu.h"
#include "core/error.h"
#include "kernels/linear_simd.h"
#include "kernels/simd_math_avx2.h"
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
  if (active_simd() == SimdLevel::Avx512) return detail::linear_forward_avx512(y, x, W, b, K, N, r0, r1);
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
                     int32_t K, int32_t N, int32_t r0, int32_t r1) {
  MATGAT_DCHECK(0 <= r0 && r0 <= r1 && r1 <= M);
  (void)M;
  if (active_simd() == SimdLevel::Avx512 && int64_t(K) * N <= detail::kLinearAvx512MaxWeights)
    return detail::linear_backward_avx512(dx, dW, db, dy, x, W, K, N, r0, r1);
  const CMapR w(W, K, N);
  for (int32_t i = r0; i < r1; i += kLinearBlockRows) {
    const int32_t n = std::min(kLinearBlockRows, r1 - i);
    const CMapR dyb(dy + int64_t(i) * N, n, N);
    if (dx) MapR(dx + int64_t(i) * K, n, K).noalias() += dyb * w.transpose();
    if (dW) MapR(dW, K, N).noalias() += CMapR(x + int64_t(i) * K, n, K).transpose() * dyb;
    if (db) Vec(db, N) += dyb.colwise().sum();
  }
}

void layernorm_forward(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                       int32_t M, int32_t C, int32_t r0, int32_t r1) {
  ref::layernorm_forward(y, mean, rstd, x, gamma, beta, M, C, r0, r1, kLayerNormEps);
}

void layernorm_backward(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                        const float* rstd, const float* gamma, int32_t M, int32_t C, int32_t r0, int32_t r1) {
  ref::layernorm_backward(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, M, C, r0, r1);
}

// GELU through AVX2 exp/erf approximations (kernels/simd_math_avx2.h); the tail and
// MATGAT_SIMD=scalar take the reference (std::erf).
void gelu_forward(float* y, const float* x, int64_t i0, int64_t i1) {
  int64_t i = i0;
  if (active_simd() != SimdLevel::Scalar)
    for (; i + 8 <= i1; i += 8) {
      const __m256 v = _mm256_loadu_ps(x + i);
      __m256 cdf, pdf;
      simd_avx2::normal_cdf_pdf_ps(v, &cdf, &pdf);
      _mm256_storeu_ps(y + i, _mm256_mul_ps(v, cdf));
    }
  ref::gelu_forward(y, x, i, i1);
}

void gelu_backward(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1) {
  int64_t i = i0;
  if (active_simd() != SimdLevel::Scalar)
    for (; i + 8 <= i1; i += 8) {
      const __m256 v = _mm256_loadu_ps(x + i);
      __m256 cdf, pdf;
      simd_avx2::normal_cdf_pdf_ps(v, &cdf, &pdf);
      const __m256 grad = _mm256_fmadd_ps(v, pdf, cdf);  // Φ(x) + x φ(x)
      _mm256_storeu_ps(dx + i, _mm256_fmadd_ps(_mm256_loadu_ps(dy + i), grad, _mm256_loadu_ps(dx + i)));
    }
  ref::gelu_backward(dx, dy, x, i, i1);
}

void add_inplace(float* y, const float* x, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) y[i] += x[i];
}

}  // namespace matgat
