// Internal: the ISA-specific sparse-row kernels (sparse_rows_avx512.cpp, sparse_rows_avx2.cpp),
// chosen in sparse_rows.cpp. Same arguments and meaning as kernels/sparse_rows.h.
#pragma once

#include <cstdint>

#include "kernels/sparse_rows.h"

namespace matgat::detail {

// How far ahead of the chunk being compressed or counted the rows are prefetched (both ISAs): the
// hardware prefetcher alone left the loads waiting on memory (compress_rows M8640 5.9 -> 2.0 ms on
// AVX-512 with it, in a harness, session 20; 512 to 4096 bytes measured the same).
constexpr int32_t kCompressAheadBytes = 2048;

int64_t compress_rows_avx512(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                             int64_t max_nnz, int32_t max_row);
int64_t compress_rows_avx2(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                           int64_t max_nnz, int32_t max_row);
void sparse_rows_ln_stats_avx512(float* mean, float* rstd, const SparseRows& x);
void sparse_rows_ln_stats_avx2(float* mean, float* rstd, const SparseRows& x);
void sparse_rows_ln_linear_forward_avx512(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                          const float* gamma, const float* W, const float* g, const float* c,
                                          int32_t N);
void sparse_rows_ln_linear_forward_avx2(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                        const float* gamma, const float* W, const float* g, const float* c, int32_t N);
int64_t count_nonzeros_avx512(const float* x, int32_t n, int32_t K, int32_t* widest);
int64_t count_nonzeros_avx2(const float* x, int32_t n, int32_t K, int32_t* widest);
void sparse_rows_tmatmul_acc_avx512(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N);
void sparse_rows_tmatmul_acc_avx2(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N);

}  // namespace matgat::detail
