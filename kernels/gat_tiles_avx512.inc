// AVX-512 row tiles for the model's GAT shapes, concatenated heads with H·F = 64 (one row of Wh
// is NV = 4 vectors): H = 1, F = 64 (VPF = 4 vectors per head) and H = 4, F = 16 (VPF = 1).
// Included by gat_avx512.cpp after gat_simd_impl.inc, inside its anonymous namespace (session 10).
// perf of the wide form on Zen 5 put most of the forward in the row softmax's dependent chain
// (gather -> LeakyReLU -> max fold -> exp -> sum fold -> division, ~100 cycles a row), which its
// one-row software pipelining could not hide behind a row's ~30 cycles of FMAs, and most of
// backward_rows in one horizontal sum and scalar store per (edge, head). Here:
// - rows go in batches of kBatch; the forward's softmax stages (scores and max, exp) run for every
//   row of the batch, then the batch's edge loops, which also sum the exps, and out and alpha are
//   scaled after them (session 13: no sum fold, no normalisation pass); backward_rows' softmax
//   stages run for every row of the batch before the next stage, so the rows' chains overlap. A
//   row's (edges x heads) block lives in an aligned stack tile (whole vector stores) and alpha /
//   dpre are stored once;
// - backward_rows (H = 4) reduces the 16 dot products of a block vector (4 edges x 4 heads) into
//   that vector by one transpose-and-add tree (hsum16), so dalpha never leaves registers; its
//   softmax backward runs stage by stage over the batch too (H = 1 keeps the wide form's);
// - backward_cols keeps the in-edge sums in two accumulator sets (8 chains) and accumulates
//   da_l / da_r in registers over chunks of nodes (the same FMA sequence as one update per node).
// Each row's (node's) arithmetic is one fixed sequence whatever the batch or range, so results do
// not depend on [r0, r1) or the thread count. The tail vector of a row is stored whole when the
// lanes past the row belong to later rows of the caller's range (overwritten when those rows are
// done), else masked; rows are done in order.

namespace tile512 {

constexpr int kNV = 4;          // vectors per row of Wh / dout (H·F = 64)
constexpr int kRowF = kNV * kW;  // 64
constexpr int kTileVecs = 16;   // rows of up to 16 block vectors (H1: 256 edges, H4: 64) use a tile
constexpr int kBatch = 8;       // rows per batch
constexpr int kPrefetchNodes = 32;  // nodes ahead whose 64-float rows the three passes prefetch
constexpr int32_t kPrefetchListNodes = 8192;
constexpr int32_t kHeadBlockEdges = 4;  // H = 4 dense sweep: nodes of more in-edges in head-block order  // H = 4 sweeps prefetch the edge lists from this many nodes


// s_l[i] of every lane of a block vector (lane l: head l % H)
template <int H>
inline V s_l_lanes(const float* s_l, int32_t i) {
  if constexpr (H == 1) return vset1(s_l[i]);
  else return _mm512_broadcast_f32x4(_mm_loadu_ps(s_l + int64_t(i) * 4));
}

// s_r of the lanes of the block vector starting at edge q of a row ending at p1 (lanes past the
// row: 0 at H = 1, the row's last edge at H = 4; callers mask them)
template <int H>
inline V s_r_lanes(const float* s_r, const int32_t* col, int32_t q, int32_t p1) {
  if constexpr (H == 1) {
    const int n = p1 - q < kW ? int(p1 - q) : kW;
    return vgather_m(s_r, vi_load_n(col + q, n), mask_n(n));
  } else {
    // four edges x four heads: four 4-float loads
    auto at = [&](int e) { return _mm_loadu_ps(s_r + int64_t(col[q + e < p1 ? q + e : p1 - 1]) * 4); };
    const __m256 lo = _mm256_insertf128_ps(_mm256_castps128_ps256(at(0)), at(1), 1);
    const __m256 hi = _mm256_insertf128_ps(_mm256_castps128_ps256(at(2)), at(3), 1);
    return _mm512_insertf32x8(_mm512_castps256_ps512(lo), hi, 1);
  }
}

// store block vector k of a row (n lanes, first at dst) whole when lanes up to room may be written
inline void store_block(float* dst, int32_t k, int32_t n, int64_t room, V x) {
  if (k + kW <= n || k + kW <= room) vstore(dst + k, x);
  else vstore_n(dst + k, x, n - k);
}

// one row of a batch: its edges [p0, p1), block length n = (p1 - p0)·H, and whether it is tiled
struct BatchRow {
  int32_t i, p0, p1, n;
  bool tiled;
};

// rows [b0, b0 + nb) of a batch, each read from row_ptr where it is used (an array of BatchRow
// filled per batch was SLP-vectorised by GCC into ~700 lane inserts and extracts per batch)
template <int H>
struct Batch {
  const int32_t* row_ptr;
  int32_t b0;
  int nb;
  BatchRow operator[](int r) const {
    const int32_t i = b0 + r, p0 = row_ptr[i], p1 = row_ptr[i + 1], n = (p1 - p0) * H;
    return {i, p0, p1, n, n > 0 && n <= kTileVecs * kW};
  }
};

// s_r of the lanes of a row's block vectors. H = 1, a row whose columns span fewer than 32 nodes
// (an env's block): one two-source permute of the 32 values from its first column (loaded masked,
// so nothing past the array is read), not a gather; else s_r_lanes
template <int H>
struct RowSr {
  int32_t c0;
  bool local;
  V lo = vzero(), hi = vzero();
  RowSr(const float* s_r, const int32_t* col, const BatchRow& b, int32_t n_nodes)
      : c0(col[b.p0]), local(H == 1 && col[b.p1 - 1] - c0 < 2 * kW) {
    if (local) {
      const int32_t left = n_nodes - c0;  // s_r values from c0 to the array's end
      lo = vload_n(s_r + c0, left < kW ? left : kW);
      hi = vload_n(s_r + c0 + kW, left < 2 * kW ? (left > kW ? left - kW : 0) : kW);
    }
  }
  // block vector k (a multiple of kW) of the row
  V at(const float* s_r, const int32_t* col, const BatchRow& b, int32_t k) const {
    if (local) {
      const VI c = vi_load_n(col + b.p0 + k, b.n - k < kW ? b.n - k : kW);
      return _mm512_permutex2var_ps(lo, vi_add(c, vi_set1(-c0)), hi);
    }
    return s_r_lanes<H>(s_r, col, b.p0 + k / H, b.p1);
  }
};

// acc += alpha_h · x_h for one edge, all heads (a (H), x (64)); at H = 4 the four alphas come
// from one 4-float load and lane permutes (four broadcast loads: the loads are this loop's bound,
// E32 A27 H4 forward 41.0 -> 38.2 us)
template <int VPF>
inline void edge_fma_row(V* acc, const float* a, const float* x) {
  if constexpr (VPF == 1) {
    const V a4 = _mm512_broadcast_f32x4(_mm_loadu_ps(a));
#pragma GCC unroll 4
    for (int h = 0; h < 4; ++h) acc[h] = vfma(_mm512_permutexvar_ps(_mm512_set1_epi32(h), a4), vload(x + h * kW), acc[h]);
  } else {
    edge_fma<kNV, VPF>(acc, a, x);
  }
}

// out_i = Σ_p a[p]·Wh_col[p], all heads; edges alternate between two accumulator sets
template <int VPF>
inline void row_aggregate(float* o, const float* a, const float* wh, const int32_t* col, int32_t p0, int32_t p1) {
  constexpr int H = kNV / VPF;
  V acc[2][kNV];
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) acc[0][v] = vzero(), acc[1][v] = vzero();
  int32_t p = p0;
  for (; p + 2 <= p1; p += 2) {
    edge_fma_row<VPF>(acc[0], a + int64_t(p - p0) * H, wh + int64_t(col[p]) * kRowF);
    edge_fma_row<VPF>(acc[1], a + int64_t(p + 1 - p0) * H, wh + int64_t(col[p + 1]) * kRowF);
  }
  if (p < p1) edge_fma_row<VPF>(acc[0], a + int64_t(p - p0) * H, wh + int64_t(col[p]) * kRowF);
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) vstore(o + v * kW, vadd(acc[0][v], acc[1][v]));
}

