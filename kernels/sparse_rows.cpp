// Sparse-row kernels: AVX-512 / AVX2 (sparse_rows_avx512.cpp, sparse_rows_avx2.cpp) chosen at run
// time; MATGAT_SIMD=scalar takes the references in kernels/ref/sparse_rows_ref.h.
#include "kernels/sparse_rows.h"

#include "core/cpu.h"
#include "core/error.h"
#include "kernels/dense.h"
#include "kernels/ref/sparse_rows_ref.h"
#include "kernels/sparse_rows_simd.h"

namespace matgat {

int64_t compress_rows(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                      int64_t max_nnz, int32_t max_row) {
  MATGAT_CHECK(n >= 0 && K > 0 && int64_t(n) * K < (int64_t(1) << 31), "compress_rows: n * K must fit int32");
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::compress_rows_avx512(row_ptr, col, val, x, n, K, max_nnz, max_row);
    case SimdLevel::Avx2: return detail::compress_rows_avx2(row_ptr, col, val, x, n, K, max_nnz, max_row);
    case SimdLevel::Scalar: break;
  }
  return ref::compress_rows(row_ptr, col, val, x, n, K, max_nnz, max_row);
}

int64_t count_nonzeros(const float* x, int32_t n, int32_t K, int32_t* widest) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::count_nonzeros_avx512(x, n, K, widest);
    case SimdLevel::Avx2: return detail::count_nonzeros_avx2(x, n, K, widest);
    case SimdLevel::Scalar: break;
  }
  return ref::count_nonzeros(x, n, K, widest);
}

void sparse_rows_ln_stats(float* mean, float* rstd, const SparseRows& x) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::sparse_rows_ln_stats_avx512(mean, rstd, x);
    case SimdLevel::Avx2: return detail::sparse_rows_ln_stats_avx2(mean, rstd, x);
    case SimdLevel::Scalar: break;
  }
  ref::sparse_rows_ln_stats(mean, rstd, x.row_ptr, x.val, x.n, x.K, kLayerNormEps);
}

void sparse_rows_ln_linear_forward(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                   const float* gamma, const float* W, const float* g, const float* c, int32_t N) {
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::sparse_rows_ln_linear_forward_avx512(z, x, mean, rstd, gamma, W, g, c, N);
    case SimdLevel::Avx2: return detail::sparse_rows_ln_linear_forward_avx2(z, x, mean, rstd, gamma, W, g, c, N);
    case SimdLevel::Scalar: break;
  }
  ref::sparse_rows_ln_linear_forward(z, x.row_ptr, x.col, x.val, x.n, mean, rstd, gamma, W, g, c, N);
}

void sparse_rows_tmatmul_acc(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N) {
  switch (active_simd()) {
    case SimdLevel::Avx512: return detail::sparse_rows_tmatmul_acc_avx512(dW, x, s, dy, N);
    case SimdLevel::Avx2: return detail::sparse_rows_tmatmul_acc_avx2(dW, x, s, dy, N);
    case SimdLevel::Scalar: break;
  }
  ref::sparse_rows_tmatmul_acc(dW, x.row_ptr, x.col, x.val, x.n, s, dy, N);
}

}  // namespace matgat
