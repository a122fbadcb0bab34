// AVX512-BF16 linear: inputs rounded to bf16 (round to nearest even, vcvtne2ps2bf16), products
// summed in fp32 by vdpbf16ps, which adds a[2i]·b[2i] + a[2i+1]·b[2i+1] into fp32 lane i. So every
// product takes its reduction index in pairs:
//   forward  y  = x·W + b    pairs along k: x rows converted per 6-row band, W packed (K/2, N16)
//   backward dx  = dy·Wᵀ     pairs along n: dy rows converted per band, Wᵀ packed (N/2, K16)
//   backward dW += xᵀ·dy     pairs along m: rows 2i, 2i+1 of x and of dy interleaved per chunk, or
//                            per band of 6 pairs in registers (dw_band: the narrow layers' dWᵀ, and
//                            the 64-wide layers' calls that stream)
// In-cache backward calls at K = 64 with dx and dW (backward_fused64, backward_fused_t) read dy once:
// dx's band conversion also gives dW its dy row pairs and db its chunk sums.
// db is summed in fp32 from dy as it is packed. A word of a packed buffer (uint32) holds one pair,
// the lower bf16 the even index. Odd K / N / row counts pair their last element with a zero.
// Tiles: R <= 6 rows x NV <= 4 vectors of 16 fp32 accumulators, the register tile of the fp32
// micro-kernel (linear_avx512.cpp) with half its steps (tile64: the same at 64 columns with fixed
// strides); widths with a short tail forward by 8-row bands (tail_band; 16 rows at N = 17-20:
// tail_band16). Rows 64 wide are converted by one unmasked pass a band (rows64_to_words). Built with -mavx512bf16:
// each entry point first calls require_avx512_bf16 (core/cpu.cpp, baseline code), which throws on any
// other CPU, so no instruction of this file runs there. It includes declarations only (no inline code shared with
// other translation units: the ODR rule of the ISA files).
#include <immintrin.h>

#include <cstdint>

#include "core/cpu.h"
#include "kernels/dense.h"

namespace matgat {
namespace {

constexpr int kMaxR = 6, kMaxNV = 4, kLanes = 16;
constexpr int32_t kPairRows = 128;  // rows of x and dy per dW chunk: 64 pairs, 2 x 32 KiB at width 64

inline __mmask16 lane_mask(int32_t n) {
  return n >= kLanes ? __mmask16(0xFFFF) : n <= 0 ? __mmask16(0) : __mmask16((1u << n) - 1u);
}
inline int32_t round16(int32_t n) { return (n + kLanes - 1) / kLanes * kLanes; }
inline int32_t pairs(int32_t n) { return (n + 1) / 2; }

#include "kernels/tile_acc_avx512.inc"  // the masked tile's accumulator init and store, a 16 x 16 transpose

// Rows a backward group's dx and then its dW take together: its dy (<= 384 KiB) is read from L2 the
// second time. A multiple of kPairRows, so dW pairs the same rows as one pass over [r0, r1) would.
constexpr int32_t kGroupRows = 12 * kPairRows;
// Backward calls over more than one group stream from memory: they fetch the rows two bands ahead
// (the fp32 backward's rule, linear_avx512.cpp; in L2 the hints cost more than they save). The
// forward does not: at M86400 its prefetches measured 0.96x
constexpr int32_t kPrefetchRows = 2 * kMaxR;
inline bool streams(int32_t r0, int32_t r1) { return r1 - r0 > kGroupRows; }
inline void prefetch_rows(const float* p, int32_t floats) {
  for (int32_t i = 0; i < floats; i += kLanes) _mm_prefetch(reinterpret_cast<const char*>(p + i), _MM_HINT_T0);
}

// 32 bf16 words from two vectors of 16 floats: lo's in the lower half
inline __m512i to_bf16(__m512 lo, __m512 hi) { return (__m512i)_mm512_cvtne2ps_pbh(hi, lo); }

// 16 pair words (a[i], b[i]) from two vectors of 16 floats
inline __m512i interleave_bf16(__m512 a, __m512 b) {
  const __m512i idx = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5,
                                       20, 4, 19, 3, 18, 2, 17, 1, 16, 0);  // word 2i <- a[i], 2i+1 <- b[i]
  return _mm512_permutexvar_epi16(idx, to_bf16(a, b));
}

// dst (pairs(n) words) = the n floats of src in bf16, a zero after an odd last one
void row_to_pairs(uint32_t* dst, const float* src, int32_t n) {
  for (int32_t i = 0; i < n; i += 2 * kLanes) {
    const __m512 lo = _mm512_maskz_loadu_ps(lane_mask(n - i), src + i);
    const __m512 hi = _mm512_maskz_loadu_ps(lane_mask(n - i - kLanes), src + i + kLanes);
    _mm512_mask_storeu_epi32(dst + i / 2, lane_mask(pairs(n - i)), to_bf16(lo, hi));
  }
}

// band (rows, ld) = each of `rows` rows of src (rows, n) by row_to_pairs, NC = ceil(n / 32) conversions
// a row with the masks set once (the per-row calls' loop and masks cost ~15% of the N36 dx)
template <int NC>
void band_rows_to_pairs(uint32_t* band, int32_t ld, const float* src, int32_t n, int rows) {
  __mmask16 lo[NC], hi[NC], st[NC];
  #pragma GCC unroll 4
  for (int i = 0; i < NC; ++i)
    lo[i] = lane_mask(n - 32 * i), hi[i] = lane_mask(n - 32 * i - kLanes), st[i] = lane_mask(pairs(n - 32 * i));
  for (int r = 0; r < rows; ++r) {
    const float* a = src + int64_t(r) * n;
    #pragma GCC unroll 4
    for (int i = 0; i < NC; ++i)
      _mm512_mask_storeu_epi32(band + r * ld + 16 * i, st[i],
                               to_bf16(_mm512_maskz_loadu_ps(lo[i], a + 32 * i),
                                       _mm512_maskz_loadu_ps(hi[i], a + 32 * i + kLanes)));
  }
}
inline void convert_band(uint32_t* band, int32_t ld, const float* src, int32_t n, int rows) {
  switch ((n + 31) / 32) {
    case 1: return band_rows_to_pairs<1>(band, ld, src, n, rows);
    case 2: return band_rows_to_pairs<2>(band, ld, src, n, rows);
    case 3: return band_rows_to_pairs<3>(band, ld, src, n, rows);
    default: return band_rows_to_pairs<4>(band, ld, src, n, rows);
  }
}

// c[r, 0 .. ncols) (op)= Σ_p dot2(a[r*lda_r + p*lda_p], b[p*ldb + 0 .. ncols)) over P pair steps
// (a, b in pair words; b rows padded with zeros to NV*16 columns, so its loads are whole)
template <int R, int NV>
void tile(float* c, int64_t ldc, const uint32_t* a, int64_t lda_r, int64_t lda_p, const uint32_t* b, int64_t ldb,
          int32_t P, int32_t ncols, bool accumulate, const float* bias) {
  const __mmask16 last = lane_mask(ncols - (NV - 1) * kLanes);
  __m512 acc[R][NV];
  tile_acc_init(acc, c, ldc, accumulate, bias, last);
  for (int32_t p = 0; p < P; ++p) {
    __m512bh bv[NV];
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) bv[v] = (__m512bh)_mm512_loadu_si512(b + p * ldb + v * kLanes);
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const __m512bh av = (__m512bh)_mm512_set1_epi32(int32_t(a[r * lda_r + p * lda_p]));
      #pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], av, bv[v]);
    }
  }
  tile_acc_store(c, ldc, acc, last);
}