// H = 4: s_r of the 32 nodes [w, w + 32) head by head (sr[h][v] lane k: node w + 16v + k, head h),
// so the s_r of 16 of a row's edges for one head is one two-source permute of the edges' columns
// (the edge-major lanes took four 4-float loads and three inserts per 4 edges: E32 A27 sight H4
// forward 33.5 -> 25.4 us with them removed). Loaded when a row's columns leave the window: at
// the start of each env of a block-diagonal batch
template <int Caller>
struct SrWindowH4 {
  int32_t w = -1;
  V sr[4][2];
  // whether the edges [p0, p1) of a row take the window, loading it at col[p0] when needed; rows
  // of at most 4 edges (one block vector) keep the loads (A3: a window per env cost 5% of the call)
  bool take(const float* s_r, const int32_t* col, int32_t p0, int32_t p1, int32_t n_nodes) {
    if (p1 - p0 <= 4 || p1 - p0 > 2 * kW) return false;
    const int32_t lo = col[p0], hi = col[p1 - 1];
    if (hi - lo >= 2 * kW) return false;
    if (w < 0 || lo < w || hi >= w + 2 * kW) load(s_r, lo, n_nodes);
    return true;
  }
  void load(const float* s_r, int32_t w0, int32_t n_nodes) {
    w = w0;
    V x[8];  // nodes w + 4m .. w + 4m + 3, all heads (zeros past the array)
    const int32_t left = (n_nodes - w0) * 4;
#pragma GCC unroll 8
    for (int m = 0; m < 8; ++m) {
      const int32_t k = left - m * kW;
      x[m] = vload_n(s_r + int64_t(w0) * 4 + m * kW, k < 0 ? 0 : k > kW ? kW : int(k));
    }
#pragma GCC unroll 4
    for (int h = 0; h < 4; ++h) {
      const VI idx = vi_and(vi_add(vi_shl(vi_iota(), 2), vi_set1(h)), vi_set1(31));  // lane k: (4k + h) mod 32
#pragma GCC unroll 2
      for (int v = 0; v < 2; ++v)
        sr[h][v] = _mm512_mask_blend_ps(0xFF00, _mm512_permutex2var_ps(x[4 * v], idx, x[4 * v + 1]),
                                        _mm512_permutex2var_ps(x[4 * v + 2], idx, x[4 * v + 3]));
    }
  }
  // LeakyReLU(s_l_h + s_r) of the 16 edges from edge q of row i (p1 its end) as edge-major block
  // vectors y[m] (edges q + 4m .. q + 4m + 3, lane 4e + h): per head one permute of s_r, then a
  // transpose by unpacks - the columns are taken in the order 4(L % 4) + L / 4 so that the unpacks
  // leave edges in order. Lanes past the row are some s_r of the window (callers mask them)
  void scores(V* y, const float* s_l, int32_t i, const int32_t* col, int32_t q, int32_t p1) const {
    const int n = p1 - q < kW ? int(p1 - q) : kW;
    const VI sigma = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
    const VI c = vi_permute(vi_add(vi_load_n(col + q, n), vi_set1(-w)), sigma);
    V e[4];
#pragma GCC unroll 4
    for (int h = 0; h < 4; ++h) {
      const V pre = vadd(vset1(s_l[int64_t(i) * 4 + h]), _mm512_permutex2var_ps(sr[h][0], c, sr[h][1]));
      e[h] = vmax(pre, vmul(pre, vset1(kSlope)));  // LeakyReLU, as leaky()
    }
    const __m512d u0 = _mm512_castps_pd(_mm512_unpacklo_ps(e[0], e[1]));
    const __m512d u1 = _mm512_castps_pd(_mm512_unpacklo_ps(e[2], e[3]));
    const __m512d u2 = _mm512_castps_pd(_mm512_unpackhi_ps(e[0], e[1]));
    const __m512d u3 = _mm512_castps_pd(_mm512_unpackhi_ps(e[2], e[3]));
    y[0] = _mm512_castpd_ps(_mm512_unpacklo_pd(u0, u1));
    y[1] = _mm512_castpd_ps(_mm512_unpackhi_pd(u0, u1));
    y[2] = _mm512_castpd_ps(_mm512_unpacklo_pd(u2, u3));
    y[3] = _mm512_castpd_ps(_mm512_unpackhi_pd(u2, u3));
  }
};
// one type per caller (0: the forward, 1: the one pass's softmax backward), so that GCC inlines and
// schedules each copy on its own: with one type the forward's code changed and ran 4% slower at
// E3200 (harness, 3 rounds)
using SrWindow4 = SrWindowH4<0>;
// H = 1: s_r of the 32 nodes [w, w + 32) in two vectors, kept while rows' columns stay inside
// (RowSr's two loads, once per env instead of once per row: E32 A27 sight H1 forward 20.8-21.0 ->
// 20.2-20.4 us, E3200 A3 162 -> 137-138); rows spanning >= 32 nodes take RowSr
struct SrWindow1 {
  int32_t w = -1;
  V lo = vzero(), hi = vzero();
  bool take(const float* s_r, const int32_t* col, int32_t p0, int32_t p1, int32_t n_nodes) {
    const int32_t c0 = col[p0], c1 = col[p1 - 1];
    if (c1 - c0 >= 2 * kW) return false;
    if (w < 0 || c0 < w || c1 >= w + 2 * kW) {
      w = c0;
      const int32_t left = n_nodes - c0;
      lo = vload_n(s_r + c0, left < kW ? left : kW);
      hi = vload_n(s_r + c0 + kW, left < 2 * kW ? (left > kW ? left - kW : 0) : kW);
    }
    return true;
  }
  V at(const int32_t* col, const BatchRow& b, int32_t k) const {
    const VI c = vi_load_n(col + b.p0 + k, b.n - k < kW ? b.n - k : kW);
    return _mm512_permutex2var_ps(lo, vi_add(c, vi_set1(-w)), hi);
  }
};
struct NoSrWindow {};  // H = 4 graphs of short rows
template <int H, bool Windowed>
struct SrWindowOf {
  using type = NoSrWindow;
};
template <>
struct SrWindowOf<4, true> {
  using type = SrWindow4;
};
template <>
struct SrWindowOf<1, true> {
  using type = SrWindow1;
};

// the batch's tiled rows: LeakyReLU scores and their per-head max, then exp(e - max) into the
// tiles (0 past the row), stage by stage over the batch so the rows' chains overlap
template <int H, bool Windowed, class Win>
inline void batch_exp(float (*tiles)[kTileVecs * kW], const Batch<H>& rows, int nb, const float* s_l,
                      const float* s_r, const int32_t* col, int32_t n_nodes, Win& win) {
  V vm[kBatch];
  for (int r = 0; r < nb; ++r) {
    const BatchRow b = rows[r];
    if (!b.tiled) continue;
    V vmx = vset1(-INFINITY);
    if constexpr (Windowed && H == 1) {
      if (win.take(s_r, col, b.p0, b.p1, n_nodes)) {
        const V vsl = s_l_lanes<H>(s_l, b.i);
        for (int32_t k = 0; k < b.n; k += kW) {
          const V pre = vadd(vsl, win.at(col, b, k));
          const V e = vmax(pre, vmul(pre, vset1(kSlope)));  // LeakyReLU, as leaky()
          vstore(tiles[r] + k, e);
          vmx = vmax(vmx, k + kW <= b.n ? e : vselect(mask_n(b.n - k), e, vset1(-INFINITY)));
        }
        vm[r] = vfold_heads_max<H>(vmx);
        continue;
      }
    }
    if constexpr (Windowed && H == 4) {
      if (win.take(s_r, col, b.p0, b.p1, n_nodes)) {
        for (int32_t q = b.p0; q < b.p1; q += kW) {
          V y[4];
          win.scores(y, s_l, b.i, col, q, b.p1);
          const int32_t k0 = (q - b.p0) * 4;
#pragma GCC unroll 4
          for (int m = 0; m < 4; ++m) {
            const int32_t k = k0 + m * kW;
            vstore(tiles[r] + k, y[m]);
            if (k < b.n) vmx = vmax(vmx, k + kW <= b.n ? y[m] : vselect(mask_n(b.n - k), y[m], vset1(-INFINITY)));
          }
        }
        vm[r] = vfold_heads_max<H>(vmx);
        continue;
      }
    }
    const V vsl = s_l_lanes<H>(s_l, b.i);
    const RowSr<H> sr_of(s_r, col, b, n_nodes);
    for (int32_t k = 0; k < b.n; k += kW) {
      const V pre = vadd(vsl, sr_of.at(s_r, col, b, k));
      const V e = vmax(pre, vmul(pre, vset1(kSlope)));  // LeakyReLU, as leaky()
      vstore(tiles[r] + k, e);
      vmx = vmax(vmx, k + kW <= b.n ? e : vselect(mask_n(b.n - k), e, vset1(-INFINITY)));
    }
    vm[r] = vfold_heads_max<H>(vmx);
  }
  for (int r = 0; r < nb; ++r) {
    const BatchRow b = rows[r];
    if (!b.tiled) continue;
    for (int32_t k = 0; k < b.n; k += kW) {
      V x = vexp(vsub(vload(tiles[r] + k), vm[r]));
      if (k + kW > b.n) x = vkeep(x, mask_n(b.n - k));
      vstore(tiles[r] + k, x);
    }
  }
}

// acc = Σ_p a[p]·Wh_col[p] and sum = Σ_p a[p] per head (lane l: head l % H), edges alternating
// between two accumulator sets
template <int VPF>
inline V row_aggregate_sum(V* acc, const float* a, const float* wh, const int32_t* col, int32_t p0, int32_t p1) {
  constexpr int H = kNV / VPF;
  V ac[2][kNV], sum[2] = {vzero(), vzero()};
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) ac[0][v] = vzero(), ac[1][v] = vzero();
  auto edge = [&](int k, int32_t p) {
    const float* ap = a + int64_t(p - p0) * H;
    sum[k] = vadd(sum[k], H == 1 ? vset1(ap[0]) : _mm512_broadcast_f32x4(_mm_loadu_ps(ap)));
    edge_fma_row<VPF>(ac[k], ap, wh + int64_t(col[p]) * kRowF);
  };
  int32_t p = p0;
  for (; p + 2 <= p1; p += 2) edge(0, p), edge(1, p + 1);
  if (p < p1) edge(0, p);
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) acc[v] = vadd(ac[0][v], ac[1][v]);
  return vadd(sum[0], sum[1]);
}

// A tiled row's exps (batch_exp) are weighted into out unnormalised and summed in the same edge
// loop, and out and alpha are scaled by 1 / Σ exp per head after it: no sum fold, and no
// normalisation pass between the exps and the edge loop. Rows longer than the tile take the wide
// form's softmax.
// Windowed: with the s_r window (SrWindow1 / SrWindow4)
template <int VPF, bool Windowed>
void forward_rows(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                  int32_t r0, int32_t r1) {
  constexpr int H = kNV / VPF;
  alignas(64) float tiles[kBatch][kTileVecs * kW];
  const int64_t lim = int64_t(g.row_ptr[r1]) * H;
  typename SrWindowOf<H, Windowed>::type win;
  for (int32_t b0 = r0; b0 < r1; b0 += kBatch) {
    const int nb = b0 + kBatch < r1 ? kBatch : int(r1 - b0);
    const Batch<H> rows{g.row_ptr, b0, nb};
    // L1 prefetch of Wh rows kPrefetchNodes ahead: at E3200 the hardware prefetchers alone left
    // the forward ~11% slower (6.58 vs 5.84 ms at H4). Written in place: GCC 12 deleted the same
    // loop whole inside a helper function
    if (b0 + kPrefetchNodes + kBatch <= g.n_rows) {
      const char* pw = reinterpret_cast<const char*>(wh + int64_t(b0 + kPrefetchNodes) * kRowF);
      for (int c = 0; c < kBatch * kRowF / 16; ++c) _mm_prefetch(pw + 64 * c, _MM_HINT_T0);
    }
    batch_exp<H, Windowed>(tiles, rows, nb, s_l, s_r, g.col_idx, g.n_rows, win);
    for (int r = 0; r < nb; ++r) {
      const BatchRow b = rows[r];
      float* o = out + int64_t(b.i) * kRowF;  // (64)
      if (b.tiled) {
        V acc[kNV];
        const V inv = vdiv(vset1(1.f), row_aggregate_sum<VPF>(acc, tiles[r], wh, g.col_idx, b.p0, b.p1));
        // vector v of out is head v / VPF
#pragma GCC unroll 4
        for (int v = 0; v < kNV; ++v)
          vstore(o + v * kW, vmul(acc[v], VPF == 1 ? _mm512_permutexvar_ps(_mm512_set1_epi32(v), inv) : inv));
        float* a = alpha + int64_t(b.p0) * H;  // ((p1 - p0) * H)
        const int64_t room = lim - int64_t(b.p0) * H;
        for (int32_t k = 0; k < b.n; k += kW) store_block(a, k, b.n, room, vmul(vload(tiles[r] + k), inv));
        continue;
      }
      // long rows: the wide form's softmax in alpha, read from there
      if (b.n > 0) row_softmax_block<H>(alpha, s_l, s_r, g.col_idx, b.i, b.p0, b.p1);
      row_aggregate<VPF>(o, alpha + int64_t(b.p0) * H, wh, g.col_idx, b.p0, b.p1);
    }
  }
}

