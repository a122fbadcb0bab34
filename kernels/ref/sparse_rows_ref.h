// Plain references of kernels/sparse_rows.h, templated on the scalar type (tests run them in
// double). Obvious loops; never include this from an *_avx512.cpp file (ODR: see HELPER_RULES).
#pragma once

#include <cmath>
#include <cstdint>

namespace matgat::ref {

// the nonzeros of x (n, K) row by row; returns nnz, or -1 once past max_nnz or a row past max_row
template <typename T>
int64_t compress_rows(int32_t* row_ptr, int32_t* col, T* val, const T* x, int32_t n, int32_t K,
                      int64_t max_nnz = INT64_MAX, int32_t max_row = INT32_MAX) {
  int64_t p = 0;
  row_ptr[0] = 0;
  for (int32_t r = 0; r < n; ++r) {
    for (int32_t k = 0; k < K; ++k) {
      const T v = x[int64_t(r) * K + k];
      if (!(v == T(0))) col[p] = k, val[p++] = v;  // NaN != 0: kept
    }
    if (p - row_ptr[r] > max_row || p > max_nnz) return -1;
    row_ptr[r + 1] = static_cast<int32_t>(p);
  }
  return p;
}

// mean (n), rstd (n) of the dense rows from their nonzeros (two passes, as layernorm's)
template <typename T>
void sparse_rows_ln_stats(T* mean, T* rstd, const int32_t* row_ptr, const T* val, int32_t n, int32_t K, T eps) {
  for (int32_t r = 0; r < n; ++r) {
    T s = 0;
    for (int32_t j = row_ptr[r]; j < row_ptr[r + 1]; ++j) s += val[j];
    const T m = s / T(K);
    T v = T(K - (row_ptr[r + 1] - row_ptr[r])) * m * m;
    for (int32_t j = row_ptr[r]; j < row_ptr[r + 1]; ++j) v += (val[j] - m) * (val[j] - m);
    mean[r] = m;
    rstd[r] = T(1) / std::sqrt(v / T(K) + eps);
  }
}

// the nonzeros of x (n, K); *widest = the most in a row
template <typename T>
int64_t count_nonzeros(const T* x, int32_t n, int32_t K, int32_t* widest) {
  int64_t total = 0;
  int32_t most = 0;
  for (int32_t r = 0; r < n; ++r) {
    int32_t k = 0;
    for (int32_t c = 0; c < K; ++c) k += !(x[int64_t(r) * K + c] == T(0));
    total += k, most = k > most ? k : most;
  }
  if (widest) *widest = most;
  return total;
}

// z (n, N) = rstd·((x ⊙ gamma)·W − mean·g) + c
template <typename T>
void sparse_rows_ln_linear_forward(T* z, const int32_t* row_ptr, const int32_t* col, const T* val, int32_t n,
                                   const T* mean, const T* rstd, const T* gamma, const T* W, const T* g, const T* c,
                                   int32_t N) {
  for (int32_t r = 0; r < n; ++r)
    for (int32_t o = 0; o < N; ++o) {
      T acc = 0;
      for (int32_t j = row_ptr[r]; j < row_ptr[r + 1]; ++j)
        acc += (val[j] * gamma[col[j]]) * W[int64_t(col[j]) * N + o];
      z[int64_t(r) * N + o] = rstd[r] * (acc - mean[r] * g[o]) + c[o];
    }
}

// dW (K, N) += Σ_r x_rᵀ (s_r·dy_r); s may be nullptr (1)
template <typename T>
void sparse_rows_tmatmul_acc(T* dW, const int32_t* row_ptr, const int32_t* col, const T* val, int32_t n,
                             const T* s, const T* dy, int32_t N) {
  for (int32_t r = 0; r < n; ++r)
    for (int32_t j = row_ptr[r]; j < row_ptr[r + 1]; ++j)
      for (int32_t o = 0; o < N; ++o)
        dW[int64_t(col[j]) * N + o] += val[j] * ((s ? s[r] : T(1)) * dy[int64_t(r) * N + o]);
}

}  // namespace matgat::ref
