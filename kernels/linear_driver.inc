// The linear micro-kernels' driver, shared by linear_avx512.cpp and linear_avx2.cpp: the tile
// choice by height, the band / strip walk of one GEMM, Wᵀ by register blocks, and the forward
// and backward entry bodies. Included inside each TU's anonymous namespace after it defines
//   kMaxR, kMaxNV, kLanes                 its tile height and width (in vectors of kLanes)
//   template <int R> TileFn tile_of_height(int32_t ncols)   its R-row tile for a strip width
//   transpose_block(dst, ldd, src, lds)  a kLanes x kLanes transpose in registers
//   narrow_rows(c, ldc, a, lda_r, lda_t, b, ldb, rows, T, N, accumulate, bias)
//                                        the rows it took of a product with N <= kLanes columns
//                                        (0: none), with the tiles' per-element order
// Each output element is accumulated over t in order by one tile, so neither the walk order nor
// the row split changes a result.

TileFn tile_for(int r, int32_t ncols) {
  switch (r) {
    case 1: return tile_of_height<1>(ncols);
    case 2: return tile_of_height<2>(ncols);
    case 3: return tile_of_height<3>(ncols);
    case 4: return tile_of_height<4>(ncols);
    case 5: return tile_of_height<5>(ncols);
    default: return tile_of_height<6>(ncols);
  }
}

// rows [0, n) of a row-major buffer with `width` floats a row into L1
inline void prefetch_rows(const float* p, int32_t n, int32_t width) {
  const char* c = reinterpret_cast<const char*>(p);
  for (int64_t i = 0; i < int64_t(n) * width * 4; i += 64) _mm_prefetch(c + i, _MM_HINT_T0);
}
// the rows a band fetches ahead of itself when its data streams from past L2: two bands
constexpr int32_t kPrefetchRows = 2 * kMaxR;

// C[rows, N] (op)= A·B over T steps: kMaxR-row bands, each walking the column strips (its rows of
// A stay in L1 across the strips)
void gemm(float* c, int64_t ldc, const float* a, int64_t lda_r, int64_t lda_t, const float* b, int64_t ldb,
          int32_t rows, int32_t T, int32_t N, bool accumulate, const float* bias) {
  constexpr int32_t kStrip = kMaxNV * kLanes;
  const int32_t done = N <= kLanes ? narrow_rows(c, ldc, a, lda_r, lda_t, b, ldb, rows, T, N, accumulate, bias) : 0;
  for (int32_t r0 = done; r0 < rows; r0 += kMaxR) {
    const int r = rows - r0 < kMaxR ? rows - r0 : kMaxR;
    for (int32_t n0 = 0; n0 < N; n0 += kStrip) {
      const int32_t ncols = N - n0 < kStrip ? N - n0 : kStrip;
      tile_for(r, ncols)(c + r0 * ldc + n0, ldc, a + r0 * lda_r, lda_r, lda_t, b + n0, ldb, T, ncols, accumulate,
                         bias ? bias + n0 : nullptr);
    }
  }
}

// dst[c * ldd + r] = src[r * lds + c] for r < rows, c < cols: whole blocks in registers, the
// remainder strips per element
void transpose_matrix(float* dst, int64_t ldd, const float* src, int64_t lds, int32_t rows, int32_t cols) {
  const int32_t Rb = rows / kLanes * kLanes, Cb = cols / kLanes * kLanes;
  for (int32_t r0 = 0; r0 < Rb; r0 += kLanes)
    for (int32_t c0 = 0; c0 < Cb; c0 += kLanes) transpose_block(dst + c0 * ldd + r0, ldd, src + r0 * lds + c0, lds);
  for (int32_t r = 0; r < rows; ++r)
    for (int32_t c = r < Rb ? Cb : 0; c < cols; ++c) dst[c * ldd + r] = src[r * lds + c];
}

// wt (N, K) = Wᵀ of W (K, N)
void transpose_weights(float* wt, const float* W, int32_t K, int32_t N) { transpose_matrix(wt, K, W, N, K, N); }

// db (N) += Σ_t dy[t, :] over T rows, each column summed over t in order: 64 columns at a time in
// a local block the compiler keeps in registers (summing into db itself stalls every row on the
// store of the row before)
void sum_rows(float* db, const float* dy, int32_t T, int32_t N) {
  constexpr int32_t kBlock = 64;
  int32_t n0 = 0;
  for (; n0 + kBlock <= N; n0 += kBlock) {
    float acc[kBlock];
    for (int32_t n = 0; n < kBlock; ++n) acc[n] = db[n0 + n];
    for (int32_t t = 0; t < T; ++t)
      for (int32_t n = 0; n < kBlock; ++n) acc[n] += dy[int64_t(t) * N + n0 + n];
    for (int32_t n = 0; n < kBlock; ++n) db[n0 + n] = acc[n];
  }
  for (int32_t t = 0; t < T && n0 < N; ++t)
    for (int32_t n = n0; n < N; ++n) db[n] += dy[int64_t(t) * N + n];
}