// H = 1 always takes its s_r window (SrWindow1); H = 4 calls whose rows average more than 4 edges
// take theirs (SrWindow4), shorter rows (A3's) the code without it (with the per-row test E3200
// A3 sight H4 forward 167-169 -> 175-176 us)
template <int VPF>
void forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, const CsrView& g,
             int32_t r0, int32_t r1) {
  if constexpr (VPF == 4) {
    forward_rows<VPF, true>(out, alpha, wh, s_l, s_r, g, r0, r1);
  } else if (g.row_ptr[r1] - g.row_ptr[r0] > 4 * int64_t(r1 - r0)) {
    forward_rows<VPF, true>(out, alpha, wh, s_l, s_r, g, r0, r1);
  } else {
    forward_rows<VPF, false>(out, alpha, wh, s_l, s_r, g, r0, r1);
  }
}

// lane l = the sum of the lanes of p[l], l < 16, by one transpose-and-add tree: 128-bit block
// pairs, then blocks, then a 4 x 4 transpose within blocks. The first two levels take one lane
// blend and one shuffle per add (not two shuffles: the shuffle pipes bound this tree)
inline V hsum16(const V* p) {
  auto pair_blocks = [](V x, V y) {  // blocks [x0+x2, x1+x3, y2+y0, y3+y1]
    return vadd(_mm512_mask_blend_ps(0xFF00, x, y), _mm512_shuffle_f32x4(x, y, 0x4E));
  };
  const __m512i cross = _mm512_setr_epi32(4, 5, 6, 7, 16, 17, 18, 19, 12, 13, 14, 15, 24, 25, 26, 27);
  auto fold_blocks = [&](V x, V y) {  // blocks [x0+x1, y1+y0, x2+x3, y3+y2]
    return vadd(_mm512_mask_blend_ps(0xF0F0, x, y), _mm512_permutex2var_ps(x, cross, y));
  };
  V b[4];
#pragma GCC unroll 4
  for (int m = 0; m < 4; ++m)  // b[m] blocks: the partial sums of p[m], p[4 + m], p[8 + m], p[12 + m]
    b[m] = fold_blocks(pair_blocks(p[m], p[8 + m]), pair_blocks(p[4 + m], p[12 + m]));
  const V u01 = vadd(_mm512_unpacklo_ps(b[0], b[1]), _mm512_unpackhi_ps(b[0], b[1]));
  const V u23 = vadd(_mm512_unpacklo_ps(b[2], b[3]), _mm512_unpackhi_ps(b[2], b[3]));
  return vadd(_mm512_shuffle_ps(u01, u23, 0x44), _mm512_shuffle_ps(u01, u23, 0xEE));
}

// H = 4: the dalpha of the block vector starting at edge q (< p1) of a row with dout gi, lane
// l = gi_h·Wh_h of edge q + l / 4, head h = l % 4; 0 past the row
inline V block_dots_h4(const V* gi, const float* wh, const int32_t* col, int32_t q, int32_t p1) {
  V p[kW];
#pragma GCC unroll 4
  for (int e = 0; e < 4; ++e) {
    if (q + e >= p1) {
#pragma GCC unroll 4
      for (int h = 0; h < 4; ++h) p[4 * e + h] = vzero();
      continue;
    }
    const float* x = wh + int64_t(col[q + e]) * kRowF;  // (64)
#pragma GCC unroll 4
    for (int h = 0; h < 4; ++h) p[4 * e + h] = vmul(gi[h], vload(x + h * kW));
  }
  return hsum16(p);
}

// the batch's softmax and LeakyReLU backward from its dalpha tiles, stage by stage
// (row_softmax_backward_block's arithmetic): dpre and ds_l
template <int H>
inline void batch_softmax_backward(float* dpre, float* ds_l, float (*tiles)[kTileVecs * kW], const Batch<H>& rows,
                                   int nb, const float* alpha, const float* s_l, const float* s_r, const int32_t* col,
                                   int64_t lim, Base base) {
  V vc[kBatch];
  auto alpha_at = [&](const BatchRow& b, int32_t k) {
    const float* a = alpha + int64_t(b.p0) * H + k;
    return k + kW <= b.n ? vload(a) : vload_n(a, b.n - k);
  };
  // c_h = Σ alpha·dalpha per head
  for (int r = 0; r < nb; ++r) {
    const BatchRow b = rows[r];
    if (!b.tiled) continue;
    V c = vzero();
    for (int32_t k = 0; k < b.n; k += kW) c = vfma(alpha_at(b, k), vload(tiles[r] + k), c);
    vc[r] = vfold_heads_sum<H>(c);
  }
  // dpre = LeakyReLU'(pre)·alpha·(dalpha - c_h), ds_l = Σ dpre per head
  for (int r = 0; r < nb; ++r) {
    const BatchRow b = rows[r];
    if (!b.tiled) continue;
    const V vsl = s_l_lanes<H>(s_l, b.i);
    float* o = dpre + (b.p0 - base.e0) * H;  // ((p1 - p0) * H)
    const int64_t room = lim - int64_t(b.p0) * H;
    V vsum = vzero();
    for (int32_t k = 0; k < b.n; k += kW) {
      const V de = vmul(alpha_at(b, k), vsub(vload(tiles[r] + k), vc[r]));
      const V pre = vadd(vsl, s_r_lanes<H>(s_r, col, b.p0 + k / H, b.p1));
      V gr = vmul(de, vselect(vgt(pre, vzero()), vset1(1.f), vset1(kSlope)));
      if (k + kW > b.n) gr = vkeep(gr, mask_n(b.n - k));
      store_block(o, k, b.n, room, gr);
      vsum = vadd(vsum, gr);
    }
    const V sl = vfold_heads_sum<H>(vsum);
    if constexpr (H == 1) ds_l[b.i - base.n0] = _mm512_cvtss_f32(sl);
    else _mm_storeu_ps(ds_l + int64_t(b.i - base.n0) * 4, _mm512_castps512_ps128(sl));
  }
}

// H = 4 only: at H = 1 the same tiles (16 edges per hsum16) measured 28.8 vs 26.9 us at E32 A27
// sight and 5.5 vs 4.5 ms at E3200 against the wide form's per-edge sums, which H = 1 keeps
template <int VPF>
void backward_rows(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh, const float* s_l,
                   const float* s_r, const CsrView& g, int32_t r0, int32_t r1, Base base = {}) {
  static_assert(VPF == 1, "backward_rows tiles are for H = 4, F = 16");
  constexpr int H = kNV / VPF;
  alignas(64) float tiles[kBatch][kTileVecs * kW];
  const int64_t lim = int64_t(g.row_ptr[r1]) * H;
  // a long row, in place: the wide form's dot products into dpre, then its second pass there
  auto long_row = [&](const BatchRow& b) {
    V gi[kNV];
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) gi[v] = vload(dout + int64_t(b.i) * kRowF + v * kW);
    for (int32_t p = b.p0; p < b.p1; ++p) {
      const float* x = wh + int64_t(g.col_idx[p]) * kRowF;  // (64)
      V prod[kNV];
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) prod[v] = vmul(gi[v], vload(x + v * kW));
      head_sums<kNV, VPF>(prod, dpre + (p - base.e0) * H);
    }
    row_softmax_backward_block<H>(dpre + (b.p0 - base.e0) * H, ds_l + int64_t(b.i - base.n0) * H, alpha, s_l, s_r,
                                  g.col_idx, b.i, b.p0, b.p1);
  };
  for (int32_t b0 = r0; b0 < r1; b0 += kBatch) {
    const int nb = b0 + kBatch < r1 ? kBatch : int(r1 - b0);
    const Batch<H> rows{g.row_ptr, b0, nb};
    // L1 prefetch of Wh rows kPrefetchNodes ahead, as in the forward
    if (b0 + kPrefetchNodes + kBatch <= g.n_rows) {
      const char* pw = reinterpret_cast<const char*>(wh + int64_t(b0 + kPrefetchNodes) * kRowF);
      for (int c = 0; c < kBatch * kRowF / 16; ++c) _mm_prefetch(pw + 64 * c, _MM_HINT_T0);
    }
    for (int r = 0; r < nb; ++r) {
      const BatchRow b = rows[r];
      if (!b.tiled) continue;
      V gi[kNV];
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) gi[v] = vload(dout + int64_t(b.i) * kRowF + v * kW);
      for (int32_t k = 0; k < b.n; k += kW) vstore(tiles[r] + k, block_dots_h4(gi, wh, g.col_idx, b.p0 + k / H, b.p1));
    }
    batch_softmax_backward<H>(dpre, ds_l, tiles, rows, nb, alpha, s_l, s_r, g.col_idx, lim, base);
    // empty and long rows, in row order after the batch's tiled rows: a long row's dpre is
    // written in place, a tiled row's tail stored whole reaches at most into later rows
    for (int r = 0; r < nb; ++r) {
      const BatchRow b = rows[r];
      if (b.n == 0)
        for (int h = 0; h < H; ++h) ds_l[int64_t(b.i - base.n0) * H + h] = 0.f;
      else if (!b.tiled)
        long_row(b);
    }
  }
}

// da[v] += s[j, head of v]·x_j[v] over the nodes j = 0..n of a chunk, in node order, in registers
template <int VPF>
inline void attention_vector_grad(float* da, const float* s, const float* x, int32_t n) {
  constexpr int H = kNV / VPF;
  V acc[kNV];
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) acc[v] = vload(da + v * kW);
  for (int32_t j = 0; j < n; ++j) {
    V sh[H];
#pragma GCC unroll 4
    for (int h = 0; h < H; ++h) sh[h] = vset1(s[j * H + h]);
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) acc[v] = vfma(sh[v / VPF], vload(x + int64_t(j) * kRowF + v * kW), acc[v]);
  }
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) vstore(da + v * kW, acc[v]);
}

constexpr int kColChunk = 64;     // nodes per chunk of backward_cols (their ds_r on the stack)

// ds_r partial sum of one in-edge's dpre (H floats at e)
template <int H>
inline __m128 dpre_at(const float* dpre, int64_t e) {
  if constexpr (H == 1) return _mm_load_ss(dpre + e);
  else return _mm_loadu_ps(dpre + e);
}