using Bf16TileFn = void (*)(float*, int64_t, const uint32_t*, int64_t, int64_t, const uint32_t*, int64_t, int32_t,
                            int32_t, bool, const float*);

template <int R>
Bf16TileFn tile_of_height(int32_t ncols) {
  switch ((ncols + kLanes - 1) / kLanes) {
    case 1: return tile<R, 1>;
    case 2: return tile<R, 2>;
    case 3: return tile<R, 3>;
    default: return tile<R, 4>;
  }
}

Bf16TileFn tile_for(int r, int32_t ncols) {
  switch (r) {
    case 1: return tile_of_height<1>(ncols);
    case 2: return tile_of_height<2>(ncols);
    case 3: return tile_of_height<3>(ncols);
    case 4: return tile_of_height<4>(ncols);
    case 5: return tile_of_height<5>(ncols);
    default: return tile_of_height<6>(ncols);
  }
}

// the column strips of rows' (r rows of a) product: C[r, N] (op)= A·B over P pair steps
void strips(float* c, int64_t ldc, const uint32_t* a, int64_t lda_r, int64_t lda_p, const uint32_t* b, int64_t ldb,
            int r, int32_t P, int32_t N, bool accumulate, const float* bias) {
  constexpr int32_t kStrip = kMaxNV * kLanes;
  for (int32_t n0 = 0; n0 < N; n0 += kStrip) {
    const int32_t ncols = N - n0 < kStrip ? N - n0 : kStrip;
    tile_for(r, ncols)(c + n0, ldc, a, lda_r, lda_p, b + n0, ldb, P, ncols, accumulate, bias ? bias + n0 : nullptr);
  }
}

// The 64-wide output's tile (N = 64: the forward of the 64-wide layers, dx at K = 64) with its strides
// compile-time constants: c (R, 64), a (R, kBandLd) pair words, b (P, 64). tile<R, 4>'s arithmetic in
// its order (the same bits) without its runtime address set-up per tile.
constexpr int32_t kBandLd = kLinearBf16MaxDim / 2;
template <int R>
void tile64(float* c, const uint32_t* a, const uint32_t* b, int32_t P, bool accumulate, const float* bias) {
  constexpr int NV = kMaxNV;
  __m512 acc[R][NV];
  tile_acc_init(acc, c, 64, accumulate, bias, __mmask16(0xFFFF));
  for (int32_t p = 0; p < P; ++p) {
    __m512bh bv[NV];
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) bv[v] = (__m512bh)_mm512_loadu_si512(b + p * 64 + v * kLanes);
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const __m512bh av = (__m512bh)_mm512_set1_epi32(int32_t(a[r * kBandLd + p]));
      #pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], av, bv[v]);
    }
  }
  tile_acc_store(c, 64, acc, __mmask16(0xFFFF));
}
using Tile64Fn = void (*)(float*, const uint32_t*, const uint32_t*, int32_t, bool, const float*);
constexpr Tile64Fn kTile64[kMaxR + 1] = {nullptr, tile64<1>, tile64<2>, tile64<3>, tile64<4>, tile64<5>, tile64<6>};

// band (R, ld) = R rows of x (R, 64) in bf16 words, unmasked (64-wide rows: no masks, no per-row calls)
template <int R>
inline void rows64_to_words(uint32_t* band, int32_t ld, const float* x) {
  #pragma GCC unroll 16
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 2
    for (int h = 0; h < 2; ++h)
      _mm512_storeu_si512(band + r * ld + h * kLanes,
                          to_bf16(_mm512_loadu_ps(x + r * 64 + 32 * h), _mm512_loadu_ps(x + r * 64 + 32 * h + kLanes)));
}

// C (rows, N) (op)= A·Bᵀ-pairs where A's rows are fp32 (rows, T) converted per band of kMaxR rows
// into pair words on the stack; B (pairs(T), round16(N)) packed
// by_rows: the band converted by row_to_pairs calls (the forward's x: convert_band measured there at
// M86400 2.2x slower, 1,265 -> 2,811-3,095 us at N36, 1,863 -> 3,885-4,057 at N64, cause not found;
// for dx's dy it gains 6%)
void gemm_rows(float* c, const float* a, const uint32_t* b, int32_t rows, int32_t T, int32_t N, bool accumulate,
               const float* bias, bool prefetch, bool by_rows) {
  const int32_t P = pairs(T), ldb = round16(N);
  alignas(64) uint32_t band[kMaxR * kLinearBf16MaxDim / 2];  // (R, P)
  for (int32_t r0 = 0; r0 < rows; r0 += kMaxR) {
    const int r = rows - r0 < kMaxR ? rows - r0 : kMaxR;
    if (prefetch && r0 + kPrefetchRows + kMaxR <= rows) {
      prefetch_rows(a + int64_t(r0 + kPrefetchRows) * T, kMaxR * T);
      if (accumulate) prefetch_rows(c + int64_t(r0 + kPrefetchRows) * N, kMaxR * N);
    }
    const int32_t ld = N == 64 ? kBandLd : P;
    if (by_rows)
      for (int i = 0; i < r; ++i) row_to_pairs(band + i * ld, a + int64_t(r0 + i) * T, T);
    else if (T == 64 && r == kMaxR)
      rows64_to_words<kMaxR>(band, ld, a + int64_t(r0) * T);
    else
      convert_band(band, ld, a + int64_t(r0) * T, T, r);
    if (N == 64) {
      kTile64[r](c + int64_t(r0) * N, band, b, P, accumulate, bias);
      continue;
    }
    strips(c + int64_t(r0) * N, N, band, P, 1, b, ldb, r, P, N, accumulate, bias);
  }
}

