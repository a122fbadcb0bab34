// AVX-512 instantiation of the sparse-row kernels (sparse_rows_simd_impl.inc).
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

#include "kernels/dense.h"
#include "kernels/sparse_rows.h"
#include "kernels/sparse_rows_simd.h"

namespace matgat::detail {
namespace {

constexpr float kLnEps = kLayerNormEps;
#include "kernels/vec_avx512.inc"

// One row's nonzeros: per 64 columns, four compares (unordered: NaN kept); a step whose 64 columns
// are all zero stores nothing (most of a real observation row: the unit blocks out of sight),
// else each 16 compressed in a register and stored whole (its lanes past the count are garbage
// until the next store; a whole store at output p for the vector at column c of row r ends by
// r·K + c + 16 <= n·K, inside the caller's capacity); the last K % 64 columns 16 at a time by the
// masked compressing store. Session 23 harness on real 27m_vs_30m rows (/tmp/sparse/hc.cpp):
// 864-row act batches 212 ns a row (16-column steps, compressing stores) -> 120 (64-column steps)
// -> 98 (and register compress), the 8,640-row batch from memory 219 -> 153 -> 125, i.i.d. 8%
// rows 229 -> 165 -> 137. (Session 16 measured the register form slower than the compressing
// store in 16-column steps, 240-260 against 200 ns; a zero test per 16 columns loses on i.i.d.
// rows, 470 ns, its branch unpredictable there.)
inline int32_t compress_row(int32_t* col, float* val, const float* x, int32_t K) {
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  int32_t p = 0, k = 0;
  for (; k + 4 * kW <= K; k += 4 * kW) {
    V v[4];
    __mmask16 m[4];
    for (int i = 0; i < 4; ++i) {
      _mm_prefetch(reinterpret_cast<const char*>(x + k + i * kW) + kCompressAheadBytes, _MM_HINT_T0);
      v[i] = _mm512_loadu_ps(x + k + i * kW);
      m[i] = _mm512_cmp_ps_mask(v[i], _mm512_setzero_ps(), _CMP_NEQ_UQ);
    }
    if ((m[0] | m[1] | m[2] | m[3]) == 0) continue;  // 64 zeros
    for (int i = 0; i < 4; ++i) {
      _mm512_storeu_ps(val + p, _mm512_maskz_compress_ps(m[i], v[i]));
      _mm512_storeu_si512(col + p, _mm512_maskz_compress_epi32(m[i], _mm512_add_epi32(iota, _mm512_set1_epi32(k + i * kW))));
      p += __builtin_popcount(m[i]);
    }
  }
  for (; k < K; k += kW) {
    _mm_prefetch(reinterpret_cast<const char*>(x + k) + kCompressAheadBytes, _MM_HINT_T0);
    const __mmask16 in = K - k >= kW ? __mmask16(0xFFFF) : mask_n(K - k);
    const __m512 v = _mm512_maskz_loadu_ps(in, x + k);
    const __mmask16 m = _mm512_mask_cmp_ps_mask(in, v, _mm512_setzero_ps(), _CMP_NEQ_UQ);
    _mm512_mask_compressstoreu_ps(val + p, m, v);
    _mm512_mask_compressstoreu_epi32(col + p, m, _mm512_add_epi32(iota, _mm512_set1_epi32(k)));
    p += __builtin_popcount(m);
  }
  return p;
}

// the lanes not ±0 of a row of K floats (NaN counted)
inline int32_t count_row(const float* x, int32_t K) {
  int32_t n = 0;
  for (int32_t k = 0; k < K; k += kW) {
    _mm_prefetch(reinterpret_cast<const char*>(x + k) + kCompressAheadBytes, _MM_HINT_T0);
    const __mmask16 in = K - k >= kW ? __mmask16(0xFFFF) : mask_n(K - k);
    n += __builtin_popcount(_mm512_mask_cmp_ps_mask(in, _mm512_maskz_loadu_ps(in, x + k), _mm512_setzero_ps(), _CMP_NEQ_UQ));
  }
  return n;
}

#include "kernels/sparse_rows_simd_impl.inc"

}  // namespace

int64_t compress_rows_avx512(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                             int64_t max_nnz, int32_t max_row) {
  return compress_rows_impl(row_ptr, col, val, x, n, K, max_nnz, max_row);
}
void sparse_rows_ln_stats_avx512(float* mean, float* rstd, const SparseRows& x) { ln_stats_impl(mean, rstd, x); }
void sparse_rows_ln_linear_forward_avx512(float* z, const SparseRows& x, const float* mean, const float* rstd,
                                          const float* gamma, const float* W, const float* g, const float* c, int32_t N) {
  ln_linear_forward_impl(z, x, mean, rstd, gamma, W, g, c, N);
}
int64_t count_nonzeros_avx512(const float* x, int32_t n, int32_t K, int32_t* widest) {
  return count_nonzeros_impl(x, n, K, widest);
}
void sparse_rows_tmatmul_acc_avx512(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N) {
  tmatmul_acc_impl(dW, x, s, dy, N);
}

}  // namespace matgat::detail