// Set: dwh rows written (the in-edge sums from 0, dwh not read), else accumulated
template <int VPF, bool Set = false>
void backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* dpre,
                   const float* ds_l, const float* wh, const float* a_l, const float* a_r, const CsrTransposeView& gt,
                   int32_t r0, int32_t r1, Base base = {}) {
  constexpr int H = kNV / VPF;
  alignas(16) float ds_r[kColChunk * 4];  // (chunk, H)
  const int32_t* perm = gt.perm;
  const int32_t* src = gt.view.col_idx;
  for (int32_t c0 = r0; c0 < r1; c0 += kColChunk) {
    const int32_t c1 = c0 + kColChunk < r1 ? c0 + kColChunk : r1;
    for (int32_t j = c0; j < c1; ++j) {
      const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
      // L1 prefetch of the dout row kPrefetchNodes nodes ahead, and of 16 edges of alpha / dpre
      // from edge row_ptr[j + kPrefetchNodes] of gt: in a block-diagonal batch an env's edges are
      // one range in either order, so this walks the alpha / dpre of the env ahead
      if (j + kPrefetchNodes < gt.view.n_rows) {
        const char* pd = reinterpret_cast<const char*>(dout + int64_t(j + kPrefetchNodes) * kRowF);
        for (int c = 0; c < kRowF / 16; ++c) _mm_prefetch(pd + 64 * c, _MM_HINT_T0);
        const int64_t ea = int64_t(gt.view.row_ptr[j + kPrefetchNodes]) * H;
        const char* pa = reinterpret_cast<const char*>(alpha + ea);
#pragma GCC unroll 4
        for (int c = 0; c < H; ++c) _mm_prefetch(pa + 64 * c, _MM_HINT_T0);
        if (!base.tile) {  // a block's dpre tile is in L1
          const char* pp = reinterpret_cast<const char*>(dpre + ea);
#pragma GCC unroll 4
          for (int c = 0; c < H; ++c) _mm_prefetch(pp + 64 * c, _MM_HINT_T0);
        }
      }
      // Σ alpha_ij g_i over in-edges (i -> j) and ds_r[j] = Σ dpre_ij (per head), edges
      // alternating between two accumulator sets
      V acc[2][kNV];
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) acc[0][v] = vzero(), acc[1][v] = vzero();
      __m128 sr[2] = {_mm_setzero_ps(), _mm_setzero_ps()};
      int32_t t = t0;
      for (; t + 2 <= t1; t += 2) {
#pragma GCC unroll 2
        for (int k = 0; k < 2; ++k) {
          const int64_t e = int64_t(perm[t + k]) * H;
          sr[k] = _mm_add_ps(sr[k], dpre_at<H>(dpre, e - base.e0 * H));
          edge_fma_row<VPF>(acc[k], alpha + e, dout + int64_t(src[t + k]) * kRowF);
        }
      }
      if (t < t1) {
        const int64_t e = int64_t(perm[t]) * H;
        sr[0] = _mm_add_ps(sr[0], dpre_at<H>(dpre, e - base.e0 * H));
        edge_fma_row<VPF>(acc[0], alpha + e, dout + int64_t(src[t]) * kRowF);
      }
      float* srj = ds_r + (j - c0) * H;  // (H)
      const __m128 s = _mm_add_ps(sr[0], sr[1]);
      if constexpr (H == 1) _mm_store_ss(srj, s);
      else _mm_store_ps(srj, s);
      // score part
      float* dx = dwh + int64_t(j) * kRowF;               // (H·F)
      const float* sl = ds_l + int64_t(j - base.n0) * H;  // (H)
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) {
        const V d0 = Set ? vzero() : vload(dx + v * kW);
        const V y = vfma(vset1(sl[v / VPF]), vload(a_l + v * kW), vadd(d0, vadd(acc[0][v], acc[1][v])));
        vstore(dx + v * kW, vfma(vset1(srj[v / VPF]), vload(a_r + v * kW), y));
      }
    }
    // the attention-vector gradients of the chunk's nodes (the wide form's per-node updates, in
    // the same order, kept in registers)
    if (da_l) attention_vector_grad<VPF>(da_l, ds_l + int64_t(c0 - base.n0) * H, wh + int64_t(c0) * kRowF, c1 - c0);
    if (da_r) attention_vector_grad<VPF>(da_r, ds_r, wh + int64_t(c0) * kRowF, c1 - c0);
  }
}

// ---- the one-pass backward of an env block in column order (session 13) --------------------
// The row phase's dot products dalpha_ij = g_i·Wh_j are taken in the column sweep over the
// block's in-edges (i -> j), where Wh_j stays in registers and g_i is loaded for Σ alpha_ij g_i
// anyway: one pass over the edges loads g_i per edge, where the two phases loaded Wh_j in one and
// g_i in the other. Then the softmax backward over the block's rows (dalpha in the dpre tile,
// overwritten by dpre), then per node ds_r, the score part of dWh and da_l / da_r.

// H = 1 dense sweep, in-edges t and t + 1 (i -> j, i' -> j): alpha g into acc[0] / acc[1], the
// dots g·Wh_j (x) into drow at lanes i % 32, i' % 32, alpha into arow there. The two 16-lane
// products fold together: two block shuffles and a block swap for both (vhsum's two lane-crossing
// extracts per edge: they and the FMAs share the pipes this loop is bound by), then in-lane
// adds; the sums in vhsum's order, so the same bits
inline void dense_edge_pair1(V (*acc)[kNV], float* arow, float* drow, const V* x, const float* dout,
                             const float* alpha, const int32_t* perm, const int32_t* src, int32_t t) {
  V d[2];
  int32_t i[2];
#pragma GCC unroll 2
  for (int k = 0; k < 2; ++k) {
    i[k] = src[t + k] & (2 * kW - 1);
    const float* gi = dout + int64_t(src[t + k]) * kRowF;  // (64)
    const V a = vset1(alpha[perm[t + k]]);                 // a broadcast load, lane 0 stored
    V g[kNV];
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) g[v] = vload(gi + v * kW), acc[k][v] = vfma(a, g[v], acc[k][v]);
    _mm_store_ss(arow + i[k], _mm512_castps512_ps128(a));
    d[k] = vfma(g[3], x[3], vfma(g[2], x[2], vfma(g[0], x[0], vmul(g[1], x[1]))));
  }
  // blocks [d0 b0+b2, d0 b1+b3, d1 b0+b2, d1 b1+b3], then each block plus its neighbour
  const V s = vadd(_mm512_shuffle_f32x4(d[0], d[1], 0x44), _mm512_shuffle_f32x4(d[0], d[1], 0xEE));
  const V u = vadd(s, _mm512_shuffle_f32x4(s, s, 0xB1));
  const V w = vadd(u, _mm512_permute_ps(u, 0x4E));
  const V z = vadd(w, _mm512_permute_ps(w, 0xB1));  // lane 0: edge t's dot, lane 8: edge t + 1's
  _mm_store_ss(drow + i[0], _mm512_castps512_ps128(z));
  _mm512_mask_storeu_ps(drow + i[1] - 8, __mmask16(0x100), z);
}

// H = 4 rows in head-block order: vector m, block h = features 4m .. 4m + 3 of head h (the row's
// vector h, block m). A 4 x 4 transpose of 128-bit blocks (8 block shuffles), its own inverse
inline void block_transpose4(V* y, const V* x) {
  const V t0 = _mm512_shuffle_f32x4(x[0], x[1], 0x44), t1 = _mm512_shuffle_f32x4(x[0], x[1], 0xEE);
  const V t2 = _mm512_shuffle_f32x4(x[2], x[3], 0x44), t3 = _mm512_shuffle_f32x4(x[2], x[3], 0xEE);
  y[0] = _mm512_shuffle_f32x4(t0, t2, 0x88), y[1] = _mm512_shuffle_f32x4(t0, t2, 0xDD);
  y[2] = _mm512_shuffle_f32x4(t1, t3, 0x88), y[3] = _mm512_shuffle_f32x4(t1, t3, 0xDD);
}
inline void to_head_blocks(float* dst, const float* row) {  // (64) -> (64)
  V x[kNV], y[kNV];
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) x[v] = vload(row + v * kW);
  block_transpose4(y, x);
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) vstore(dst + v * kW, y[v]);
}

// H = 4 dense sweep, the in-edges [t0, t1) of node j (Wh_j in x): with g_i and Wh_j in head-block
// order the dot of an edge is one vector sum of its four products (a lane per head and feature
// mod 4), four edges' dots one in-block transpose-and-add and one permute to lanes 4e + h (hsum16
// took 16 vectors through two levels of block shuffles); alpha_ij g_i into acc in head-block order
// (alpha's 4 floats broadcast and permuted in lane: block h = alpha_h), the same FMAs per element
// as edge_fma's. g_hb: the block's dout rows in head-block order, row i - b
[[gnu::always_inline]] inline void dense_columns4(V (*acc)[kNV], float* arow, float* drow, const V* x, const float* g_hb,
                           const float* alpha, const int32_t* perm, const int32_t* src, int32_t b, int32_t t0,
                           int32_t t1) {
  V xt[kNV];
  block_transpose4(xt, x);
  const VI block_head = _mm512_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3);
  const VI edge_major = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);  // 4e + h <- 4h + e
  for (int32_t t = t0; t < t1; t += 4) {
    const int ne = t1 - t < 4 ? int(t1 - t) : 4;
    V s[4];
#pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) {
      if (k >= ne) {
        s[k] = vzero();
        continue;
      }
      const float* gi = g_hb + int64_t(src[t + k] - b) * kRowF;  // (64)
      const V a = _mm512_permutevar_ps(_mm512_broadcast_f32x4(_mm_loadu_ps(alpha + int64_t(perm[t + k]) * 4)), block_head);
      V g[kNV];
#pragma GCC unroll 4
      for (int m = 0; m < kNV; ++m) g[m] = vload(gi + m * kW), acc[k & 1][m] = vfma(a, g[m], acc[k & 1][m]);
      s[k] = vfma(g[3], xt[3], vfma(g[2], xt[2], vfma(g[1], xt[1], vmul(g[0], xt[0]))));
    }
    // block h of u01: lanes [s0 b0+b2, s1 b0+b2, s0 b1+b3, s1 b1+b3] of head h; then lane 4h + e
    const V u01 = vadd(_mm512_unpacklo_ps(s[0], s[1]), _mm512_unpackhi_ps(s[0], s[1]));
    const V u23 = vadd(_mm512_unpacklo_ps(s[2], s[3]), _mm512_unpackhi_ps(s[2], s[3]));
    const V d = _mm512_permutexvar_ps(edge_major, vadd(_mm512_shuffle_ps(u01, u23, 0x44), _mm512_shuffle_ps(u01, u23, 0xEE)));
    // alpha_ij copied beside dalpha_ij here, not in the edge loop (session 19)
    auto put = [&](int k, __m128 q) {
      const int32_t i = src[t + k] & (2 * kW - 1);
      _mm_storeu_ps(arow + i * 4, _mm_loadu_ps(alpha + int64_t(perm[t + k]) * 4));
      _mm_storeu_ps(drow + i * 4, q);
    };
    put(0, _mm512_castps512_ps128(d));
    if (ne > 1) put(1, _mm512_extractf32x4_ps(d, 1));
    if (ne > 2) put(2, _mm512_extractf32x4_ps(d, 2));
    if (ne > 3) put(3, _mm512_extractf32x4_ps(d, 3));
  }
}