// out (pairs(T), ld) = rows (2i, 2i+1) of src (T, n) interleaved, a zero row after an odd last;
// columns n .. ld zero. db (n) += Σ_t src[t, :] in fp32 when given
void rows_to_pairs(uint32_t* out, int32_t ld, float* db, const float* src, int32_t T, int32_t n,
                   bool prefetch = false) {
  for (int32_t j = 0; j < ld; j += kLanes) {
    const __mmask16 m = lane_mask(n - j);
    __m512 s = _mm512_setzero_ps();
    for (int32_t t = 0; t < T; t += 2) {
      if (prefetch && j == 0 && t + 2 * kPrefetchRows + 2 <= T) prefetch_rows(src + int64_t(t + 2 * kPrefetchRows) * n, 2 * n);
      const __m512 a = _mm512_maskz_loadu_ps(m, src + int64_t(t) * n + j);
      const __m512 b = t + 1 < T ? _mm512_maskz_loadu_ps(m, src + int64_t(t + 1) * n + j) : _mm512_setzero_ps();
      _mm512_storeu_si512(out + int64_t(t / 2) * ld + j, interleave_bf16(a, b));
      if (db) s = _mm512_add_ps(s, _mm512_add_ps(a, b));
    }
    if (db) _mm512_mask_storeu_ps(db + j, m, _mm512_add_ps(_mm512_maskz_loadu_ps(m, db + j), s));
  }
}

// Wp (pairs(K), round16(N)): word (p, n) = (W[2p, n], W[2p+1, n]); zeros past K and N
void pack(uint32_t* Wp, const float* W, int32_t K, int32_t N) { rows_to_pairs(Wp, round16(N), nullptr, W, K, N); }

// Wtp (pairs(N), round16(K)): word (p, k) = (W[k, 2p], W[k, 2p+1]); zeros past N and K
void pack_t(uint32_t* Wtp, const float* W, int32_t K, int32_t N) {
  const int32_t ld = round16(K);
  alignas(64) uint32_t row[kLinearBf16MaxDim / 2];  // (pairs(N)) of one W row
  for (int32_t p = 0; p < pairs(N); ++p)
    for (int32_t k = K; k < ld; ++k) Wtp[int64_t(p) * ld + k] = 0;
  for (int32_t k = 0; k < K; ++k) {
    row_to_pairs(row, W + int64_t(k) * N, N);
    for (int32_t p = 0; p < pairs(N); ++p) Wtp[int64_t(p) * ld + k] = row[p];
  }
}

// The forward of layers with a short tail, N = 16·FV + tw (FV 1-2, tw 1-4: the action heads, N = 36
// at 27m_vs_30m, 18 at MMM2), by bands of 8 rows: the FV full vectors in 8 x FV accumulators, the
// tail's 8 x tw outputs in two vectors of 4 rows x 4 lanes (lane 4g + j: row g, column 16·FV + j),
// their multipliers the rows' broadcasts blended by fours, W's tail pairs broadcast by 128 bits.
// Every vdpbf16ps then fills its 16 lanes where tile<6, 3> fills 36 of 48 at N = 36. Each element
// still takes its pairs in order from the bias: the same bits as the strips.
constexpr int kTailRows = 8;
inline bool tailed(int32_t N) { return N > kLanes && N <= 2 * kLanes + 4 && N % kLanes >= 1 && N % kLanes <= 4; }

// y (8, N) = bias + Σ_p dot2(a[r * lda + p], Wp row p) over P pair steps; a (8, lda) pair words
template <int FV>
void tail_band(float* y, int32_t N, const uint32_t* a, int32_t lda, const uint32_t* Wp, int32_t ldb, int32_t P,
               const float* bias) {
  const __mmask16 tail = lane_mask(N - FV * kLanes);
  __m512 acc[kTailRows][FV], t0, t1;
  #pragma GCC unroll 8
  for (int r = 0; r < kTailRows; ++r)
    #pragma GCC unroll 2
    for (int v = 0; v < FV; ++v) acc[r][v] = bias ? _mm512_loadu_ps(bias + v * kLanes) : _mm512_setzero_ps();
  t0 = t1 = bias ? _mm512_broadcast_f32x4(_mm_maskz_loadu_ps(tail, bias + FV * kLanes)) : _mm512_setzero_ps();
  for (int32_t p = 0; p < P; ++p) {
    const uint32_t* wp = Wp + int64_t(p) * ldb;
    __m512bh bv[FV];
    #pragma GCC unroll 2
    for (int v = 0; v < FV; ++v) bv[v] = (__m512bh)_mm512_loadu_si512(wp + v * kLanes);
    const __m128i tw = _mm_loadu_si128(reinterpret_cast<const __m128i*>(wp + FV * kLanes));
    const __m512bh tb = (__m512bh)_mm512_broadcast_i32x4(tw);
    __m512i av[kTailRows];
    #pragma GCC unroll 8
    for (int r = 0; r < kTailRows; ++r) {
      av[r] = _mm512_set1_epi32(int32_t(a[r * lda + p]));
      #pragma GCC unroll 2
      for (int v = 0; v < FV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], (__m512bh)av[r], bv[v]);
    }
    __m512i g0 = _mm512_mask_mov_epi32(av[0], 0x00F0, av[1]), g1 = _mm512_mask_mov_epi32(av[4], 0x00F0, av[5]);
    g0 = _mm512_mask_mov_epi32(_mm512_mask_mov_epi32(g0, 0x0F00, av[2]), 0xF000, av[3]);
    g1 = _mm512_mask_mov_epi32(_mm512_mask_mov_epi32(g1, 0x0F00, av[6]), 0xF000, av[7]);
    t0 = _mm512_dpbf16_ps(t0, (__m512bh)g0, tb);
    t1 = _mm512_dpbf16_ps(t1, (__m512bh)g1, tb);
  }
  #pragma GCC unroll 8
  for (int r = 0; r < kTailRows; ++r)
    #pragma GCC unroll 2
    for (int v = 0; v < FV; ++v) _mm512_storeu_ps(y + r * N + v * kLanes, acc[r][v]);
  float* yt = y + FV * kLanes;
  _mm_mask_storeu_ps(yt, tail, _mm512_extractf32x4_ps(t0, 0));
  _mm_mask_storeu_ps(yt + N, tail, _mm512_extractf32x4_ps(t0, 1));
  _mm_mask_storeu_ps(yt + 2 * N, tail, _mm512_extractf32x4_ps(t0, 2));
  _mm_mask_storeu_ps(yt + 3 * N, tail, _mm512_extractf32x4_ps(t0, 3));
  _mm_mask_storeu_ps(yt + 4 * N, tail, _mm512_extractf32x4_ps(t1, 0));
  _mm_mask_storeu_ps(yt + 5 * N, tail, _mm512_extractf32x4_ps(t1, 1));
  _mm_mask_storeu_ps(yt + 6 * N, tail, _mm512_extractf32x4_ps(t1, 2));
  _mm_mask_storeu_ps(yt + 7 * N, tail, _mm512_extractf32x4_ps(t1, 3));
}