constexpr int32_t kRowChunk = 256;  // rows of x / dy per dW pass (64 KiB at width 64: stays in L2)

void linear_forward_rows(float* y, const float* x, const float* W, const float* b, int32_t K, int32_t N, int32_t r0,
                         int32_t r1) {
  gemm(y + int64_t(r0) * N, N, x + int64_t(r0) * K, K, 1, W, N, r1 - r0, K, N, false, b);
}

// a chunk's share of dW (K, N) and db (N) from its T rows of x (T, K) and dy (T, N): dW by the
// tiles' strips over the chunk, db summed over its rows
void dw_db_by_strips(float* dW, float* db, const float* x, const float* dy, int32_t K, int32_t N, int32_t T) {
  if (dW) gemm(dW, N, x, 1, K, dy, N, K, T, N, true, nullptr);
  if (db) sum_rows(db, dy, T, N);
}

using DwDbFn = void (*)(float*, float*, const float*, const float*, int32_t, int32_t, int32_t);

// dx (T, K) (op)= dy (T, N)·Wᵀ by kMaxR-row bands as gemm's, the dy and dx rows of the band two
// ahead prefetched: past L2 each band's first loads otherwise wait on memory. Same tiles, same
// bits. A walk of its own: the same prefetch as a flag of gemm cost the forward 3-4% at M86400
// and the M864 N36 backward 2-3% (session 25 review, 3 rounds alternated).
void dx_by_bands_prefetched(float* dx, const float* dy, const float* wt, int32_t K, int32_t N, int32_t T,
                            bool accumulate) {
  constexpr int32_t kStrip = kMaxNV * kLanes;
  for (int32_t r0 = 0; r0 < T; r0 += kMaxR) {
    const int r = T - r0 < kMaxR ? T - r0 : kMaxR;
    if (r0 + kPrefetchRows + kMaxR <= T) {
      prefetch_rows(dy + int64_t(r0 + kPrefetchRows) * N, kMaxR, N);
      prefetch_rows(dx + int64_t(r0 + kPrefetchRows) * K, kMaxR, K);
    }
    for (int32_t n0 = 0; n0 < K; n0 += kStrip) {
      const int32_t ncols = K - n0 < kStrip ? K - n0 : kStrip;
      tile_for(r, ncols)(dx + int64_t(r0) * K + n0, K, dy + int64_t(r0) * N, N, 1, wt + n0, K, N, ncols, accumulate,
                         nullptr);
    }
  }
}

// The backward over rows [r0, r1) in chunks of `chunk` rows: a chunk's dx (prefetch: by
// dx_by_bands_prefetched), then its dW and db by dw_db while its rows of dy are still in L2. set_dx: each dx element is written by exactly one
// tile (one row band, one column strip), which then starts from zero instead of loading dx.
void backward_by_chunks(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W, int32_t K,
                        int32_t N, int32_t r0, int32_t r1, bool set_dx, int32_t chunk, DwDbFn dw_db,
                        bool prefetch = false) {
  // Wᵀ (N, K) in a stack tile
  alignas(64) float wt[kLinearSimdMaxWeights];
  if (dx) transpose_weights(wt, W, K, N);
  for (int32_t t0 = r0; t0 < r1; t0 += chunk) {
    const int32_t T = r1 - t0 < chunk ? r1 - t0 : chunk;
    if (dx && prefetch && K > kLanes)
      dx_by_bands_prefetched(dx + int64_t(t0) * K, dy + int64_t(t0) * N, wt, K, N, T, !set_dx);
    else if (dx)
      gemm(dx + int64_t(t0) * K, K, dy + int64_t(t0) * N, N, 1, wt, K, T, N, K, !set_dx, nullptr);
    if (dW || db) dw_db(dW, db, x + int64_t(t0) * K, dy + int64_t(t0) * N, K, N, T);
  }
}

void linear_backward_rows(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W, int32_t K,
                          int32_t N, int32_t r0, int32_t r1, bool set_dx) {
  backward_by_chunks(dx, dW, db, dy, x, W, K, N, r0, r1, set_dx, kRowChunk, dw_db_by_strips);
}