// whether a node of [b, e) (at most 32 nodes) has more than k in-edges: two vector compares (the
// scalar scan cost E3200 A3 sight H4 ~1.5%)
inline bool any_in_degree_over(const int32_t* row_ptr, int32_t b, int32_t e, int32_t k) {
  const int n = int(e - b), n0 = n < kW ? n : kW, n1 = n - n0;
  auto over = [&](const int32_t* rp, int m) {  // lanes of degree rp[l + 1] - rp[l] > k
    return _mm512_mask_cmpgt_epi32_mask(mask_n(m), _mm512_sub_epi32(vi_load_n(rp + 1, m), vi_load_n(rp, m)), vi_set1(k));
  };
  return (over(row_ptr + b, n0) | (n1 > 0 ? over(row_ptr + b + kW, n1) : 0)) != 0;
}

// node j of an H = 4 dense sweep in head-block order (dense_columns4): dwh_j written (Set) or added to
template <bool Set>
[[gnu::always_inline]] inline void dense_node4(float* dx, float* arow, float* drow, const float* whj, const float* g_hb,
                                               const float* alpha, const int32_t* perm, const int32_t* src, int32_t b,
                                               int32_t t0, int32_t t1) {
  V x[kNV], acc[2][kNV];
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) x[v] = vload(whj + v * kW), acc[0][v] = vzero(), acc[1][v] = vzero();
  dense_columns4(acc, arow, drow, x, g_hb, alpha, perm, src, b, t0, t1);
  V sum[kNV], y[kNV];  // the sums in head-block order, back to rows
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) sum[v] = vadd(acc[0][v], acc[1][v]);
  block_transpose4(y, sum);
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) vstore(dx + v * kW, vadd(Set ? vzero() : vload(dx + v * kW), y[v]));
}

// the column sweep of a block [b, e): dpre (the block tile, edge p at (p - e0)·H) gets dalpha
// (the wide form's per-edge sums: at H = 1 the bits of the row phase's), dwh_j the in-edge sums
// Σ alpha_ij g_i (Set: from 0, else added to dwh_j; two accumulator sets, as backward_cols);
// col: the graph's columns (g, row order), only prefetched here for the softmax backward
// Dense (blocks of at most 32 nodes): alpha_ij and dalpha_ij go to the block's dense tiles instead,
// dpre[((j - b)·32 + i % 32)·H + h] and dpre[1024·H + ((j - b)·32 + i % 32)·H + h] (rows zeroed here; the
// lane of a source is its node index mod 32, so an env's sums do not depend on where its block
// starts: joined blocks and range splits give the same bits; and, as every lane's arithmetic is
// the same and the softmax backwards sum across lanes by the lanes' bits from the highest, a tree
// that rotating an env's lanes does not change, not on where the env sits in the batch either)
template <bool Set>
void dense_node_hsum16(float* dwh, float* arow, const float* dout, const float* alpha, const float* wh,
                       const CsrTransposeView& gt, const int32_t* col, int32_t j);
template <int VPF, bool Set, bool Dense = false, bool HeadBlocks = false, int Caller = 0>
void sweep_columns(float* dwh, float* dpre, const float* dout, const float* alpha, const float* wh,
                   const CsrTransposeView& gt, const int32_t* col, int32_t b, int32_t e, Base base) {
  constexpr int H = kNV / VPF;
  const int32_t* perm = gt.perm;
  const int32_t* src = gt.view.col_idx;
  const bool pf_dwh = gt.view.n_rows >= kPrefetchListNodes && gt.view.nnz > 4 * int64_t(gt.view.n_rows);
  // HeadBlocks (Dense, H = 4): the block's dout rows in head-block order (its sources are its nodes)
  static_assert(!HeadBlocks || (Dense && VPF == 1), "head-block order is for the H = 4 dense sweep");
  alignas(64) float g_hb[HeadBlocks ? 2 * kW * kRowF : 1];  // (e - b, 64)
  if constexpr (HeadBlocks)
    for (int32_t i = b; i < e; ++i) to_head_blocks(g_hb + (i - b) * kRowF, dout + int64_t(i) * kRowF);
  for (int32_t j = b; j < e; ++j) {
    const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
    // L1 prefetch, kPrefetchNodes ahead: the Wh and dout rows of that node, and 16 edges of alpha
    // from its first in-edge (an env's edges are one range in either order: the env ahead)
    if (j + kPrefetchNodes < gt.view.n_rows) {
      const char* pw = reinterpret_cast<const char*>(wh + int64_t(j + kPrefetchNodes) * kRowF);
      const char* pd = reinterpret_cast<const char*>(dout + int64_t(j + kPrefetchNodes) * kRowF);
      for (int c = 0; c < kRowF / 16; ++c) _mm_prefetch(pw + 64 * c, _MM_HINT_T0), _mm_prefetch(pd + 64 * c, _MM_HINT_T0);
      const char* pa = reinterpret_cast<const char*>(alpha + int64_t(gt.view.row_ptr[j + kPrefetchNodes]) * H);
#pragma GCC unroll 4
      for (int c = 0; c < H; ++c) _mm_prefetch(pa + 64 * c, _MM_HINT_T0);
      // also the env ahead's in-edge lists (perm, src) and its columns in row order (the softmax
      // backward's), one line each from the same edge: H = 1 E3200 A27 sight one pass 6.03 ->
      // 5.54 ms; H = 4 on graphs of >= kPrefetchListNodes nodes only (session 18: E3200 8.58-8.61
      // -> 8.09-8.12 ms; session 17 had them at 0.97x on E32 A27)
      if (VPF == 4 || gt.view.n_rows >= kPrefetchListNodes) {
        const int32_t tq = gt.view.row_ptr[j + kPrefetchNodes];
        _mm_prefetch(reinterpret_cast<const char*>(perm + tq), _MM_HINT_T0);
        _mm_prefetch(reinterpret_cast<const char*>(src + tq), _MM_HINT_T0);
        _mm_prefetch(reinterpret_cast<const char*>(col + tq), _MM_HINT_T0);
      }
      // and the dWh row written there, for writing (prefetchw, in asm: GCC 12 without -mprfchw
      // emits prefetcht0 for _MM_HINT_ET0), on graphs of >= kPrefetchListNodes nodes whose rows
      // average > 4 edges (3m's short sweeps, 4 more hints a node: E3200 A3 0.98x)
      if (pf_dwh) {
        const char* px = reinterpret_cast<const char*>(dwh + int64_t(j + kPrefetchNodes) * kRowF);
        for (int c = 0; c < kRowF / 16; ++c) asm volatile("prefetchw %0" : : "m"(px[64 * c]));
      }
    }
    float* arow = dpre + (j - b) * 2 * kW * H;  // Dense: (32, H) alpha of j's in-edges by source
    float* drow = arow + 4 * kW * kW * H;       // (32, H) their dalpha
    if constexpr (Dense) {
#pragma GCC unroll 8
      for (int v = 0; v < 2 * H; ++v) vstore(arow + v * kW, vzero()), vstore(drow + v * kW, vzero());
    }
    // HeadBlocks: nodes of more than kHeadBlockEdges in-edges in head-block order, the others as
    // without it, out of line (by the node's own in-degree, so an env's bits do not depend on the
    // blocks it is joined with; with both forms inline here E32 A27 sight H4 one pass ran 45 -> 47 us)
    if constexpr (HeadBlocks) {
      if (t1 - t0 > kHeadBlockEdges)
        dense_node4<Set>(dwh + int64_t(j) * kRowF, arow, drow, wh + int64_t(j) * kRowF, g_hb, alpha, perm, src, b, t0, t1);
      else
        dense_node_hsum16<Set>(dwh, arow, dout, alpha, wh, gt, col, j);
      continue;
    }
    V x[kNV];  // Wh_j
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) x[v] = vload(wh + int64_t(j) * kRowF + v * kW);
    V acc[2][kNV];
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) acc[0][v] = vzero(), acc[1][v] = vzero();
    // in-edge t (i -> j), accumulator set k: alpha_ij g_i into acc[k], g_i·Wh_j per head into dpre
    auto edge = [&](int32_t t, int k) {
      const int64_t p = perm[t];
      const float* gi = dout + int64_t(src[t]) * kRowF;  // (64)
      if constexpr (!(Dense && VPF == 4)) edge_fma_row<VPF>(acc[k], alpha + p * H, gi);
      V prod[kNV];
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) prod[v] = vmul(vload(gi + v * kW), x[v]);
      if constexpr (Dense && VPF == 4) {
        // alpha_ij as one broadcast load and its lane 0 stored: a scalar load broadcast in a
        // register is a lane-crossing shuffle, on the FMA pipes this loop is bound by
        const int32_t i = src[t] & (2 * kW - 1);
        const V a = vset1(alpha[p]);
#pragma GCC unroll 4
        for (int v = 0; v < kNV; ++v) acc[k][v] = vfma(a, vload(gi + v * kW), acc[k][v]);
        _mm_store_ss(arow + i, _mm512_castps512_ps128(a));
        head_sums<kNV, VPF>(prod, drow + i);
        return;
      } else {
        // (H = 4's dense sweep stores by quads in the loop below and never calls edge)
        head_sums<kNV, VPF>(prod, dpre + (p - base.e0) * H);
      }
    };
    if constexpr (VPF == 1) {
      // H = 4: four in-edges' 16 dot products (edge e, head h in lane 4e + h) by one hsum16 tree
      // (the row phase's block_dots_h4; the same sum order as head_sums' vhsum4 in every lane)
      for (int32_t t = t0; t < t1; t += 4) {
        const int ne = t1 - t < 4 ? int(t1 - t) : 4;
        V p[kW];
#pragma GCC unroll 4
        for (int k = 0; k < 4; ++k) {
          if (k >= ne) {
#pragma GCC unroll 4
            for (int h = 0; h < 4; ++h) p[4 * k + h] = vzero();
            continue;
          }
          const float* gi = dout + int64_t(src[t + k]) * kRowF;  // (64)
          edge_fma<kNV, VPF>(acc[k & 1], alpha + int64_t(perm[t + k]) * H, gi);
#pragma GCC unroll 4
          for (int h = 0; h < 4; ++h) p[4 * k + h] = vmul(vload(gi + h * kW), x[h]);
        }
        const V d = hsum16(p);
        auto put = [&](int k, __m128 q) {
          // Dense: alpha_ij is copied beside dalpha_ij here, not in the edge loop (there E32 A27
          // sight H4 one pass 41.3 -> 48.5 us, both without the softmax backward)
          if constexpr (Dense) {
            const int32_t i = src[t + k] & (2 * kW - 1);
            _mm_storeu_ps(arow + i * H, _mm_loadu_ps(alpha + int64_t(perm[t + k]) * H));
            _mm_storeu_ps(drow + i * H, q);
          } else {
            _mm_storeu_ps(dpre + (perm[t + k] - base.e0) * H, q);
          }
        };
        put(0, _mm512_castps512_ps128(d));
        if (ne > 1) put(1, _mm512_extractf32x4_ps(d, 1));
        if (ne > 2) put(2, _mm512_extractf32x4_ps(d, 2));
        if (ne > 3) put(3, _mm512_extractf32x4_ps(d, 3));
      }
    } else if constexpr (Dense) {
      int32_t t = t0;
      for (; t + 2 <= t1; t += 2) dense_edge_pair1(acc, arow, drow, x, dout, alpha, perm, src, t);
      if (t < t1) edge(t, 0);
    } else {
      int32_t t = t0;
      for (; t + 2 <= t1; t += 2) edge(t, 0), edge(t + 1, 1);
      if (t < t1) edge(t, 0);
    }
    float* dx = dwh + int64_t(j) * kRowF;  // (64)
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) vstore(dx + v * kW, vadd(Set ? vzero() : vload(dx + v * kW), vadd(acc[0][v], acc[1][v])));
  }
}