// The forward of N = 17-20 (FV 1: MMM2's head, N = 18) by bands of 16 rows: the full vector in 16
// accumulators, the tail's 16 x tw outputs in TL vectors of 16 / TL rows x TL lanes (lane TL·i + j:
// the vector's row i, column 16 + j; TL = 2 for tw <= 2, else 4), their multipliers the rows'
// broadcasts blended by TL lanes, W's tail pairs broadcast by TL words. 16 + TL accumulator chains:
// tail_band<1>'s 8 + 2 left vdpbf16ps's latency unhidden (6 cycles at two a cycle need 12), and at
// N = 18 its tail filled 2 of each 4 lanes. Each element still takes its pairs in order from the bias.
constexpr int kWideTailRows = 16;
// a (16, kBandLd) pair words: a compile-time stride, so the 16 rows' broadcasts need no index registers
template <int TL>
void tail_band16(float* y, int32_t N, const uint32_t* a, const uint32_t* Wp, int32_t ldb, int32_t P,
                 const float* bias) {
  constexpr int RPV = kLanes / TL, TV = kWideTailRows / RPV;  // rows a tail vector, tail vectors
  const int32_t tw = N - kLanes;
  const __mmask16 tail = lane_mask(tw);
  __m512 acc[kWideTailRows], t[TV];
  const __m512 b0 = bias ? _mm512_loadu_ps(bias) : _mm512_setzero_ps();
  const __m128 bt = bias ? _mm_maskz_loadu_ps(tail, bias + kLanes) : _mm_setzero_ps();
  const __m512 tb0 = TL == 2 ? _mm512_castpd_ps(_mm512_broadcastsd_pd(_mm_castps_pd(bt))) : _mm512_broadcast_f32x4(bt);
  #pragma GCC unroll 16
  for (int r = 0; r < kWideTailRows; ++r) acc[r] = b0;
  #pragma GCC unroll 4
  for (int v = 0; v < TV; ++v) t[v] = tb0;
  for (int32_t p = 0; p < P; ++p) {
    const uint32_t* wp = Wp + int64_t(p) * ldb;
    const __m512bh bv = (__m512bh)_mm512_loadu_si512(wp);
    __m512bh tb;
    if constexpr (TL == 2) {
      int64_t w2;
      __builtin_memcpy(&w2, wp + kLanes, sizeof w2);
      tb = (__m512bh)_mm512_set1_epi64(w2);
    } else {
      tb = (__m512bh)_mm512_broadcast_i32x4(_mm_loadu_si128(reinterpret_cast<const __m128i*>(wp + kLanes)));
    }
    #pragma GCC unroll 4
    for (int v = 0; v < TV; ++v) {
      __m512i g = _mm512_setzero_si512();
      #pragma GCC unroll 8
      for (int i = 0; i < RPV; ++i) {
        const int r = v * RPV + i;
        const __m512i av = _mm512_set1_epi32(int32_t(a[r * kBandLd + p]));
        acc[r] = _mm512_dpbf16_ps(acc[r], (__m512bh)av, bv);
        g = i == 0 ? av : _mm512_mask_mov_epi32(g, __mmask16(((1u << TL) - 1u) << (TL * i)), av);
      }
      t[v] = _mm512_dpbf16_ps(t[v], (__m512bh)g, tb);
    }
  }
  #pragma GCC unroll 16
  for (int r = 0; r < kWideTailRows; ++r) _mm512_storeu_ps(y + r * N, acc[r]);
  alignas(64) float ts[TV][kLanes];  // the tail vectors, copied out by row
  #pragma GCC unroll 4
  for (int v = 0; v < TV; ++v) _mm512_store_ps(ts[v], t[v]);
  for (int r = 0; r < kWideTailRows; ++r)
    for (int j = 0; j < tw; ++j) y[r * N + kLanes + j] = ts[r / RPV][TL * (r % RPV) + j];
}

// y (rows, N) = x·W + b by tail_band's 8-row bands (x converted per band), the last rows by the strips
void forward_tailed(float* y, const float* x, const uint32_t* Wp, const float* b, int32_t rows, int32_t K, int32_t N) {
  const int32_t P = pairs(K), ldb = round16(N);
  alignas(64) uint32_t band[kWideTailRows * kLinearBf16MaxDim / 2];  // (16, P)
  const auto fn = N < 2 * kLanes ? tail_band<1> : tail_band<2>;
  int32_t r0 = 0;
  if (N < 2 * kLanes) {
    const auto fn16 = N - kLanes <= 2 ? tail_band16<2> : tail_band16<4>;
    const bool pf = rows > kGroupRows;
    for (; r0 + kWideTailRows <= rows; r0 += kWideTailRows) {
      if (pf && r0 + 2 * kWideTailRows <= rows) prefetch_rows(x + int64_t(r0 + kWideTailRows) * K, kWideTailRows * K);
      if (K == 64) rows64_to_words<kWideTailRows>(band, kBandLd, x + int64_t(r0) * K); else
      for (int i = 0; i < kWideTailRows; ++i) row_to_pairs(band + i * kBandLd, x + int64_t(r0 + i) * K, K);
      fn16(y + int64_t(r0) * N, N, band, Wp, ldb, P, b);
    }
  }
  const bool pf8 = rows > kGroupRows;
  for (; r0 + kTailRows <= rows; r0 += kTailRows) {
    if (pf8 && r0 + 2 * kTailRows <= rows) prefetch_rows(x + int64_t(r0 + kTailRows) * K, kTailRows * K);
    if (K == 64) rows64_to_words<kTailRows>(band, P, x + int64_t(r0) * K); else
    for (int i = 0; i < kTailRows; ++i) row_to_pairs(band + i * P, x + int64_t(r0 + i) * K, K);
    fn(y + int64_t(r0) * N, N, band, P, Wp, ldb, P, b);
  }
  if (r0 < rows) gemm_rows(y + int64_t(r0) * N, x + int64_t(r0) * K, Wp, rows - r0, K, N, false, b, false, true);
}

// The forward at K = N = 64 (the 64-wide layers) by tile64's 6-row bands, each converted in one
// unmasked pass (the per-row row_to_pairs calls cost ~7% in L2); its own function: inside gemm_rows
// the same pass measured 1,760 to 2,170 us at M86400 as GCC laid the loop out
__attribute__((noinline)) void forward64(float* y, const float* x, const uint32_t* Wp, const float* b, int32_t rows) {
  alignas(64) uint32_t band[kMaxR * kBandLd];  // (6, kBandLd)
  int32_t r0 = 0;
  for (; r0 + kMaxR <= rows; r0 += kMaxR) {
    rows64_to_words<kMaxR>(band, kBandLd, x + int64_t(r0) * 64);
    tile64<kMaxR>(y + int64_t(r0) * 64, band, Wp, 32, false, b);
  }
  if (r0 < rows) gemm_rows(y + int64_t(r0) * 64, x + int64_t(r0) * 64, Wp, rows - r0, 64, 64, false, b, false, true);
}

