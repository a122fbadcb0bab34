// AVX2 instantiation of the sparse-row kernels (sparse_rows_simd_impl.inc).
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

#include "kernels/dense.h"
#include "kernels/simd_math_avx2.h"
#include "kernels/sparse_rows.h"
#include "kernels/sparse_rows_simd.h"

namespace matgat::detail {
namespace {

constexpr float kLnEps = kLayerNormEps;
#include "kernels/vec_avx2.inc"

// One row's nonzeros: per 8 columns, the lanes not ±0 (unordered compare: NaN kept) from the
// compare's bit mask, one at a time (AVX2 has no compress).
inline int32_t compress_row(int32_t* col, float* val, const float* x, int32_t K) {
  int32_t p = 0, k = 0;
  for (; k + kW <= K; k += kW) {
    _mm_prefetch(reinterpret_cast<const char*>(x + k) + kCompressAheadBytes, _MM_HINT_T0);
    unsigned m = unsigned(_mm256_movemask_ps(_mm256_cmp_ps(_mm256_loadu_ps(x + k), _mm256_setzero_ps(), _CMP_NEQ_UQ)));
    for (; m; m &= m - 1) {
      const int32_t i = k + __builtin_ctz(m);
      col[p] = i, val[p++] = x[i];
    }
  }
  for (; k < K; ++k)
    if (!(x[k] == 0.0f)) col[p] = k, val[p++] = x[k];
  return p;
}

// the lanes not ±0 of a row of K floats (NaN counted)
inline int32_t count_row(const float* x, int32_t K) {
  int32_t n = 0, k = 0;
  for (; k + kW <= K; k += kW) {
    _mm_prefetch(reinterpret_cast<const char*>(x + k) + kCompressAheadBytes, _MM_HINT_T0);
    n += __builtin_popcount(unsigned(_mm256_movemask_ps(_mm256_cmp_ps(_mm256_loadu_ps(x + k), _mm256_setzero_ps(), _CMP_NEQ_UQ))));
  }
  for (; k < K; ++k) n += !(x[k] == 0.0f);
  return n;
}

#include "kernels/sparse_rows_simd_impl.inc"

}  // namespace

int64_t compress_rows_avx2(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                           int64_t max_nnz, int32_t max_row) {
  return compress_rows_impl(row_ptr, col, val, x, n, K, max_nnz, max_row);
}
void sparse_rows_ln_stats_avx2(float* mean, float* rstd, const SparseRows& x) { ln_stats_impl(mean, rstd, x); }
void sparse_rows_ln_linear_forward_avx2(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                        const float* gamma, const float* W, const float* g, const float* c, int32_t N) {
  ln_linear_forward_impl(z, x, mean, rstd, gamma, W, g, c, N);
}
int64_t count_nonzeros_avx2(const float* x, int32_t n, int32_t K, int32_t* widest) {
  return count_nonzeros_impl(x, n, K, widest);
}
void sparse_rows_tmatmul_acc_avx2(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N) {
  tmatmul_acc_impl(dW, x, s, dy, N);
}

}  // namespace matgat::detail