// node j of an H = 4 dense sweep as the sweep without head-block order does it (arow: its tile row)
template <bool Set>
[[gnu::noinline]] void dense_node_hsum16(float* dwh, float* arow, const float* dout, const float* alpha,
                                         const float* wh, const CsrTransposeView& gt, const int32_t* col, int32_t j) {
  // its own copy (Caller 1): with one, GCC stopped inlining the sweep of A3's blocks, 0.98x
  sweep_columns<1, Set, true, false, 1>(dwh, arow, dout, alpha, wh, gt, col, j, j + 1, Base{});
}

// ds_r of a block of at most 32 nodes at H = 1, summed from its rows' dpre vectors in row order:
// lane j - b of lo / hi. A row's dpre (edges in column order) goes to its columns' lanes by two
// expands; each node's in-edges alternate between the even and odd sets by their rank (the
// parity mask), as block_scores' two partial sums do, so ds_r = even + odd has their bits
struct BlockDsr {
  V even[2] = {vzero(), vzero()}, odd[2] = {vzero(), vzero()};
  uint32_t parity = 0;
  // row with columns col[0..n) (n <= 32, all in [b, b + 32)) and dpre vectors g0 (edges 0..15), g1
  void add(const int32_t* col, int32_t n, int32_t b, V g0, V g1) {
    const VI one = vi_set1(1), off = vi_set1(-b);
    const int n0 = n < kW ? int(n) : kW;
    VI bits = _mm512_maskz_sllv_epi32(mask_n(n0), one, vi_add(vi_load_n(col, n0), off));
    if (n > kW) bits = _mm512_or_si512(bits, _mm512_maskz_sllv_epi32(mask_n(int(n - kW)), one, vi_add(vi_load_n(col + kW, int(n - kW)), off)));
    const uint32_t m = uint32_t(_mm512_reduce_or_epi32(bits));
    const int lo_count = __builtin_popcount(m & 0xFFFFu);
    const V x[2] = {_mm512_maskz_expand_ps(__mmask16(m), g0),
                    _mm512_maskz_expand_ps(__mmask16(m >> 16),
                                           _mm512_permutex2var_ps(g0, vi_add(vi_iota(), vi_set1(lo_count)), g1))};
    const uint32_t ev = m & ~parity, od = m & parity;
#pragma GCC unroll 2
    for (int h = 0; h < 2; ++h) {
      even[h] = _mm512_mask_add_ps(even[h], __mmask16(ev >> (16 * h)), even[h], x[h]);
      odd[h] = _mm512_mask_add_ps(odd[h], __mmask16(od >> (16 * h)), odd[h], x[h]);
    }
    parity ^= m;
  }
  void store(float* ds_r) const {  // (32)
    vstore(ds_r, vadd(even[0], odd[0]));
    vstore(ds_r + kW, vadd(even[1], odd[1]));
  }
};

// the softmax and LeakyReLU backward of the block's rows [b, e), in batches, stage by stage:
// dpre (the block tile) holds dalpha on entry and dpre on exit; ds_l (the block tile) written
// (row_softmax_backward_block's arithmetic)
// dsr: a block of at most 32 nodes at H = 1 also sums ds_r there (BlockDsr), else nullptr
template <int H>
void block_softmax_backward(float* dpre, float* ds_l, const float* alpha, const float* s_l, const float* s_r,
                            const CsrView& g, int32_t b, int32_t e, Base base, BlockDsr* dsr = nullptr) {
  // *dsr's sums in locals: through the pointer GCC kept them in memory, each row's four masked
  // adds waiting on the previous row's stores (E32 A27 sight H1 one pass 44.1 -> 43.5 us)
  BlockDsr sums = dsr ? *dsr : BlockDsr{};
  for (int32_t b0 = b; b0 < e; b0 += kBatch) {
    const int nb = b0 + kBatch < e ? kBatch : int(e - b0);
    const Batch<H> rows{g.row_ptr, b0, nb};
    V vc[kBatch];
    // c_h = Σ alpha·dalpha per head
    for (int r = 0; r < nb; ++r) {
      const BatchRow br = rows[r];
      const float* a = alpha + int64_t(br.p0) * H;        // (n)
      const float* d = dpre + (br.p0 - base.e0) * H;      // (n)
      V c = vzero();
      for (int32_t k = 0; k < br.n; k += kW) {
        const int m = br.n - k < kW ? int(br.n - k) : kW;
        c = vfma(vload_n(a + k, m), vload_n(d + k, m), c);
      }
      vc[r] = vfold_heads_sum<H>(c);
    }
    // dpre = LeakyReLU'(pre)·alpha·(dalpha - c_h), ds_l = Σ dpre per head
    for (int r = 0; r < nb; ++r) {
      const BatchRow br = rows[r];
      float* dsl = ds_l + int64_t(br.i - base.n0) * H;  // (H)
      if (br.n == 0) {
        for (int h = 0; h < H; ++h) dsl[h] = 0.f;
        continue;
      }
      const float* a = alpha + int64_t(br.p0) * H;  // (n)
      float* d = dpre + (br.p0 - base.e0) * H;      // (n)
      const V vsl = s_l_lanes<H>(s_l, br.i);
      const RowSr<H> sr_of(s_r, g.col_idx, br, g.n_rows);
      V vsum = vzero(), gv[2] = {vzero(), vzero()};
      for (int32_t k = 0; k < br.n; k += kW) {
        const int m = br.n - k < kW ? int(br.n - k) : kW;
        const V de = vmul(vload_n(a + k, m), vsub(vload_n(d + k, m), vc[r]));
        const V pre = vadd(vsl, sr_of.at(s_r, g.col_idx, br, k));
        const V gr = vkeep(vmul(de, vselect(vgt(pre, vzero()), vset1(1.f), vset1(kSlope))), mask_n(m));
        vstore_n(d + k, gr, m);
        vsum = vadd(vsum, gr);
        if (k < 2 * kW) gv[k / kW] = gr;
      }
      if constexpr (H == 1)
        if (dsr) sums.add(g.col_idx + br.p0, br.n, b, gv[0], gv[1]);
      const V sl = vfold_heads_sum<H>(vsum);
      if constexpr (H == 1) dsl[0] = _mm512_cvtss_f32(sl);
      else _mm_storeu_ps(dsl, _mm512_castps512_ps128(sl));
    }
  }
  if (dsr) *dsr = sums;
}

// H = 4: block_softmax_backward's arithmetic with dalpha read from da and dpre written to dp = da -
// kW (the block tile, dalpha one vector up): the stores of a row's vector k land on its dalpha
// already read (vector k - 1's, or the row before's), never on the next rows', so every vector
// but a row's last is loaded and stored whole (no masks), the last stored whole with its lanes
// past the row zeroed. The s_r lanes come from a 32-node window (SrWindowH4, as the forward's)
// where the row allows, else by s_r_lanes. The same values through the same operations: the same
// bits as block_softmax_backward<4>. LeakyReLU' from the window's LeakyReLU scores: > 0 exactly
// where pre > 0 (slope 0.2 keeps the sign)
void block_softmax_backward4(float* dp, const float* da, float* ds_l, const float* alpha, const float* s_l,
                             const float* s_r, const CsrView& g, int32_t b, int32_t e, Base base) {
  constexpr int H = 4;
  SrWindowH4<1> win;
  for (int32_t b0 = b; b0 < e; b0 += kBatch) {
    const int nb = b0 + kBatch < e ? kBatch : int(e - b0);
    const Batch<H> rows{g.row_ptr, b0, nb};
    V vc[kBatch];
    // c_h = Σ alpha·dalpha per head
    for (int r = 0; r < nb; ++r) {
      const BatchRow br = rows[r];
      const float* a = alpha + int64_t(br.p0) * H;  // (n)
      const float* d = da + (br.p0 - base.e0) * H;  // (n)
      V c = vzero();
      int32_t k = 0;
      for (; k + kW <= br.n; k += kW) c = vfma(vload(a + k), vload(d + k), c);
      if (k < br.n) c = vfma(vload_n(a + k, br.n - k), vload_n(d + k, br.n - k), c);
      vc[r] = vfold_heads_sum<H>(c);
    }
    // dpre = LeakyReLU'(pre)·alpha·(dalpha - c_h), ds_l = Σ dpre per head
    for (int r = 0; r < nb; ++r) {
      const BatchRow br = rows[r];
      float* dsl = ds_l + int64_t(br.i - base.n0) * H;  // (H)
      if (br.n == 0) {
        for (int h = 0; h < H; ++h) dsl[h] = 0.f;
        continue;
      }
      const float* a = alpha + int64_t(br.p0) * H;  // (n)
      const float* d = da + (br.p0 - base.e0) * H;  // (n)
      float* o = dp + (br.p0 - base.e0) * H;        // (n)
      V vsum = vzero();
      // block vector k of the row, sign: LeakyReLU' taken where sign > 0
      auto grad = [&](int32_t k, V sign) {
        const int m = br.n - k < kW ? int(br.n - k) : kW;
        const V x = m == kW ? vload(a + k) : vload_n(a + k, m), y = m == kW ? vload(d + k) : vload_n(d + k, m);
        V gr = vmul(vmul(x, vsub(y, vc[r])), vselect(vgt(sign, vzero()), vset1(1.f), vset1(kSlope)));
        if (m < kW) gr = vkeep(gr, mask_n(m));
        vstore(o + k, gr);
        vsum = vadd(vsum, gr);
      };
      if (win.take(s_r, g.col_idx, br.p0, br.p1, g.n_rows)) {
        for (int32_t q = br.p0; q < br.p1; q += kW) {
          V y[4];  // LeakyReLU(pre) of 16 edges, edge-major
          win.scores(y, s_l, br.i, g.col_idx, q, br.p1);
          const int32_t k0 = (q - br.p0) * 4;
#pragma GCC unroll 4
          for (int m = 0; m < 4; ++m)
            if (k0 + m * kW < br.n) grad(k0 + m * kW, y[m]);
        }
      } else {
        const V vsl = s_l_lanes<H>(s_l, br.i);
        for (int32_t k = 0; k < br.n; k += kW) grad(k, vadd(vsl, s_r_lanes<H>(s_r, g.col_idx, br.p0 + k / H, br.p1)));
      }
      const V sl = vfold_heads_sum<H>(vsum);
      _mm_storeu_ps(dsl, _mm512_castps512_ps128(sl));
    }
  }
}