__attribute__((noinline)) void forward(float* y, const float* x, const uint32_t* Wp, const float* b, int32_t K,
                                       int32_t N, int32_t r0, int32_t r1) {
  if (tailed(N)) return forward_tailed(y + int64_t(r0) * N, x + int64_t(r0) * K, Wp, b, r1 - r0, K, N);
  if (K == 64 && N == 64) return forward64(y + int64_t(r0) * N, x + int64_t(r0) * K, Wp, b, r1 - r0);
  gemm_rows(y + int64_t(r0) * N, x + int64_t(r0) * K, Wp, r1 - r0, K, N, false, b, false, true);
}

// dst (cols, ldd) = src (rows, lds) transposed for the block's first min(rows, 16) x min(cols, 16) elements, in
// registers: masked loads (zeros past the edge), 32-bit, 64-bit and two 128-bit interleaving stages, masked stores
void transpose_16(float* dst, int64_t ldd, const float* src, int64_t lds, int32_t rows, int32_t cols) {
  __m512 r[16];
  for (int i = 0; i < 16; ++i)
    r[i] = i < rows ? _mm512_maskz_loadu_ps(lane_mask(cols), src + i * lds) : _mm512_setzero_ps();
  transpose16_in_registers(r);
  for (int i = 0; i < cols && i < 16; ++i) _mm512_mask_storeu_ps(dst + i * ldd, lane_mask(rows), r[i]);
}

// dst (cols, ldd)[c, r] = src (rows, lds)[r, c]: exact copies
void transpose_matrix(float* dst, int64_t ldd, const float* src, int64_t lds, int32_t rows, int32_t cols) {
  for (int32_t r0 = 0; r0 < rows; r0 += kLanes)
    for (int32_t c0 = 0; c0 < cols; c0 += kLanes)
      transpose_16(dst + c0 * ldd + r0, ldd, src + r0 * lds + c0, lds, rows - r0, cols - c0);
}

// dW by bands of row pairs, x streamed once at the products' pace (prefetched a band, 12 rows, ahead:
// the fp32 bands' distance in rows; two bands ahead measured 2-5% slower at M86400) and dW held in
// L1, as the fp32 backward does (linear_avx512.cpp). A band of up to kMaxR row pairs holds one
// operand's pairs in registers (kMaxR x 4 vectors), and for each output row j adds
// out[j, :] += Σ_p dot2(a pair (p, j), b pairs (p, :)):
//   64-wide layers (N = 64, K <= 128): out = dW (K, 64), a = x, b = dy;
//   narrow layers (N < 64, K <= 64: the action heads, N = 36 at 27m_vs_30m): out = dWᵀ (N, 64),
//   a = dy, b = x, so every vdpbf16ps uses its 16 lanes (dW's N-wide strips use 36 of 48 at N = 36).
// The pairs are the chunks' (rows from r0), each element takes them in order from its value, and
// dot2(a, b) = dot2(b, a) (the products are exact): the same bits as the strips. db keeps the
// strips' per-chunk sums.
constexpr int32_t kDwtMaxK = 64;
constexpr int32_t kBandRows = 2 * kMaxR;  // rows of a dW band: kMaxR pairs
// The 64-wide layers take the bands only when the rows stream from memory: in L2 (the model's chunks,
// M864) their dW row loads and stores cost ~2% against the strips' registers (bench_kernels M864
// backward 38.7 -> 39.5 us), where the narrow layers' bands gain at every size.
// Calls of fewer rows keep the strips: dW's two transposes cost ~0.12 us a call (harness N36 backward:
// M3 0.26 -> 0.38 us, M27 0.96 -> 1.05, M60 2.02 -> 1.97, M256 8.4 -> 7.6), the fp32 path's floor.
constexpr int32_t kDwtMinRows = 48;
enum class DwBands { None, Direct, Transposed };
inline DwBands dw_bands(int32_t K, int32_t N, int32_t rows, bool streaming) {
  if (N < 64 && K <= kDwtMaxK && rows >= kDwtMinRows) return DwBands::Transposed;
  return N == 64 && streaming ? DwBands::Direct : DwBands::None;
}

// out (nout, ldo) rows j += Σ_{p < R} dot2(aw[p, j], pairs of b rows 2p, 2p + 1) over the band's
// `rows` rows of b (rows, width) (an odd last row paired with zero); aw (R, lda) pair words
template <int R, int V>
void dw_band(float* out, int32_t ldo, int32_t nout, const uint32_t* aw, int32_t lda, const float* b, int32_t width,
             int32_t rows) {
  const __mmask16 last = lane_mask(width - (V - 1) * kLanes);
  __m512bh br[R][V];
  #pragma GCC unroll 8
  for (int p = 0; p < R; ++p)
    #pragma GCC unroll 4
    for (int v = 0; v < V; ++v) {
      const __mmask16 m = v == V - 1 ? last : __mmask16(0xFFFF);
      const __m512 lo = _mm512_maskz_loadu_ps(m, b + (2 * p) * width + v * kLanes);
      const __m512 hi =
          2 * p + 1 < rows ? _mm512_maskz_loadu_ps(m, b + (2 * p + 1) * width + v * kLanes) : _mm512_setzero_ps();
      br[p][v] = (__m512bh)interleave_bf16(lo, hi);
    }
  for (int32_t j = 0; j < nout; ++j) {
    float* w = out + int64_t(j) * ldo;
    __m512 acc[V];
    #pragma GCC unroll 4
    for (int v = 0; v < V; ++v) acc[v] = _mm512_maskz_loadu_ps(v == V - 1 ? last : __mmask16(0xFFFF), w + v * kLanes);
    #pragma GCC unroll 8
    for (int p = 0; p < R; ++p) {
      const __m512bh av = (__m512bh)_mm512_set1_epi32(int32_t(aw[p * lda + j]));
      #pragma GCC unroll 4
      for (int v = 0; v < V; ++v) acc[v] = _mm512_dpbf16_ps(acc[v], av, br[p][v]);
    }
    #pragma GCC unroll 4
    for (int v = 0; v < V; ++v) _mm512_mask_storeu_ps(w + v * kLanes, v == V - 1 ? last : __mmask16(0xFFFF), acc[v]);
  }
}

using DwBandFn = void (*)(float*, int32_t, int32_t, const uint32_t*, int32_t, const float*, int32_t, int32_t);
template <int V>
constexpr DwBandFn kDwBandRow[kMaxR + 1] = {nullptr,        dw_band<1, V>, dw_band<2, V>, dw_band<3, V>,
                                            dw_band<4, V>,  dw_band<5, V>, dw_band<6, V>};
constexpr const DwBandFn* kDwBand[4] = {kDwBandRow<1>, kDwBandRow<2>, kDwBandRow<3>, kDwBandRow<4>};

