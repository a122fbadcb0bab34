// AVX2 + FMA GEMM micro-kernel for linear at our shapes (K, N ~ 64), the twin of linear_avx512.cpp
// at 8 lanes: a register tile of R <= 6 rows x NV <= 2 8-float vectors (12 of the 16 ymm
// registers accumulate, two hold the B row, one the broadcast A element). The three products of
// linear use it with different strides:
//   forward  y  = x·W + b      a(r, t) = x[r, t],   B row t = W[t, :]
//   backward dx += dy·Wᵀ        a(r, t) = dy[r, t],  B row t = Wᵀ[t, :] (transposed into a stack tile)
//   backward dW += xᵀ·dy        a(r, t) = x[t, r],   B row t = dy[t, :]  (rows in chunks kept in L2)
// Each output element is accumulated over t in order, so results do not depend on the row split.
// Versus Eigen's GEMM at these shapes there is no packing of either operand: W (16 KiB at 64 x 64)
// and a tile's rows of x stay in L1 while the tile walks the 16-column strips.
// The band / strip walk, Wᵀ and the entry bodies are kernels/linear_driver.inc, shared with the
// other ISA. No Eigen here (ODR rule); everything has internal linkage except the entry points.
#include <immintrin.h>

#include <cstdint>

#include "kernels/linear_simd.h"
#include "kernels/simd_math_avx2.h"

namespace matgat::detail {
namespace {

#include "kernels/vec_avx2.inc"

constexpr int kMaxR = 6, kMaxNV = 2, kLanes = kW;

// c[r, 0 .. ncols) (op)= Σ_t a[r*lda_r + t*lda_t] * b[t*ldb + 0 .. ncols), ncols <= NV*8, the
// last vector under a lane mask (the narrow layers: action logits, the value head); the others
// plainly (a masked store costs ~12 cycles on Zen 1)
// (its loops unrolled by pragma: without them GCC 12 stored all R x NV accumulators to the stack
// every step, which ran the narrow layers at a third of the full tiles' rate; session 24)
template <int R, int NV>
void tile(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb, int32_t T,
          int32_t ncols, bool accumulate, const float* bias) {
  const Mask last = mask_n(ncols - (NV - 1) * kLanes);  // 1..8 lanes
  auto load = [&](const float* p, int v) { return v == NV - 1 ? _mm256_maskload_ps(p, last) : _mm256_loadu_ps(p); };
  __m256 acc[R][NV];
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v)
      acc[r][v] = accumulate ? load(c + r * ldc + v * kLanes, v)
                             : (bias ? load(bias + v * kLanes, v) : _mm256_setzero_ps());
  for (int32_t t = 0; t < T; ++t) {
    __m256 bv[NV];
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) bv[v] = load(b + t * ldb + v * kLanes, v);
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const __m256 av = _mm256_broadcast_ss(a + r * lda_r + t * lda_t);
      #pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm256_fmadd_ps(av, bv[v], acc[r][v]);
    }
  }
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) {
      if (v == NV - 1)
        _mm256_maskstore_ps(c + r * ldc + v * kLanes, last, acc[r][v]);
      else
        _mm256_storeu_ps(c + r * ldc + v * kLanes, acc[r][v]);
    }
}

// The full 16-column tiles (R <= 6 rows, no masks) with their accumulators as named variables, so
// GCC keeps all twelve in registers across the t loop. Rows r >= R are compiled out.
#define MATGAT_ROW_ACC(r) __m256 c##r##0 = _mm256_setzero_ps(), c##r##1 = _mm256_setzero_ps()
#define MATGAT_ROW_INIT(r)                                                              \
  if constexpr (R > r) {                                                                \
    if (accumulate) {                                                                   \
      c##r##0 = _mm256_loadu_ps(c + r * ldc), c##r##1 = _mm256_loadu_ps(c + r * ldc + 8); \
    } else if (bias) {                                                                  \
      c##r##0 = _mm256_loadu_ps(bias), c##r##1 = _mm256_loadu_ps(bias + 8);             \
    }                                                                                   \
  }
#define MATGAT_ROW_FMA(r)                                           \
  if constexpr (R > r) {                                            \
    const __m256 av = _mm256_broadcast_ss(a + r * lda_r + t * lda_t); \
    c##r##0 = _mm256_fmadd_ps(av, b0, c##r##0);                     \
    c##r##1 = _mm256_fmadd_ps(av, b1, c##r##1);                     \
  }
#define MATGAT_ROW_STORE(r) \
  if constexpr (R > r) _mm256_storeu_ps(c + r * ldc, c##r##0), _mm256_storeu_ps(c + r * ldc + 8, c##r##1);

template <int R>
void tile_rx16(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
               int32_t T, int32_t, bool accumulate, const float* bias) {
  MATGAT_ROW_ACC(0); MATGAT_ROW_ACC(1); MATGAT_ROW_ACC(2); MATGAT_ROW_ACC(3); MATGAT_ROW_ACC(4); MATGAT_ROW_ACC(5);
  MATGAT_ROW_INIT(0) MATGAT_ROW_INIT(1) MATGAT_ROW_INIT(2) MATGAT_ROW_INIT(3) MATGAT_ROW_INIT(4) MATGAT_ROW_INIT(5)
  for (int32_t t = 0; t < T; ++t) {
    const __m256 b0 = _mm256_loadu_ps(b + t * ldb), b1 = _mm256_loadu_ps(b + t * ldb + 8);
    MATGAT_ROW_FMA(0) MATGAT_ROW_FMA(1) MATGAT_ROW_FMA(2) MATGAT_ROW_FMA(3) MATGAT_ROW_FMA(4) MATGAT_ROW_FMA(5)
  }
  MATGAT_ROW_STORE(0) MATGAT_ROW_STORE(1) MATGAT_ROW_STORE(2) MATGAT_ROW_STORE(3) MATGAT_ROW_STORE(4)
  MATGAT_ROW_STORE(5)
}
#undef MATGAT_ROW_ACC
#undef MATGAT_ROW_INIT
#undef MATGAT_ROW_FMA
#undef MATGAT_ROW_STORE

template <int R>
TileFn tile_of_height(int32_t ncols) {
  if (ncols == kMaxNV * kLanes) return tile_rx16<R>;
  return ncols > kLanes ? tile<R, 2> : tile<R, 1>;
}

// dst[c * ldd + r] = src[r * lds + c] for an 8 x 8 block, in registers
void transpose_block(float* dst, int64_t ldd, const float* src, int64_t lds) {
  V r[kW];
  for (int i = 0; i < kW; ++i) r[i] = vload(src + i * lds);
  vtranspose8(r);
  for (int i = 0; i < kW; ++i) vstore(dst + i * ldd, r[i]);
}

// no narrow path at 8 lanes: the row tiles take every product
int32_t narrow_rows(float*, int64_t, const float*, int64_t, int64_t, const float*, int64_t, int32_t, int32_t, int32_t,
                    bool, const float*) {
  return 0;
}

#include "kernels/linear_driver.inc"

}  // namespace

void linear_forward_avx2(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                         int32_t r1) {
  linear_forward_rows(y, x, W, b, K, N, r0, r1);
}

void linear_backward_avx2(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W, int32_t K,
                          int32_t N, int32_t r0, int32_t r1, bool set_dx) {
  linear_backward_rows(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx);
}

}  // namespace matgat::detail