// the softmax and LeakyReLU backward of an H = 1 block of n <= 32 nodes from its dense tiles
// (sweep_columns<.., Dense>: a[j - b][i % 32] = alpha_ij, d[..] = dalpha_ij, 0 off the edges),
// lane i % 32: c_i = Σ_j alpha_ij dalpha_ij, dpre_ij = LeakyReLU'(pre_ij)·alpha_ij·(dalpha_ij -
// c_i), ds_l[i] = Σ_j dpre_ij as vector sums over j, ds_r[j] = Σ_i dpre_ij by one hsum16 per 16
// nodes (lanes i and i + 16 added first, then hsum16's i + 8, + 4, + 2, + 1: the same tree for an
// env at any offset mod 32). dpre is never stored, and no lane work is per row: the row-order softmax backward (one
// fold for c, one for ds_l, s_r by a permute, BlockDsr's expands for ds_r per row) took ~13 of the
// one pass's ~41 us at E32 A27 sight; with these tiles the one pass runs 36.6-36.7 (session 17)
inline void dense_softmax_backward1(float* ds_l, float* ds_r, const float* tiles, const float* s_l,
                                    const float* s_r, int32_t b, int32_t n) {
  const float* a = tiles;                // (32, 32)
  const float* d = tiles + 4 * kW * kW;  // (32, 32)
  V c[2][2] = {{vzero(), vzero()}, {vzero(), vzero()}};  // two sets of (lo, hi)
  int32_t j = 0;
  for (; j + 2 <= n; j += 2)
#pragma GCC unroll 2
    for (int k = 0; k < 2; ++k)
#pragma GCC unroll 2
      for (int h = 0; h < 2; ++h) c[k][h] = vfma(vload(a + (j + k) * 2 * kW + h * kW), vload(d + (j + k) * 2 * kW + h * kW), c[k][h]);
  if (j < n)
#pragma GCC unroll 2
    for (int h = 0; h < 2; ++h) c[0][h] = vfma(vload(a + j * 2 * kW + h * kW), vload(d + j * 2 * kW + h * kW), c[0][h]);
  const V c0 = vadd(c[0][0], c[1][0]), c1 = vadd(c[0][1], c[1][1]);
  // lane l: node w + l (>= b) or w + 32 + l (< b + n): lanes [o, o + n) mod 32, o = b - w
  const int32_t w = b & ~(2 * kW - 1), o = b - w;
  const uint32_t m1 = uint32_t((uint64_t(1) << (o + n < 2 * kW ? o + n : 2 * kW)) - (uint64_t(1) << o));
  const uint32_t m2 = o + n > 2 * kW ? uint32_t((uint64_t(1) << (o + n - 2 * kW)) - 1) : 0u;
  auto sl_at = [&](int h) {  // lanes 16h .. 16h + 15
    const V x = _mm512_maskz_loadu_ps(__mmask16(m1 >> (16 * h)), s_l + w + h * kW);
    return _mm512_mask_loadu_ps(x, __mmask16(m2 >> (16 * h)), s_l + w + 2 * kW + h * kW);
  };
  const V sl0 = sl_at(0), sl1 = sl_at(1);
  V l0 = vzero(), l1 = vzero();
  for (int32_t j0 = 0; j0 < n; j0 += kW) {
    V r[kW];
#pragma GCC unroll 16
    for (int k = 0; k < kW; ++k) {
      const int32_t jj = j0 + k;
      if (jj >= n) {
        r[k] = vzero();
        continue;
      }
      const V sr = vset1(s_r[b + jj]);
      // LeakyReLU' by a masked multiply (a builtin GCC does not contract): as a product with a
      // select(1, slope), GCC's default -ffp-contract=fast fused it into the ds_l / ds_r adds of
      // one half and not of the other, so a source's bits depended on whether its lane (index mod
      // 32) was below 16, and an env's on its row offset (session 26)
      auto grad = [&](const float* at, const float* dt, V cv, V sl) {
        const V t = vmul(vload(at), vsub(vload(dt), cv));
        return _mm512_mask_mul_ps(t, _mm512_cmp_ps_mask(vadd(sl, sr), vzero(), _CMP_NGT_UQ), t, vset1(kSlope));
      };
      const V g0 = grad(a + jj * 2 * kW, d + jj * 2 * kW, c0, sl0);
      const V g1 = grad(a + jj * 2 * kW + kW, d + jj * 2 * kW + kW, c1, sl1);
      l0 = vadd(l0, g0), l1 = vadd(l1, g1);
      r[k] = vadd(g0, g1);
    }
    vstore(ds_r + j0, hsum16(r));
  }
  alignas(64) float lanes[4 * kW];  // ds_l by lane, twice: node b + k at lanes[o + k]
  vstore(lanes, l0), vstore(lanes + kW, l1), vstore(lanes + 2 * kW, l0), vstore(lanes + 3 * kW, l1);
  const int n0 = n < kW ? int(n) : kW, n1 = n > kW ? int(n - kW) : 0;
  vstore_n(ds_l, vload(lanes + o), n0), vstore_n(ds_l + kW, vload(lanes + o + kW), n1);
}

// H = 4: dense_softmax_backward1's scheme on (32, 32, 4) tiles (sweep_columns<1, .., Dense>: row j -
// b holds alpha_ij / dalpha_ij at lanes 4·(i % 32) + h, 0 off the edges): c, dpre and ds_l are
// lane-wise over (source, head) with s_l as plain loads and s_r_j one 4-float broadcast, ds_r_j
// by a block fold of row j's dpre sum. No gathers, permutes or per-row folds, dpre never stored
inline void dense_softmax_backward4(float* ds_l, float* ds_r, const float* tiles, const float* s_l,
                                    const float* s_r, int32_t b, int32_t n) {
  constexpr int NV = 8;                      // vectors of a tile row: 32 sources x 4 heads
  const float* a = tiles;                    // (32, 32, 4)
  const float* d = tiles + 4 * kW * kW * 4;  // (32, 32, 4)
  // s_l lanes: source w + q (>= b) or w + 32 + q (< b + n) at lanes 4q + h, q = i % 32
  const int32_t w = b & ~(2 * kW - 1), o = b - w;
  const uint32_t m1 = uint32_t((uint64_t(1) << (o + n < 2 * kW ? o + n : 2 * kW)) - (uint64_t(1) << o));
  const uint32_t m2 = o + n > 2 * kW ? uint32_t((uint64_t(1) << (o + n - 2 * kW)) - 1) : 0u;
  auto lanes_of = [](uint32_t m, int v) {  // the 16 lanes of sources 4v .. 4v + 3 in node mask m
    uint32_t k = 0;
    for (int q = 0; q < 4; ++q) k |= ((m >> (4 * v + q)) & 1u) * (0xFu << (4 * q));
    return __mmask16(k);
  };
  // c = Σ_j alpha·dalpha per (source, head) lane, rows alternating between two sets
  alignas(64) float cv[NV * kW];  // (32, 4)
  {
    V c2[2][NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) c2[0][v] = vzero(), c2[1][v] = vzero();
    int32_t j = 0;
    for (; j + 2 <= n; j += 2)
#pragma GCC unroll 2
      for (int k = 0; k < 2; ++k)
#pragma GCC unroll 8
        for (int v = 0; v < NV; ++v)
          c2[k][v] = vfma(vload(a + (j + k) * NV * kW + v * kW), vload(d + (j + k) * NV * kW + v * kW), c2[k][v]);
    if (j < n)
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) c2[0][v] = vfma(vload(a + j * NV * kW + v * kW), vload(d + j * NV * kW + v * kW), c2[0][v]);
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) vstore(cv + v * kW, vadd(c2[0][v], c2[1][v]));
  }
  alignas(64) float half[2 * kW * kW];   // (32, 16) row j's dpre sum over the first half's vectors
  alignas(64) float lanes[2 * NV * kW];  // ds_l by lane, twice: node b + k at lanes[4·(o + k)]
  // two halves of 4 vectors (vectors 2v + u: sources 4(2v + u) .. 4(2v + u) + 3), so that c, s_l
  // and ds_l stay in registers. ds_r_j sums the sources of row j by their lanes' bits from the
  // highest (q and q + 16 first, then q + 8, q + 4, q + 2, q + 1, q = i mod 32): a tree that is the
  // same for an env at any rotation of its lanes, so its sums do not depend on where it sits
  // (halves of sources 16u .. 16u + 15 took q + 4 first and moved an env's bits with its offset)
#pragma GCC unroll 1
  for (int u = 0; u < 2; ++u) {
    const float* au = a + u * kW;
    const float* du = d + u * kW;
    V c[4], sl[4], l[4];
#pragma GCC unroll 4
    for (int v = 0; v < 4; ++v) {
      const int lv = 2 * v + u;
      const V x = _mm512_maskz_loadu_ps(lanes_of(m1, lv), s_l + int64_t(w) * 4 + lv * kW);
      sl[v] = _mm512_mask_loadu_ps(x, lanes_of(m2, lv), s_l + int64_t(w + 2 * kW) * 4 + lv * kW);
      c[v] = vload(cv + lv * kW), l[v] = vzero();
    }
    for (int32_t j = 0; j < n; ++j) {
      // LeakyReLU' = 1 where s_l + s_r_j > 0, i.e. where s_l > -s_r_j (the rounded sum keeps the sign)
      const V nsr = vsub(vzero(), _mm512_broadcast_f32x4(_mm_loadu_ps(s_r + int64_t(b + j) * 4)));
      V g[4];
#pragma GCC unroll 4
      for (int v = 0; v < 4; ++v) {
        const V x = vload(au + j * NV * kW + 2 * v * kW);
        const V t = _mm512_fmsub_ps(x, vload(du + j * NV * kW + 2 * v * kW), vmul(x, c[v]));  // alpha·(dalpha - c)
        const Mask neg = _mm512_cmp_ps_mask(sl[v], nsr, _CMP_NGT_UQ);
        g[v] = _mm512_mask_mul_ps(t, neg, t, vset1(kSlope));
        l[v] = vadd(l[v], g[v]);
      }
      const V r = vadd(vadd(g[0], g[2]), vadd(g[1], g[3]));  // q + 16, then q + 8
      if (u == 0) vstore(half + j * kW, r);
      else _mm_storeu_ps(ds_r + j * 4, _mm512_castps512_ps128(vfold_heads_sum<4>(vadd(vload(half + j * kW), r))));
    }
#pragma GCC unroll 4
    for (int v = 0; v < 4; ++v) vstore(lanes + (2 * v + u) * kW, l[v]), vstore(lanes + (NV + 2 * v + u) * kW, l[v]);
  }
  for (int32_t k = 0; k < 4 * n; k += kW) {
    const int m = 4 * n - k < kW ? 4 * n - k : kW;
    vstore_n(ds_l + k, vload(lanes + 4 * o + k), m);
  }
}