// aw (pairs(rows), ld) = rows 2p, 2p + 1 of src (rows, n) interleaved (zeros after an odd last row);
// s (ceil(n / 16) vectors) += each pair's sum when given, rows_to_pairs's db order
void band_to_pairs(uint32_t* aw, int32_t ld, __m512* s, const float* src, int32_t n, int32_t rows) {
  for (int32_t t = 0; t < rows; t += 2)
    for (int32_t j = 0; j < n; j += kLanes) {
      const __mmask16 m = lane_mask(n - j);
      const __m512 lo = _mm512_maskz_loadu_ps(m, src + t * n + j);
      const __m512 hi = t + 1 < rows ? _mm512_maskz_loadu_ps(m, src + (t + 1) * n + j) : _mm512_setzero_ps();
      _mm512_store_si512(aw + (t / 2) * ld + j, interleave_bf16(lo, hi));
      if (s) s[j / kLanes] = _mm512_add_ps(s[j / kLanes], _mm512_add_ps(lo, hi));
    }
}
// s += the pair sums of dy's rows (rows, n), as band_to_pairs gives them
void band_sums(__m512* s, const float* dy, int32_t n, int32_t rows) {
  for (int32_t t = 0; t < rows; t += 2)
    for (int32_t j = 0; j < n; j += kLanes) {
      const __mmask16 m = lane_mask(n - j);
      const __m512 lo = _mm512_maskz_loadu_ps(m, dy + t * n + j);
      const __m512 hi = t + 1 < rows ? _mm512_maskz_loadu_ps(m, dy + (t + 1) * n + j) : _mm512_setzero_ps();
      s[j / kLanes] = _mm512_add_ps(s[j / kLanes], _mm512_add_ps(lo, hi));
    }
}

// dW (K, N), or dWᵀ (N, kDwtMaxK) when transposed, and db (N) of rows [t0, t1) by bands of
// kBandRows rows, in chunks of kPairRows rows from t0 (db adds each chunk's sum)
void dw_db_by_bands(float* dw, float* db, const float* dy, const float* x, int32_t K, int32_t N, int32_t t0,
                    int32_t t1, bool prefetch, bool transposed) {
  const float* a = transposed ? dy : x;   // the operand broadcast from pair words
  const float* b = transposed ? x : dy;   // the operand held in registers
  const int32_t na = transposed ? N : K, nb = transposed ? K : N, ldo = transposed ? kDwtMaxK : N;
  const int32_t lda = round16(na), nv = (N + kLanes - 1) / kLanes;
  const DwBandFn* band = kDwBand[(nb + kLanes - 1) / kLanes - 1];
  alignas(64) uint32_t aw[kMaxR * kLinearBf16MaxDim];  // (kMaxR, lda) the band's pairs of a
  for (int32_t c0 = t0; c0 < t1; c0 += kPairRows) {
    const int32_t T = t1 - c0 < kPairRows ? t1 - c0 : kPairRows;
    __m512 s[kLinearBf16MaxDim / kLanes];
    for (int v = 0; v < nv; ++v) s[v] = _mm512_setzero_ps();
    for (int32_t b0 = c0; b0 < c0 + T; b0 += kBandRows) {
      const int32_t rows = c0 + T - b0 < kBandRows ? c0 + T - b0 : kBandRows;
      if (prefetch && b0 + 2 * kBandRows <= t1) {  // the next band's rows
        prefetch_rows(x + int64_t(b0 + kBandRows) * K, kBandRows * K);
        prefetch_rows(dy + int64_t(b0 + kBandRows) * N, kBandRows * N);
      }
      band_to_pairs(aw, lda, transposed && db ? s : nullptr, a + int64_t(b0) * na, na, rows);
      if (db && !transposed) band_sums(s, dy + int64_t(b0) * N, N, rows);
      band[pairs(rows)](dw, ldo, na, aw, lda, b + int64_t(b0) * nb, nb, rows);
    }
    if (db)
      for (int v = 0; v < nv; ++v) {
        const __mmask16 m = lane_mask(N - v * kLanes);
        _mm512_mask_storeu_ps(db + v * kLanes, m, _mm512_add_ps(_mm512_maskz_loadu_ps(m, db + v * kLanes), s[v]));
      }
  }
}

// dW and db of rows [t0, t1) by chunks of kPairRows rows packed in pairs (chunks from t0)
void dw_db_by_pairs(float* dW, float* db, const float* dy, const float* x, int32_t K, int32_t N, int32_t t0,
                    int32_t t1, bool prefetch) {
  const int32_t ldx = round16(K), ldy = round16(N);
  alignas(64) uint32_t xp[kPairRows / 2 * kLinearBf16MaxDim];   // (pairs(T), ldx)
  alignas(64) uint32_t dyp[kPairRows / 2 * kLinearBf16MaxDim];  // (pairs(T), ldy)
  for (; t0 < t1; t0 += kPairRows) {
    const int32_t T = t1 - t0 < kPairRows ? t1 - t0 : kPairRows;
    rows_to_pairs(dyp, ldy, db, dy + int64_t(t0) * N, T, N);
    if (!dW) continue;
    rows_to_pairs(xp, ldx, nullptr, x + int64_t(t0) * K, T, K, prefetch);
    // dW rows k in bands: a(k, p) = xp[p, k], b row p = dyp[p, :]
    for (int32_t k0 = 0; k0 < K; k0 += kMaxR) {
      const int r = K - k0 < kMaxR ? K - k0 : kMaxR;
      strips(dW + int64_t(k0) * N, N, xp + k0, 1, ldx, dyp, ldy, r, pairs(T), N, true, nullptr);
    }
  }
}

// The in-cache backward of the 64-wide layers (K = N = 64, calls of one group: the model's chunks).
// dW's conversion of x and dy to row pairs took ~18% of dW (its 64 KiB a chunk from L2: harness M864
// dW alone 19.2 us, 15.7 without it). Here dy is read once: dx's band conversion also gives dW its
// dy pairs, each the two rows' bf16 words interleaved by vpermt2w (the same rounded words as
// interleave_bf16), and db's chunk sums (rows_to_pairs's order). By sub-groups of 3 chunks (384 rows,
// whole bands of 6): dx, then dW over the sub-group's chunks with x converted per chunk by row pairs.
// Pairs, their order and db's chunk sums are those of dw_db_by_pairs: the same bits.
constexpr int32_t kSubRows = 3 * kPairRows;
inline bool fused64(int32_t K, int32_t N, const float* dx, const float* dW, bool streaming) {
  return K == 64 && N == 64 && dx && dW && !streaming;
}

