// AVX-512 GEMM micro-kernel for linear at our shapes (K, N ~ 64): a register tile of R rows x NV
// 16-float vectors (up to 6 x 4 = 24 accumulators), the B row of each step loaded once and each A
// element broadcast once. The three products of linear use it with different strides:
//   forward  y  = x·W + b      a(r, t) = x[r, t],   B row t = W[t, :]
//   backward dx += dy·Wᵀ        a(r, t) = dy[r, t],  B row t = Wᵀ[t, :] (transposed into a stack tile)
//   backward dW += xᵀ·dy        a(r, t) = x[t, r],   B row t = dy[t, :]  (rows in chunks kept in L2)
// Each output element is accumulated over t in order, so results do not depend on the row split.
// The band / strip walk, Wᵀ and the entry bodies are kernels/linear_driver.inc, shared with the
// other ISA. No Eigen here (ODR rule); everything has internal linkage except the entry points.
#include <immintrin.h>

#include <array>
#include <cstdint>
#include <utility>

#include "kernels/linear_simd.h"

namespace matgat::detail {
namespace {

constexpr int kMaxR = 6, kMaxNV = 4, kLanes = 16;

inline __mmask16 lane_mask(int32_t n) { return n >= kLanes ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

#include "kernels/tile_acc_avx512.inc"  // the masked tile's accumulator init and store, a 16 x 16 transpose

// c[r, 0 .. ncols) (op)= Σ_t a[r*lda_r + t*lda_t] * b[t*ldb + 0 .. ncols), ncols <= NV*16
// (its loops unrolled by pragma: without them GCC 12 stored all R x NV accumulators to the stack
// every step, which ran the narrow layers at a third of the full tiles' rate; session 24)
template <int R, int NV>
void tile(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb, int32_t T,
          int32_t ncols, bool accumulate, const float* bias) {
  const __mmask16 last = lane_mask(ncols - (NV - 1) * kLanes);
  __m512 acc[R][NV];
  tile_acc_init(acc, c, ldc, accumulate, bias, last);
  for (int32_t t = 0; t < T; ++t) {
    __m512 bv[NV];
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v)
      bv[v] = _mm512_maskz_loadu_ps(v == NV - 1 ? last : __mmask16(0xFFFF), b + t * ldb + v * kLanes);
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const __m512 av = _mm512_set1_ps(a[r * lda_r + t * lda_t]);
      #pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
    }
  }
  tile_acc_store(c, ldc, acc, last);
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

template <int R>
TileFn tile_of_height(int32_t ncols) {
  if (ncols == kMaxNV * kLanes) return tile_rx64<R>;
  switch ((ncols + kLanes - 1) / kLanes) {
    case 1: return tile<R, 1>;
    case 2: return tile<R, 2>;
    case 3: return tile<R, 3>;
    default: return tile<R, 4>;
  }
}

// dst[c * ldd + r] = src[r * lds + c] for a 16 x 16 block: 32-bit, 64-bit, then two 128-bit lane
// interleaving stages in registers
void transpose_block(float* dst, int64_t ldd, const float* src, int64_t lds) {
  __m512 r[16];
  for (int i = 0; i < 16; ++i) r[i] = _mm512_loadu_ps(src + i * lds);
  transpose16_in_registers(r);
  for (int i = 0; i < 16; ++i) _mm512_storeu_ps(dst + i * ldd, r[i]);
}

// Narrow products (N <= 16 columns: the value head's N = 1, a policy head's N = 9, their dW) in
// blocks of 16 rows held transposed: lane l of acc[n] is element (r0 + l, n), so a step t costs
// N FMAs for 16 rows where a row tile spends one 16-lane FMA per row for its N useful lanes. Each
// element still starts from c / bias / 0 and takes fma(a[r, t], b[t, n], .) for t ascending: the
// tiles' bits. Column t of a over the block: one load when rows are contiguous (lda_r == 1, the
// dW product), else from 16 x 16 blocks of a transposed on the stack (the forward).
template <int NC>
void narrow_block(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
                  int32_t T, bool accumulate, const float* bias) {
  const __m512i rows = _mm512_mullo_epi32(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                                          _mm512_set1_epi32(int32_t(ldc)));  // (16) row offsets in c
  __m512 acc[NC];
  #pragma GCC unroll 16
  for (int n = 0; n < NC; ++n)
    acc[n] = accumulate ? _mm512_i32gather_ps(rows, c + n, 4)
                        : (bias ? _mm512_set1_ps(bias[n]) : _mm512_setzero_ps());
  const auto step = [&](__m512 col, int32_t t) {
    #pragma GCC unroll 16
    for (int n = 0; n < NC; ++n) acc[n] = _mm512_fmadd_ps(col, _mm512_set1_ps(b[t * ldb + n]), acc[n]);
  };
  if (lda_r == 1) {
    for (int32_t t = 0; t < T; ++t) step(_mm512_loadu_ps(a + t * lda_t), t);
  } else {
    alignas(64) float at[kLanes][kLanes];  // (t, row) of one 16 x 16 block of a
    for (int32_t t0 = 0; t0 < T; t0 += kLanes) {
      const int32_t nt = T - t0 < kLanes ? T - t0 : kLanes;
      if (nt == kLanes && lda_t == 1) {
        transpose_block(&at[0][0], kLanes, a + t0, lda_r);
      } else {
        for (int32_t l = 0; l < kLanes; ++l)
          for (int32_t k = 0; k < nt; ++k) at[k][l] = a[l * lda_r + (t0 + k) * lda_t];
      }
      for (int32_t k = 0; k < nt; ++k) step(_mm512_load_ps(at[k]), t0 + k);
    }
  }
  #pragma GCC unroll 16
  for (int n = 0; n < NC; ++n) _mm512_i32scatter_ps(c + n, rows, acc[n], 4);
}

using NarrowFn = void (*)(float*, int64_t, const float*, int64_t, int64_t, const float*, int64_t, int32_t, bool,
                          const float*);
template <int... NC>
constexpr std::array<NarrowFn, sizeof...(NC)> narrow_table(std::integer_sequence<int, NC...>) {
  return {narrow_block<NC + 1>...};
}

// the 16-row blocks of a product with N <= 16 columns; returns the rows taken (a multiple of 16)
int32_t narrow_rows(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
                    int32_t rows, int32_t T, int32_t N, bool accumulate, const float* bias) {
  static constexpr auto kTable = narrow_table(std::make_integer_sequence<int, kLanes>{});
  const int32_t blocks = rows / kLanes;
  for (int32_t i = 0; i < blocks; ++i)
    kTable[N - 1](c + i * kLanes * ldc, ldc, a + i * kLanes * lda_r, lda_r, lda_t, b, ldb, T, accumulate, bias);
  return blocks * kLanes;
}

#include "kernels/linear_driver.inc"

// The backward of a 64-wide layer (K <= 128), backward_by_chunks with groups of kBandGroupRows
// rows: a group's dx by the tiles, then its dW and db by bands of kMaxR rows, each band's dy
// rows in registers and every dW row read and written in L1, so x streams from memory once at a
// steady rate under the FMAs. (The 256-row chunks' dW by 6-row strips of dW took a chunk's x from
// memory in the first of its 11 strips, the FMAs idling on it, and the rest from L2; bands
// interleaved with dx row by row ran slower than either product alone.) Each dW and db element
// still takes fma / add over t ascending from its value: the same bits as linear_backward_rows.
constexpr int32_t kBandMaxWeights = 128 * 64;  // dW kept in L1 (32 KiB) across the bands
constexpr int32_t kBandGroupRows = 1536;       // rows of dy per group (384 KiB at N = 64: in L2)

#define MATGAT_DY_ROW(r)                                                                           \
  __m512 d##r##0, d##r##1, d##r##2, d##r##3;                                                       \
  if constexpr (R > r) {                                                                           \
    d##r##0 = _mm512_loadu_ps(dy + r * 64), d##r##1 = _mm512_loadu_ps(dy + r * 64 + 16);          \
    d##r##2 = _mm512_loadu_ps(dy + r * 64 + 32), d##r##3 = _mm512_loadu_ps(dy + r * 64 + 48);     \
  }
#define MATGAT_DW_FMA(r)                                  \
  if constexpr (R > r) {                                  \
    const __m512 av = _mm512_set1_ps(x[r * K + k]);       \
    w0 = _mm512_fmadd_ps(av, d##r##0, w0);                \
    w1 = _mm512_fmadd_ps(av, d##r##1, w1);                \
    w2 = _mm512_fmadd_ps(av, d##r##2, w2);                \
    w3 = _mm512_fmadd_ps(av, d##r##3, w3);                \
  }

// dW[k, :] += Σ_r x[r, k]·dy[r, :] over the band's R rows, r ascending. dW (K, 64), x (R, K), dy (R, 64)
template <int R>
void dw_band64(float* dW, const float* x, int32_t K, const float* dy) {
  MATGAT_DY_ROW(0) MATGAT_DY_ROW(1) MATGAT_DY_ROW(2) MATGAT_DY_ROW(3) MATGAT_DY_ROW(4) MATGAT_DY_ROW(5)
  for (int32_t k = 0; k < K; ++k) {
    float* w = dW + int64_t(k) * 64;
    __m512 w0 = _mm512_loadu_ps(w), w1 = _mm512_loadu_ps(w + 16), w2 = _mm512_loadu_ps(w + 32),
           w3 = _mm512_loadu_ps(w + 48);
    MATGAT_DW_FMA(0) MATGAT_DW_FMA(1) MATGAT_DW_FMA(2) MATGAT_DW_FMA(3) MATGAT_DW_FMA(4) MATGAT_DW_FMA(5)
    _mm512_storeu_ps(w, w0), _mm512_storeu_ps(w + 16, w1), _mm512_storeu_ps(w + 32, w2), _mm512_storeu_ps(w + 48, w3);
  }
}
#undef MATGAT_DY_ROW
#undef MATGAT_DW_FMA

using DwBandFn = void (*)(float*, const float*, int32_t, const float*);
constexpr DwBandFn kDwBand[kMaxR + 1] = {nullptr,       dw_band64<1>, dw_band64<2>, dw_band64<3>,
                                         dw_band64<4>,  dw_band64<5>, dw_band64<6>};

// The bands fetch the x and dy rows of the band two ahead (linear_driver.inc prefetch_rows): past
// L2 the bands' loads of x otherwise wait on memory at each band's start (harness, dW + db alone
// at M86400: N36 2.83-3.04 -> 2.07-2.10 ms, N64 3.66-3.69 -> 3.25-3.29; one band ahead or four
// measured no better). Only for calls of more than one group: at the model's 256-row chunks and
// at M864, in L2, the prefetches cost 1.5%.
inline bool prefetch_bands(int32_t r0, int32_t r1) { return r1 - r0 > kBandGroupRows; }
// the x (kMaxR, K) and dy (kMaxR, N) rows of a band into L1
inline void prefetch_band(const float* x, int32_t K, const float* dy, int32_t N) {
  prefetch_rows(x, kMaxR, K);
  prefetch_rows(dy, kMaxR, N);
}

// A group's dW (K, 64) and db (64) by bands of its T rows (x (T, K), dy (T, 64)): db in four
// accumulators across the bands
template <bool kPrefetch>
void dw_db_by_bands(float* dW, float* db, const float* x, const float* dy, int32_t K, int32_t, int32_t T) {
  __m512 acc[4];
  for (int v = 0; v < 4; ++v) acc[v] = db ? _mm512_loadu_ps(db + v * kLanes) : _mm512_setzero_ps();
  for (int32_t t0 = 0; t0 < T; t0 += kMaxR) {
    const int R = T - t0 < kMaxR ? T - t0 : kMaxR;
    const float* dyb = dy + int64_t(t0) * 64;  // (R, 64)
    if (kPrefetch && t0 + kPrefetchRows < T)
      prefetch_band(x + int64_t(t0 + kPrefetchRows) * K, K, dyb + kPrefetchRows * 64, 64);
    if (dW) kDwBand[R](dW, x + int64_t(t0) * K, K, dyb);
    if (db)
      for (int r = 0; r < R; ++r)
        for (int v = 0; v < 4; ++v) acc[v] = _mm512_add_ps(acc[v], _mm512_loadu_ps(dyb + r * 64 + v * kLanes));
  }
  if (db)
    for (int v = 0; v < 4; ++v) _mm512_storeu_ps(db + v * kLanes, acc[v]);
}

// The backward of a narrow layer (16 < N < 64, K <= 64: the action heads, N = 36 at 27m_vs_30m,
// 18 at MMM2), the same groups with dW held transposed: dWᵀ[n, :] += dy[t, n]·x[t, :] takes x's
// 64-wide rows as its vectors, so every FMA uses its 16 lanes (dW's N-wide strips use 36 of 48
// at N = 36) and x streams once. fma(x, dy, w) = fma(dy, x, w) exactly, so each element still
// takes the tiles' fma over t ascending from its value: the same bits. dWᵀ (N, 64) stays in L1.
constexpr int32_t kNarrowBandMaxK = 64;
// fewer rows keep the strips: dW's two transposes cost ~0.1-0.3 us a call (harness, M3: N1 0.13
// -> 0.23 us, N36 0.49 -> 0.78; M27 about even; M85 N36 4.72 -> 4.27)
constexpr int32_t kNarrowBandMinRows = 48;

// dWᵀ[n, 0 .. K) += Σ_r dy[r, n]·x[r, 0 .. K) over the band's R rows, r ascending, for n < N.
// dwt (N, 64), x (R, K), dy (R, N); KV = ceil(K / 16) vectors, the last one masked
template <int R, int KV>
void dwt_band(float* dwt, const float* x, int32_t K, const float* dy, int32_t N) {
  const __mmask16 last = lane_mask(K - (KV - 1) * kLanes);
  __m512 xr[R][KV];
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 4
    for (int v = 0; v < KV; ++v)
      xr[r][v] = _mm512_maskz_loadu_ps(v == KV - 1 ? last : __mmask16(0xFFFF), x + r * K + v * kLanes);
  for (int32_t n = 0; n < N; ++n) {
    float* w = dwt + n * kNarrowBandMaxK;
    __m512 acc[KV];
    #pragma GCC unroll 4
    for (int v = 0; v < KV; ++v) acc[v] = _mm512_maskz_loadu_ps(v == KV - 1 ? last : __mmask16(0xFFFF), w + v * kLanes);
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const __m512 dv = _mm512_set1_ps(dy[r * N + n]);
      #pragma GCC unroll 4
      for (int v = 0; v < KV; ++v) acc[v] = _mm512_fmadd_ps(dv, xr[r][v], acc[v]);
    }
    #pragma GCC unroll 4
    for (int v = 0; v < KV; ++v) _mm512_mask_storeu_ps(w + v * kLanes, v == KV - 1 ? last : __mmask16(0xFFFF), acc[v]);
  }
}

using DwtBandFn = void (*)(float*, const float*, int32_t, const float*, int32_t);
template <int KV>
constexpr std::array<DwtBandFn, kMaxR + 1> dwt_band_row() {
  return {nullptr, dwt_band<1, KV>, dwt_band<2, KV>, dwt_band<3, KV>, dwt_band<4, KV>, dwt_band<5, KV>, dwt_band<6, KV>};
}
constexpr std::array<DwtBandFn, kMaxR + 1> kDwtBand[4] = {dwt_band_row<1>(), dwt_band_row<2>(), dwt_band_row<3>(),
                                                          dwt_band_row<4>()};

// A group's dWᵀ (N, 64) and db (N) by bands of its T rows (x (T, K), dy (T, N)): db in
// ceil(N / 16) masked accumulators across the bands, each column's adds over t ascending
template <bool kPrefetch>
void dwt_db_by_bands(float* dwt, float* db, const float* x, const float* dy, int32_t K, int32_t N, int32_t T) {
  const int NV = (N + kLanes - 1) / kLanes;
  __m512 acc[4];
  for (int v = 0; v < NV; ++v) acc[v] = db ? _mm512_maskz_loadu_ps(lane_mask(N - v * kLanes), db + v * kLanes)
                                           : _mm512_setzero_ps();
  const auto& band = kDwtBand[(K + kLanes - 1) / kLanes - 1];
  for (int32_t t0 = 0; t0 < T; t0 += kMaxR) {
    const int R = T - t0 < kMaxR ? T - t0 : kMaxR;
    const float* dyb = dy + int64_t(t0) * N;  // (R, N)
    if (kPrefetch && t0 + kPrefetchRows < T)
      prefetch_band(x + int64_t(t0 + kPrefetchRows) * K, K, dy + int64_t(t0 + kPrefetchRows) * N, N);
    if (dwt) band[R](dwt, x + int64_t(t0) * K, K, dyb, N);
    if (db)
      for (int r = 0; r < R; ++r)
        for (int v = 0; v < NV; ++v)
          acc[v] = _mm512_add_ps(acc[v], _mm512_maskz_loadu_ps(lane_mask(N - v * kLanes), dyb + r * N + v * kLanes));
  }
  if (db)
    for (int v = 0; v < NV; ++v) _mm512_mask_storeu_ps(db + v * kLanes, lane_mask(N - v * kLanes), acc[v]);
}

// the narrow backward: dW (K, N) into dWᵀ on the stack, the groups, dWᵀ back (exact copies)
void backward_narrow_by_bands(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W,
                              int32_t K, int32_t N, int32_t r0, int32_t r1, bool set_dx) {
  alignas(64) float dwt[64 * kNarrowBandMaxK];  // (N, 64)
  if (dW) transpose_matrix(dwt, kNarrowBandMaxK, dW, N, K, N);
  const bool pf = prefetch_bands(r0, r1);
  backward_by_chunks(dx, dW ? dwt : nullptr, db, dy, x, W, K, N, r0, r1, set_dx, kBandGroupRows,
                     pf ? dwt_db_by_bands<true> : dwt_db_by_bands<false>, pf);
  if (dW) transpose_matrix(dW, N, dwt, kNarrowBandMaxK, N, K);
}

}  // namespace

void linear_forward_avx512(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                           int32_t r1) {
  linear_forward_rows(y, x, W, b, K, N, r0, r1);
}

void linear_backward_avx512(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W,
                            int32_t K, int32_t N, int32_t r0, int32_t r1, bool set_dx) {
  if (N == 64 && int64_t(K) * N <= kBandMaxWeights)
    return backward_by_chunks(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx, kBandGroupRows,
                              prefetch_bands(r0, r1) ? dw_db_by_bands<true> : dw_db_by_bands<false>,
                              prefetch_bands(r0, r1));
  if (N < 64 && K <= kNarrowBandMaxK && r1 - r0 >= kNarrowBandMinRows)
    return backward_narrow_by_bands(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx);
  linear_backward_rows(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx);
}

}  // namespace matgat::detail