// nodes [c0, c1) of a chunk, sl / sr their ds_l / ds_r (c1 - c0, H): dwh_j += sl_j·a_l + sr_j·a_r
// and da_l += sl_j·Wh_j, da_r += sr_j·Wh_j in one loop, a_l, a_r and the sums in registers - the
// FMAs of block_scores' three loops (score part, then attention_vector_grad twice) in their order,
// so the same bits, with Wh_j read once and a_l / a_r not reloaded per node behind the dwh stores
// (session 15: one pass E32 A27 sight H1 40.7-42.7 -> 39.2-40.6 us, H4 60.0-62.5 -> 56.2-59.2)
template <int VPF>
inline void score_part_and_grads(float* dwh, float* da_l, float* da_r, const float* sl, const float* sr,
                                 const float* wh, const float* a_l, const float* a_r, int32_t c0, int32_t c1) {
  constexpr int H = kNV / VPF;
  V al[kNV], ar[kNV], gl[kNV], gr[kNV];
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v)
    al[v] = vload(a_l + v * kW), ar[v] = vload(a_r + v * kW), gl[v] = vload(da_l + v * kW), gr[v] = vload(da_r + v * kW);
  for (int32_t j = c0; j < c1; ++j) {
    float* dx = dwh + int64_t(j) * kRowF;        // (64)
    const float* x = wh + int64_t(j) * kRowF;    // (64)
    const float* slj = sl + (j - c0) * H;        // (H)
    const float* srj = sr + (j - c0) * H;        // (H)
#pragma GCC unroll 4
    for (int v = 0; v < kNV; ++v) {
      const V bl = vset1(slj[v / VPF]), br = vset1(srj[v / VPF]), xv = vload(x + v * kW);
      vstore(dx + v * kW, vfma(br, ar[v], vfma(bl, al[v], vload(dx + v * kW))));
      gl[v] = vfma(bl, xv, gl[v]);
      gr[v] = vfma(br, xv, gr[v]);
    }
  }
#pragma GCC unroll 4
  for (int v = 0; v < kNV; ++v) vstore(da_l + v * kW, gl[v]), vstore(da_r + v * kW, gr[v]);
}

// per node j of [b, e): ds_r[j] = Σ dpre over its in-edges (two partial sums, as backward_cols;
// or dsr_done[j - b], summed by block_softmax_backward: BlockDsr, H = 1, <= 32 nodes), dwh_j +=
// ds_l[j]·a_l + ds_r[j]·a_r, and da_l / da_r over chunks of nodes (backward_cols' order)
template <int VPF>
void block_scores(float* dwh, float* da_l, float* da_r, const float* dpre, const float* ds_l, const float* wh,
                  const float* a_l, const float* a_r, const CsrTransposeView& gt, int32_t b, int32_t e, Base base,
                  const float* dsr_done = nullptr) {
  constexpr int H = kNV / VPF;
  alignas(64) float ds_r[kColChunk * 4];  // (chunk, H)
  const int32_t* perm = gt.perm;
  for (int32_t c0 = b; c0 < e; c0 += kColChunk) {
    const int32_t c1 = c0 + kColChunk < e ? c0 + kColChunk : e;
    const float* sr_chunk = dsr_done ? dsr_done + (c0 - b) * H : ds_r;  // (c1 - c0, H)
    if (!dsr_done)
      for (int32_t j = c0; j < c1; ++j) {
        const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
        __m128 sr[2] = {_mm_setzero_ps(), _mm_setzero_ps()};
        int32_t t = t0;
        for (; t + 2 <= t1; t += 2) {
          sr[0] = _mm_add_ps(sr[0], dpre_at<H>(dpre, (perm[t] - base.e0) * H));
          sr[1] = _mm_add_ps(sr[1], dpre_at<H>(dpre, (perm[t + 1] - base.e0) * H));
        }
        if (t < t1) sr[0] = _mm_add_ps(sr[0], dpre_at<H>(dpre, (perm[t] - base.e0) * H));
        const __m128 sum = _mm_add_ps(sr[0], sr[1]);
        if constexpr (H == 1) _mm_store_ss(ds_r + (j - c0) * H, sum);
        else _mm_store_ps(ds_r + (j - c0) * H, sum);
      }
    if (da_l && da_r) {
      score_part_and_grads<VPF>(dwh, da_l, da_r, ds_l + int64_t(c0 - base.n0) * H, sr_chunk, wh, a_l, a_r, c0, c1);
      continue;
    }
    for (int32_t j = c0; j < c1; ++j) {
      float* dx = dwh + int64_t(j) * kRowF;               // (64)
      const float* sl = ds_l + int64_t(j - base.n0) * H;  // (H)
      const float* srj = sr_chunk + (j - c0) * H;         // (H)
#pragma GCC unroll 4
      for (int v = 0; v < kNV; ++v) {
        const V y = vfma(vset1(sl[v / VPF]), vload(a_l + v * kW), vload(dx + v * kW));
        vstore(dx + v * kW, vfma(vset1(srj[v / VPF]), vload(a_r + v * kW), y));
      }
    }
    if (da_l) attention_vector_grad<VPF>(da_l, ds_l + int64_t(c0 - base.n0) * H, wh + int64_t(c0) * kRowF, c1 - c0);
    if (da_r) attention_vector_grad<VPF>(da_r, sr_chunk, wh + int64_t(c0) * kRowF, c1 - c0);
  }
}

// gat_aggregate_backward for the tile shapes: per env block (backward_blocks), the column sweep,
// the block's softmax backward, then the score part; blocks of <= 32 nodes on dense tiles
// (dense_softmax_backward1 / 4: other sums' order than the two phases, within 1e-5 of them)
template <int VPF, bool Set>
void one_pass_columns(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* wh,
                      const float* s_l, const float* s_r, const float* a_l, const float* a_r, const CsrView& g,
                      const CsrTransposeView& gt, int32_t r0, int32_t r1) {
  constexpr int H = kNV / VPF;
  backward_blocks(g, gt, H, r0, r1, [](float*, float*, int32_t, int32_t, Base) {},
                  [&](float* dpre, float* ds_l, int32_t b, int32_t e, Base base) {
                    if constexpr (H == 1) {
                      // blocks of <= 32 nodes on dense tiles, as at H = 1 (E32 A27 sight one pass
                      // 52.1-52.5 -> 49.2-50.0 us; A3's joined blocks, ~1/8 of the tile on edges,
                      // run 0.94x: a condition excluding them moved the H = 1 code, 1.7 -> 2.7 us)
                      if (e - b <= 2 * kW) {
                        sweep_columns<VPF, Set, true>(dwh, dpre, dout, alpha, wh, gt, g.col_idx, b, e, base);
                        alignas(64) float ds_r[2 * kW];  // (e - b)
                        dense_softmax_backward1(ds_l, ds_r, dpre, s_l, s_r, b, e - b);
                        block_scores<VPF>(dwh, da_l, da_r, dpre, ds_l, wh, a_l, a_r, gt, b, e, base, ds_r);
                        return;
                      }
                    }
                    if constexpr (H == 4) {
                      // blocks of <= 32 nodes on dense tiles, as at H = 1 (E32 A27 sight one pass
                      // 52.1-52.5 -> 49.2-50.0 us; A3's joined blocks, ~1/8 of the tile on edges,
                      // run 0.94x: a condition excluding them moved the H = 1 code, 1.7 -> 2.7 us)
                      if (e - b <= 2 * kW) {
                        // head-block order where a node has > kHeadBlockEdges in-edges (A3's
                        // joined blocks, all in head-block order, ran 0.94-0.955x: the block's
                        // transposes for ~3 edges a node)
                        if (any_in_degree_over(gt.view.row_ptr, b, e, kHeadBlockEdges))
                          sweep_columns<VPF, Set, true, true>(dwh, dpre, dout, alpha, wh, gt, g.col_idx, b, e, base);
                        else
                          sweep_columns<VPF, Set, true>(dwh, dpre, dout, alpha, wh, gt, g.col_idx, b, e, base);
                        alignas(64) float ds_r[2 * kW * 4];  // (e - b, 4)
                        dense_softmax_backward4(ds_l, ds_r, dpre, s_l, s_r, b, e - b);
                        block_scores<VPF>(dwh, da_l, da_r, dpre, ds_l, wh, a_l, a_r, gt, b, e, base, ds_r);
                        return;
                      }
                      // dalpha one vector up the tile, dpre at its start (block_softmax_backward4)
                      if (int64_t(g.row_ptr[e] - g.row_ptr[b]) * H + kW <= kGatBlockTile) {
                        sweep_columns<VPF, Set>(dwh, dpre + kW, dout, alpha, wh, gt, g.col_idx, b, e, base);
                        block_softmax_backward4(dpre, dpre + kW, ds_l, alpha, s_l, s_r, g, b, e, base);
                        block_scores<VPF>(dwh, da_l, da_r, dpre, ds_l, wh, a_l, a_r, gt, b, e, base);
                        return;
                      }
                    }
                    sweep_columns<VPF, Set>(dwh, dpre, dout, alpha, wh, gt, g.col_idx, b, e, base);
                    const bool small = H == 1 && e - b <= 2 * kW;  // ds_r summed in the softmax backward
                    BlockDsr dsr;
                    alignas(64) float ds_r[2 * kW];  // (e - b) when small
                    block_softmax_backward<H>(dpre, ds_l, alpha, s_l, s_r, g, b, e, base, small ? &dsr : nullptr);
                    if (small) dsr.store(ds_r);
                    block_scores<VPF>(dwh, da_l, da_r, dpre, ds_l, wh, a_l, a_r, gt, b, e, base,
                                      small ? ds_r : nullptr);
                  });
}

// the tiles take concatenated heads with H·F = 64 and H = 1 (VPF 4) or H = 4 (VPF 1); else 0
inline int tile_vpf(int32_t H, int32_t F, bool mean_heads) {
  if (mean_heads || H * F != kRowF) return 0;
  return H == 1 ? 4 : H == 4 ? 1 : 0;
}

}  // namespace tile512