// words of the pair (lo[c], hi[c]) for c = 16h .. 16h + 15, from two rows' 32 bf16 words
inline __m512i pair_words(__m512i lo, __m512i hi, int h) {
  const __m512i i0 = _mm512_set_epi16(47, 15, 46, 14, 45, 13, 44, 12, 43, 11, 42, 10, 41, 9, 40, 8, 39, 7, 38, 6, 37, 5,
                                      36, 4, 35, 3, 34, 2, 33, 1, 32, 0);
  const __m512i i1 = _mm512_add_epi16(i0, _mm512_set1_epi16(16));
  return _mm512_permutex2var_epi16(lo, h ? i1 : i0, hi);
}

// band (rows, kBandLd) = dy's rows (rows, n) in bf16 words (dx's pairs along n), dyp (pairs(rows),
// lda) their row pairs (dWᵀ's pairs along m), s (ceil(n / 16)) += each pair's sum; NC = ceil(n / 32)
template <int NC>
__attribute__((always_inline)) inline void dy_band_t(uint32_t* band, uint32_t* dyp, int32_t lda, __m512* s, const float* dy, int32_t n, int rows) {
  for (int t = 0; t < rows; t += 2) {
    const float* a = dy + t * n;
    #pragma GCC unroll 2
    for (int h = 0; h < NC; ++h) {
      const __mmask16 m0 = lane_mask(n - 32 * h), m1 = lane_mask(n - 32 * h - kLanes);
      const __m512 a0 = _mm512_maskz_loadu_ps(m0, a + 32 * h), a1 = _mm512_maskz_loadu_ps(m1, a + 32 * h + kLanes);
      const __m512 b0 = t + 1 < rows ? _mm512_maskz_loadu_ps(m0, a + n + 32 * h) : _mm512_setzero_ps();
      const __m512 b1 = t + 1 < rows ? _mm512_maskz_loadu_ps(m1, a + n + 32 * h + kLanes) : _mm512_setzero_ps();
      s[2 * h] = _mm512_add_ps(s[2 * h], _mm512_add_ps(a0, b0));
      if (32 * h + kLanes < n) s[2 * h + 1] = _mm512_add_ps(s[2 * h + 1], _mm512_add_ps(a1, b1));
      const __m512i lo = to_bf16(a0, a1), hi = to_bf16(b0, b1);
      _mm512_store_si512(band + t * kBandLd + h * kLanes, lo);
      if (t + 1 < rows) _mm512_store_si512(band + (t + 1) * kBandLd + h * kLanes, hi);
      _mm512_store_si512(dyp + (t / 2) * lda + 32 * h, pair_words(lo, hi, 0));
      if (32 * h + kLanes < lda) _mm512_store_si512(dyp + (t / 2) * lda + 32 * h + kLanes, pair_words(lo, hi, 1));
    }
  }
}

// db (n) += s (ceil(n / 16)), s zeroed
inline void flush_db_n(float* db, __m512* s, int32_t n) {
  for (int v = 0; v * kLanes < n; ++v) {
    const __mmask16 m = lane_mask(n - v * kLanes);
    if (db) _mm512_mask_storeu_ps(db + v * kLanes, m, _mm512_add_ps(_mm512_maskz_loadu_ps(m, db + v * kLanes), s[v]));
    s[v] = _mm512_setzero_ps();
  }
}

// xp (pairs(T), 64) = rows (2i, 2i+1) of x (T, 64) interleaved, unmasked (a zero row after an odd last)
inline void x_to_pairs64(uint32_t* xp, const float* x, int32_t T) {
  for (int32_t t = 0; t < T; t += 2) {
    #pragma GCC unroll 4
    for (int v = 0; v < 4; ++v) {
      const __m512 a = _mm512_loadu_ps(x + t * 64 + v * kLanes);
      const __m512 b = t + 1 < T ? _mm512_loadu_ps(x + (t + 1) * 64 + v * kLanes) : _mm512_setzero_ps();
      _mm512_store_si512(xp + (t / 2) * 64 + v * kLanes, interleave_bf16(a, b));
    }
  }
}

// A sub-group's dx (rows [s0, s0 + rows) of dy (N wide), K = 64) by tile64's bands, dy read once: its
// bf16 words for dx, its row pairs into dyp (pairs(rows), lda) for dW, db's chunk sums (flushed at
// each chunk's end: s0 is on the chunk grid); and x's row pairs (rows, 64) into xp band by band when
// xp is given. Always inlined, so that at N = 64 the masks are constants (the 64-wide path's own
// unmasked copy of this loop measured no faster: M864 N64 backward 34.5 vs 34.6 us, 4 rounds)
template <int NC>
__attribute__((always_inline)) inline void dx_by_bands_dy_once(float* dx, uint32_t* dyp, int32_t lda, uint32_t* xp, float* db, const float* dy,
                         const float* x, const uint32_t* Wtp, int32_t N, int32_t s0, int32_t rows, bool set_dx) {
  alignas(64) uint32_t band[kMaxR * kBandLd];  // (R, kBandLd) dx's band of dy words
  __m512 s[4];
  for (int v = 0; v < 4; ++v) s[v] = _mm512_setzero_ps();
  for (int32_t b0 = 0; b0 < rows; b0 += kMaxR) {
    const int r = rows - b0 < kMaxR ? rows - b0 : kMaxR;
    const float* d = dy + int64_t(s0 + b0) * N;
    const int split = kPairRows - b0 % kPairRows;  // rows to the chunk's end (even)
    if (split < r) {  // a band across a chunk's end: db takes the chunk's sum between its pairs
      dy_band_t<NC>(band, dyp + b0 / 2 * lda, lda, s, d, N, split);
      flush_db_n(db, s, N);
      dy_band_t<NC>(band + split * kBandLd, dyp + (b0 + split) / 2 * lda, lda, s, d + split * N, N, r - split);
    } else {
      dy_band_t<NC>(band, dyp + b0 / 2 * lda, lda, s, d, N, r);
    }
    if (xp) x_to_pairs64(xp + b0 / 2 * 64, x + int64_t(s0 + b0) * 64, r);
    kTile64[r](dx + int64_t(s0 + b0) * 64, band, Wtp, pairs(N), !set_dx, nullptr);
  }
  flush_db_n(db, s, N);
}

__attribute__((noinline)) void backward_fused64(float* dx, float* dW, float* db, const float* dy, const float* x,
                                                const uint32_t* Wtp, int32_t r0, int32_t r1, bool set_dx) {
  alignas(64) uint32_t dyp[kSubRows / 2 * 64];   // (192, 64) the sub-group's dy pairs
  alignas(64) uint32_t xp[kSubRows / 2 * 64];    // (192, 64) the sub-group's x pairs
  for (int32_t s0 = r0; s0 < r1; s0 += kSubRows) {
    const int32_t rows = r1 - s0 < kSubRows ? r1 - s0 : kSubRows;
    dx_by_bands_dy_once<2>(dx, dyp, 64, xp, db, dy, x, Wtp, 64, s0, rows, set_dx);
    for (int32_t c0 = 0; c0 < rows; c0 += kPairRows) {
      const int32_t T = rows - c0 < kPairRows ? rows - c0 : kPairRows;
      for (int32_t k0 = 0; k0 < 64; k0 += kMaxR) {
        const int r = 64 - k0 < kMaxR ? 64 - k0 : kMaxR;
        strips(dW + int64_t(k0) * 64, 64, xp + c0 / 2 * 64 + k0, 1, 64, dyp + c0 / 2 * 64, 64, r, pairs(T), 64, true,
               nullptr);
      }
    }
  }
}

