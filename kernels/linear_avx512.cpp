// AVX-512 GEMM micro-kernel for linear at our shapes (K, N ~ 64): a register tile of R rows x NV
// 16-float vectors (up to 6 x 4 = 24 accumulators), the B row of each step loaded once and each A
// element broadcast once. The three products of linear use it with different strides:
//   forward  y  = x·W + b      a(r, t) = x[r, t],   B row t = W[t, :]
//   backward dx += dy·Wᵀ        a(r, t) = dy[r, t],  B row t = Wᵀ[t, :] (transposed into a stack tile)
//   backward dW += xᵀ·dy        a(r, t) = x[t, r],   B row t = dy[t, :]  (rows in chunks kept in L2)
// Each output element is accumulated over t in order, so results do not depend on the row split.
// No Eigen here (ODR rule); everything has internal linkage except the entry points.
#include <immintrin.h>

#include <cstdint>

#include "kernels/linear_simd.h"

namespace matgat::detail {
namespace {

constexpr int kMaxR = 6, kMaxNV = 4, kLanes = 16;

inline __mmask16 lane_mask(int32_t n) { return n >= kLanes ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// c[r, 0 .. ncols) (op)= Σ_t a[r*lda_r + t*lda_t] * b[t*ldb + 0 .. ncols), ncols <= NV*16
template <int R, int NV>
void tile(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb, int32_t T,
          int32_t ncols, bool accumulate, const float* bias) {
  const __mmask16 last = lane_mask(ncols - (NV - 1) * kLanes);
  __m512 acc[R][NV];
  for (int r = 0; r < R; ++r)
    for (int v = 0; v < NV; ++v) {
      const __mmask16 m = v == NV - 1 ? last : __mmask16(0xFFFF);
      acc[r][v] = accumulate ? _mm512_maskz_loadu_ps(m, c + r * ldc + v * kLanes)
                             : (bias ? _mm512_maskz_loadu_ps(m, bias + v * kLanes) : _mm512_setzero_ps());
    }
  for (int32_t t = 0; t < T; ++t) {
    __m512 bv[NV];
    for (int v = 0; v < NV; ++v)
      bv[v] = _mm512_maskz_loadu_ps(v == NV - 1 ? last : __mmask16(0xFFFF), b + t * ldb + v * kLanes);
    for (int r = 0; r < R; ++r) {
      const __m512 av = _mm512_set1_ps(a[r * lda_r + t * lda_t]);
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
    }
  }
  for (int r = 0; r < R; ++r)
    for (int v = 0; v < NV; ++v)
      _mm512_mask_storeu_ps(c + r * ldc + v * kLanes, v == NV - 1 ? last : __mmask16(0xFFFF), acc[r][v]);
}

// The full-width tiles (R <= 6 rows x 64 columns, no masks) with their accumulators as named
// variables: GCC 12 does not keep an R x 4 array of __m512 in registers (it stores it every step).
// Rows r >= R are compiled out by `if constexpr`.
#define MATGAT_ROW_ACC(r) __m512 c##r##0, c##r##1, c##r##2, c##r##3
#define MATGAT_ROW_INIT(r)                                                                       \
  if constexpr (R > r) {                                                                         \
    if (accumulate) {                                                                            \
      c##r##0 = _mm512_loadu_ps(c + r * ldc), c##r##1 = _mm512_loadu_ps(c + r * ldc + 16);      \
      c##r##2 = _mm512_loadu_ps(c + r * ldc + 32), c##r##3 = _mm512_loadu_ps(c + r * ldc + 48); \
    } else if (bias) {                                                                           \
      c##r##0 = _mm512_loadu_ps(bias), c##r##1 = _mm512_loadu_ps(bias + 16);                    \
      c##r##2 = _mm512_loadu_ps(bias + 32), c##r##3 = _mm512_loadu_ps(bias + 48);               \
    } else {                                                                                     \
      c##r##0 = c##r##1 = c##r##2 = c##r##3 = _mm512_setzero_ps();                               \
    }                                                                                            \
  }
#define MATGAT_ROW_FMA(r)                                         \
  if constexpr (R > r) {                                          \
    const __m512 av = _mm512_set1_ps(a[r * lda_r + t * lda_t]);   \
    c##r##0 = _mm512_fmadd_ps(av, b0, c##r##0);                   \
    c##r##1 = _mm512_fmadd_ps(av, b1, c##r##1);                   \
    c##r##2 = _mm512_fmadd_ps(av, b2, c##r##2);                   \
    c##r##3 = _mm512_fmadd_ps(av, b3, c##r##3);                   \
  }
#define MATGAT_ROW_STORE(r)                                                                       \
  if constexpr (R > r) {                                                                          \
    _mm512_storeu_ps(c + r * ldc, c##r##0), _mm512_storeu_ps(c + r * ldc + 16, c##r##1);         \
    _mm512_storeu_ps(c + r * ldc + 32, c##r##2), _mm512_storeu_ps(c + r * ldc + 48, c##r##3);    \
  }

template <int R>
void tile_rx64(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
               int32_t T, int32_t, bool accumulate, const float* bias) {
  MATGAT_ROW_ACC(0); MATGAT_ROW_ACC(1); MATGAT_ROW_ACC(2); MATGAT_ROW_ACC(3); MATGAT_ROW_ACC(4); MATGAT_ROW_ACC(5);
  MATGAT_ROW_INIT(0) MATGAT_ROW_INIT(1) MATGAT_ROW_INIT(2) MATGAT_ROW_INIT(3) MATGAT_ROW_INIT(4) MATGAT_ROW_INIT(5)
  for (int32_t t = 0; t < T; ++t) {
    const float* bt = b + t * ldb;
    const __m512 b0 = _mm512_loadu_ps(bt), b1 = _mm512_loadu_ps(bt + 16), b2 = _mm512_loadu_ps(bt + 32),
                 b3 = _mm512_loadu_ps(bt + 48);
    MATGAT_ROW_FMA(0) MATGAT_ROW_FMA(1) MATGAT_ROW_FMA(2) MATGAT_ROW_FMA(3) MATGAT_ROW_FMA(4) MATGAT_ROW_FMA(5)
  }
  MATGAT_ROW_STORE(0) MATGAT_ROW_STORE(1) MATGAT_ROW_STORE(2) MATGAT_ROW_STORE(3) MATGAT_ROW_STORE(4)
  MATGAT_ROW_STORE(5)
}
#undef MATGAT_ROW_ACC
#undef MATGAT_ROW_INIT
#undef MATGAT_ROW_FMA
#undef MATGAT_ROW_STORE

using TileFn = void (*)(float*, int64_t, const float*, int64_t, int64_t, const float*, int64_t, int32_t, int32_t, bool,
                        const float*);

template <int R>
TileFn tile_for_nv(int nv) {
  switch (nv) {
    case 1: return tile<R, 1>;
    case 2: return tile<R, 2>;
    case 3: return tile<R, 3>;
    default: return tile<R, 4>;
  }
}
TileFn tile_for(int r, int nv, int32_t ncols) {
  if (ncols == 64) {
    switch (r) {
      case 1: return tile_rx64<1>;
      case 2: return tile_rx64<2>;
      case 3: return tile_rx64<3>;
      case 4: return tile_rx64<4>;
      case 5: return tile_rx64<5>;
      default: return tile_rx64<6>;
    }
  }
  switch (r) {
    case 1: return tile_for_nv<1>(nv);
    case 2: return tile_for_nv<2>(nv);
    case 3: return tile_for_nv<3>(nv);
    case 4: return tile_for_nv<4>(nv);
    case 5: return tile_for_nv<5>(nv);
    default: return tile_for_nv<6>(nv);
  }
}

// C[rows, N] (op)= A·B over T steps, tiled R x 64
void gemm(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
          int32_t rows, int32_t T, int32_t N, bool accumulate, const float* bias) {
  for (int32_t n0 = 0; n0 < N; n0 += kMaxNV * kLanes) {
    const int32_t ncols = N - n0 < kMaxNV * kLanes ? N - n0 : kMaxNV * kLanes;
    const int nv = (ncols + kLanes - 1) / kLanes;
    for (int32_t r0 = 0; r0 < rows; r0 += kMaxR) {
      const int r = rows - r0 < kMaxR ? rows - r0 : kMaxR;
      tile_for(r, nv, ncols)(c + r0 * ldc + n0, ldc, a + r0 * lda_r, lda_r, lda_t, b + n0, ldb, T, ncols, accumulate,
                      bias ? bias + n0 : nullptr);
    }
  }
}

// dst[c * ldd + r] = src[r * lds + c] for a 16 x 16 block: 32-bit, 64-bit, then two 128-bit lane
// interleaving stages in registers
void transpose_16x16(float* dst, int64_t ldd, const float* src, int64_t lds) {
  __m512 r[16], t[16];
  for (int i = 0; i < 16; ++i) r[i] = _mm512_loadu_ps(src + i * lds);
  for (int i = 0; i < 16; i += 2) t[i] = _mm512_unpacklo_ps(r[i], r[i + 1]), t[i + 1] = _mm512_unpackhi_ps(r[i], r[i + 1]);
  for (int i = 0; i < 16; i += 4) {
    r[i] = _mm512_shuffle_ps(t[i], t[i + 2], 0x44), r[i + 1] = _mm512_shuffle_ps(t[i], t[i + 2], 0xEE);
    r[i + 2] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0x44), r[i + 3] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0xEE);
  }
  for (int h = 0; h < 16; h += 8)
    for (int i = 0; i < 4; ++i) {
      t[h + i] = _mm512_shuffle_f32x4(r[h + i], r[h + i + 4], 0x88);
      t[h + i + 4] = _mm512_shuffle_f32x4(r[h + i], r[h + i + 4], 0xDD);
    }
  for (int i = 0; i < 8; ++i) {
    r[i] = _mm512_shuffle_f32x4(t[i], t[i + 8], 0x88);
    r[i + 8] = _mm512_shuffle_f32x4(t[i], t[i + 8], 0xDD);
  }
  for (int i = 0; i < 16; ++i) _mm512_storeu_ps(dst + i * ldd, r[i]);
}

// wt (N, K) = Wᵀ of W (K, N): whole 16 x 16 blocks in registers, the remainder strips per element
void transpose_weights(float* wt, const float* W, int32_t K, int32_t N) {
  const int32_t K16 = K & ~15, N16 = N & ~15;
  for (int32_t k0 = 0; k0 < K16; k0 += 16)
    for (int32_t n0 = 0; n0 < N16; n0 += 16) transpose_16x16(wt + int64_t(n0) * K + k0, K, W + int64_t(k0) * N + n0, N);
  for (int32_t k = 0; k < K; ++k)
    for (int32_t n = k < K16 ? N16 : 0; n < N; ++n) wt[int64_t(n) * K + k] = W[int64_t(k) * N + n];
}

constexpr int32_t kRowChunk = 256;  // rows of x / dy per dW pass (64 KiB at width 64: stays in L2)

}  // namespace

void linear_forward_avx512(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                           int32_t r1) {
  gemm(y + int64_t(r0) * N, N, x + int64_t(r0) * K, K, 1, W, N, r1 - r0, K, N, false, b);
}

void linear_backward_avx512(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W,
                            int32_t K, int32_t N, int32_t r0, int32_t r1) {
  if (dx) {
    // Wᵀ (N, K) in a stack tile
    alignas(64) float wt[kLinearSimdMaxWeights];
    transpose_weights(wt, W, K, N);
    gemm(dx + int64_t(r0) * K, K, dy + int64_t(r0) * N, N, 1, wt, K, r1 - r0, N, K, true, nullptr);
  }
  for (int32_t t0 = r0; t0 < r1; t0 += kRowChunk) {
    const int32_t T = r1 - t0 < kRowChunk ? r1 - t0 : kRowChunk;
    if (dW) gemm(dW, N, x + int64_t(t0) * K, 1, K, dy + int64_t(t0) * N, N, K, T, N, true, nullptr);
    if (db)
      for (int32_t t = t0; t < t0 + T; ++t)
        for (int32_t n = 0; n < N; ++n) db[n] += dy[int64_t(t) * N + n];
  }
}

}  // namespace matgat::detail
