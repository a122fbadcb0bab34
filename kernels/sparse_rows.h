// Rows that are mostly zeros, kept as their nonzeros, and the two products the observation
// embedding z = LN(x)·W + b needs from them.
//
// Why: MAT's SMAC observation is mostly zeros - the allies' one-hot last actions (36 columns per
// ally at 27m_vs_30m, at most one of them set), the blocks of units out of sight, the agent-id
// one-hot. A random-play 27m_vs_30m row holds ~8% nonzeros (100 of 1288 on average, at most 306),
// MMM2's ~14%, 2c_vs_64zg's ~42%. The layernorm in front of the linear layer makes its input dense,
// but it folds into the weights (model/mat_policy.cpp):
//   LN(x)·W + b = rstd·((x ⊙ gamma)·W − mean·g) + c,  g = gammaᵀW,  c = betaᵀW + b,
// and the weight gradient's Σ_r x̂_rᵀ dz_r = Σ_r x_rᵀ (rstd_r·dz_r) − 1·(Σ_r rstd_r·mean_r·dz_r)ᵀ,
// so both passes touch only the nonzeros of x.
//
// Same contract as kernels/dense.h: outputs first, no allocation, no threads. AVX-512 / AVX2
// chosen at run time; the plain references are kernels/ref/sparse_rows_ref.h.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>

namespace matgat {

// n rows of K columns in CSR form.
struct SparseRows {
  const int32_t* row_ptr = nullptr;  // (n + 1), row_ptr[0] = 0
  const int32_t* col = nullptr;      // (nnz) ascending within a row
  const float* val = nullptr;        // (nnz)
  int32_t n = 0, K = 0;
};

// The entries of x (n, K) that are not ±0, and (widest != nullptr) the most in one row.
int64_t count_nonzeros(const float* x, int32_t n, int32_t K, int32_t* widest);

// Entries past the count that compress_rows may overwrite (its whole 16-lane stores).
constexpr int64_t kCompressRowsSlack = 16;

// The nonzeros of x (n, K): every entry that is not ±0 (NaN and ±Inf are kept, so they reach the
// output as the dense product would carry them). row_ptr (n + 1); col, val capacity
// min(n·K, nnz + kCompressRowsSlack), nnz the rows' count (count_nonzeros), or n·K when it is not
// known; entries past nnz within the capacity may be overwritten. Returns nnz, or -1 as soon as
// the rows so far hold more than max_nnz nonzeros or one row more than max_row (a caller that
// takes the sparse form only below those stops there; the outputs are then partial).
int64_t compress_rows(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                      int64_t max_nnz = INT64_MAX, int32_t max_row = INT32_MAX);

// The dense rows (x.n, x.K) of x: zeros, then its entries (the inverse of compress_rows).
inline void expand_rows(float* dense, const SparseRows& x) {
  std::memset(dense, 0, sizeof(float) * static_cast<size_t>(x.n) * static_cast<size_t>(x.K));
  for (int32_t r = 0; r < x.n; ++r)
    for (int32_t k = x.row_ptr[r]; k < x.row_ptr[r + 1]; ++k) dense[static_cast<int64_t>(r) * x.K + x.col[k]] = x.val[k];
}

// The layernorm statistics of the dense rows, from their nonzeros: mean = Σ x / K,
// var = (Σ_nz (x − mean)² + (K − nnz)·mean²) / K (biased), rstd = 1 / sqrt(var + 1e-5).
// mean (n), rstd (n).
void sparse_rows_ln_stats(float* mean, float* rstd, const SparseRows& x);

// z_r = rstd_r·((x_r ⊙ gamma)·W − mean_r·g) + c, the folded LN(x)·W + b above.
// z (n, N), mean (n), rstd (n), gamma (K), W (K, N), g (N), c (N).
void sparse_rows_ln_linear_forward(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                   const float* gamma, const float* W, const float* g, const float* c, int32_t N);

// dW += Σ_r x_rᵀ·(s_r·dy_r) over the n rows. dW (K, N), s (n), dy (n, N).
void sparse_rows_tmatmul_acc(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N);

}  // namespace matgat