// per group of kGroupRows rows from r0: dx by bands, then dW (dWᵀ when bands is Transposed) and db
void backward_by_groups(float* dx, float* dW, float* db, const float* dy, const float* x, const uint32_t* Wtp,
                        int32_t K, int32_t N, int32_t r0, int32_t r1, bool set_dx, DwBands bands) {
  const bool pf = streams(r0, r1);
  for (int32_t g0 = r0; g0 < r1; g0 += kGroupRows) {
    const int32_t g1 = r1 - g0 < kGroupRows ? r1 : g0 + kGroupRows;
    if (dx) gemm_rows(dx + int64_t(g0) * K, dy + int64_t(g0) * N, Wtp, g1 - g0, N, K, !set_dx, nullptr, pf, false);
    if (bands != DwBands::None)
      dw_db_by_bands(dW, db, dy, x, K, N, g0, g1, pf, bands == DwBands::Transposed);
    else if (dW || db)
      dw_db_by_pairs(dW, db, dy, x, K, N, g0, g1, pf);
  }
}

// The narrow layers' in-cache backward (K = 64, N < 64, dx and dW, one group), as backward_fused64
// does for the 64-wide ones: dx's band conversion of dy also gives the dWᵀ bands their dy pairs
// (aw, which band_to_pairs converted again: ~17% of the N36 dW at M864) and db's chunk sums. By
// sub-groups of 384 rows: dx by tile64, then the dWᵀ bands (x pairs in registers) over the
// sub-group. The pairs, their order and db's chunk sums are dw_db_by_bands's: the same bits.

template <int NC>
void backward_fused_t(float* dx, float* dwt, float* db, const float* dy, const float* x, const uint32_t* Wtp, int32_t N,
                      int32_t r0, int32_t r1, bool set_dx) {
  const int32_t lda = round16(N);
  alignas(64) uint32_t dyp[kSubRows / 2 * 64];  // (192, lda) the sub-group's dy pairs
  for (int32_t s0 = r0; s0 < r1; s0 += kSubRows) {
    const int32_t rows = r1 - s0 < kSubRows ? r1 - s0 : kSubRows;
    dx_by_bands_dy_once<NC>(dx, dyp, lda, nullptr, db, dy, x, Wtp, N, s0, rows, set_dx);
    for (int32_t b0 = 0; b0 < rows; b0 += kBandRows) {
      const int32_t n = rows - b0 < kBandRows ? rows - b0 : kBandRows;
      kDwBand[3][pairs(n)](dwt, kDwtMaxK, N, dyp + b0 / 2 * lda, lda, x + int64_t(s0 + b0) * 64, 64, n);
    }
  }
}

// the narrow layers' backward: dW (K, N) into dWᵀ on the stack, the groups, dWᵀ back (exact copies)
__attribute__((noinline)) void backward_transposed(float* dx, float* dW, float* db, const float* dy, const float* x,
                                                   const uint32_t* Wtp, int32_t K, int32_t N, int32_t r0, int32_t r1,
                                                   bool set_dx) {
  alignas(64) float dwt[64 * kDwtMaxK];  // (N, kDwtMaxK)
  transpose_matrix(dwt, kDwtMaxK, dW, N, K, N);
  if (K == 64 && dx && !streams(r0, r1))
    (N > 2 * kLanes ? backward_fused_t<2> : backward_fused_t<1>)(dx, dwt, db, dy, x, Wtp, N, r0, r1, set_dx);
  else
    backward_by_groups(dx, dwt, db, dy, x, Wtp, K, N, r0, r1, set_dx, DwBands::Transposed);
  transpose_matrix(dW, N, dwt, kDwtMaxK, N, K);
}

__attribute__((noinline)) void backward(float* dx, float* dW, float* db, const float* dy, const float* x,
                                        const uint32_t* Wtp, int32_t K, int32_t N, int32_t r0, int32_t r1,
                                        bool set_dx) {
  if (fused64(K, N, dx, dW, streams(r0, r1))) return backward_fused64(dx, dW, db, dy, x, Wtp, r0, r1, set_dx);
  const DwBands bands = dW ? dw_bands(K, N, r1 - r0, streams(r0, r1)) : DwBands::None;
  if (bands == DwBands::Transposed) return backward_transposed(dx, dW, db, dy, x, Wtp, K, N, r0, r1, set_dx);
  backward_by_groups(dx, dW, db, dy, x, Wtp, K, N, r0, r1, set_dx, bands);
}

const char* shape_error(int32_t K, int32_t N) {
  return K < 1 || N < 1 || K > kLinearBf16MaxDim || N > kLinearBf16MaxDim ? "K and N must be in [1, 128]" : nullptr;
}

}  // namespace

int64_t linear_bf16_packed_words(int32_t K, int32_t N) { return int64_t(pairs(K)) * round16(N); }
int64_t linear_bf16_packed_t_words(int32_t K, int32_t N) { return int64_t(pairs(N)) * round16(K); }

void linear_bf16_pack(uint32_t* Wp, const float* W, int32_t K, int32_t N) {
  require_avx512_bf16("linear_bf16_pack", shape_error(K, N));
  pack(Wp, W, K, N);
}

void linear_bf16_pack_t(uint32_t* Wtp, const float* W, int32_t K, int32_t N) {
  require_avx512_bf16("linear_bf16_pack_t", shape_error(K, N));
  pack_t(Wtp, W, K, N);
}

void linear_forward_bf16(float* y, const float* x, const uint32_t* Wp, const float* b, int32_t M, int32_t K,
                         int32_t N, int32_t r0, int32_t r1) {
  require_avx512_bf16("linear_forward_bf16", shape_error(K, N));
  (void)M;
  forward(y, x, Wp, b, K, N, r0, r1);
}

void linear_backward_bf16(float* dx, float* dW, float* db, const float* dy, const float* x, const uint32_t* Wtp,
                          int32_t M, int32_t K, int32_t N, int32_t r0, int32_t r1, Dx dx_mode) {
  require_avx512_bf16("linear_backward_bf16", shape_error(K, N));
  (void)M;
  backward(dx, dW, db, dy, x, Wtp, K, N, r0, r1, dx_mode == Dx::Set);
}

}  // namespace matgat
