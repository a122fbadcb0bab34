// AVX2 row tiles for the wide GAT shapes with one 8-vector row (NV = 8: H = 1, F = 64 and
// H = 4, F = 16, the model's shapes at C = 64). Included by gat_avx2.cpp after gat_simd_impl.inc,
// inside its anonymous namespace. Same arithmetic, operation for operation, as the wide form of
// gat_simd_impl.inc as GCC compiles it (the products' sums written as the FMAs it contracts them
// to), so results are bitwise those of aggregate_*_wide<8, VPF> but for the softmax's exp,
// which is exp_fast_ps here (session 8: ~3 ulp, within the tests' 1e-5 of the reference); what
// changes is where the values live:
// - a row's (edges x heads) block goes through the softmax in an aligned stack tile with whole
//   vector stores (the wide form wrote and re-read it in alpha / dpre with masked stores, which
//   are slow on AMD cores, three times per row), and alpha / dpre are stored once;
// - s_r of a vector's lanes: eight scalar loads (H = 1) or two 4-float loads (H = 4, two edges);
// - backward_rows' per-edge dot products are reduced eight at a time into one vector of the
//   block (the vhsum / vhsum4 trees laid out across lanes), so dalpha never leaves registers;
// - backward_cols keeps only the in-edge sums in registers (16 ymm: the wide form also held the
//   dWh row there and spilled ds_r to the stack every edge), in chunks of nodes after which
//   da_l / da_r are accumulated in registers (not loaded and stored per node).
// The tail vector of a row is stored whole when the lanes past the row belong to later rows of
// the caller's range [r0, r1) (they are overwritten when those rows are done); else masked.

constexpr int kTileVecs = 32;  // rows of up to 32 block vectors (H1: 256 edges, H4: 64) use a tile
constexpr int kBatch = 4;      // rows per batch: their softmax chains, then their edge loops

// s_l[i] of every lane of a block vector (lane l: head l % H)
template <int H>
inline V tile_s_l(const float* s_l, int32_t i) {
  if constexpr (H == 1) return _mm256_set1_ps(s_l[i]);
  else return _mm256_broadcast_ps(reinterpret_cast<const __m128*>(s_l + int64_t(i) * 4));
}

// s_r of the lanes of the block vector starting at edge q of a row ending at p1 (lanes past the
// row hold s_r of a valid node; callers mask them)
template <int H>
inline V tile_s_r(const float* s_r, const int32_t* col, int32_t q, int32_t p1) {
  if constexpr (H == 1) {
    // eight scalar loads (cheaper than vgatherdps on AMD cores); past the row, its last edge again
    const int32_t* c = col + q;
    if (q + kW <= p1)
      return _mm256_setr_ps(s_r[c[0]], s_r[c[1]], s_r[c[2]], s_r[c[3]], s_r[c[4]], s_r[c[5]], s_r[c[6]], s_r[c[7]]);
    const int32_t m = p1 - q - 1;  // last edge of the row, in [0, 7)
    auto at = [&](int l) { return s_r[c[l < m ? l : m]]; };
    return _mm256_setr_ps(at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7));
  } else {
    const int32_t q1 = q + 1 < p1 ? q + 1 : q;
    const __m128 lo = _mm_loadu_ps(s_r + int64_t(col[q]) * 4), hi = _mm_loadu_ps(s_r + int64_t(col[q1]) * 4);
    return _mm256_insertf128_ps(_mm256_castps128_ps256(lo), hi, 1);
  }
}

// store block vector k of a row (n lanes, first lane at dst) whole when lanes up to lim may be
// written, else its lanes below n
inline void tile_store(float* dst, int32_t k, int32_t n, int64_t room, V x) {
  if (k + kW <= n || k + kW <= room) vstore(dst + k, x);
  else vstore_n(dst + k, x, n - k);
}

// row i's alpha (all heads) into tile t and alpha: aggregate_forward_wide's row_softmax_block
template <int H>
inline void tile_softmax(float* t, float* alpha, const float* s_l, const float* s_r, const int32_t* col, int32_t i,
                         int32_t p0, int32_t p1, int64_t lim) {
  const int32_t n = (p1 - p0) * H;
  const V vsl = tile_s_l<H>(s_l, i);
  V vmx = vset1(-INFINITY);
  for (int32_t k = 0; k < n; k += kW) {
    const V pre = vadd(vsl, tile_s_r<H>(s_r, col, p0 + k / H, p1));
    const V e = vmax(pre, vmul(pre, vset1(kSlope)));  // LeakyReLU, as leaky()
    vstore(t + k, e);
    vmx = vmax(vmx, k + kW <= n ? e : vselect(mask_n(n - k), e, vset1(-INFINITY)));
  }
  const V vm = vfold_heads_max<H>(vmx);
  V vs = vzero();
  for (int32_t k = 0; k < n; k += kW) {
    V e = vexp_fast(vsub(vload(t + k), vm));
    if (k + kW > n) e = vkeep(e, mask_n(n - k));
    vstore(t + k, e);
    vs = vadd(vs, e);
  }
  const V vinv = vdiv(vset1(1.f), vfold_heads_sum<H>(vs));
  float* a = alpha + int64_t(p0) * H;  // ((p1 - p0) * H)
  const int64_t room = lim - int64_t(p0) * H;
  for (int32_t k = 0; k < n; k += kW) {
    const V x = vmul(vload(t + k), vinv);
    vstore(t + k, x);
    tile_store(a, k, n, room, x);
  }
}

template <int VPF>
void tile_forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                  int32_t r0, int32_t r1) {
  constexpr int NV = 8, H = NV / VPF, HF = NV * kW;
  alignas(32) float tiles[kBatch][kTileVecs * kW];
  const int64_t lim = int64_t(g.row_ptr[r1]) * H;
  // row i's alpha: in tile t when it fits, else (long rows) in alpha only
  auto softmax_row = [&](int32_t i, float* t) -> const float* {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    if ((p1 - p0) * H > kTileVecs * kW) {
      row_softmax_block<H>(alpha, s_l, s_r, g.col_idx, i, p0, p1);
      return alpha + int64_t(p0) * H;
    }
    if (p1 > p0) tile_softmax<H>(t, alpha, s_l, s_r, g.col_idx, i, p0, p1, lim);
    return t;
  };
  for (int32_t b0 = r0; b0 < r1; b0 += kBatch) {
    const int32_t b1 = b0 + kBatch < r1 ? b0 + kBatch : r1;
    const float* a[kBatch];  // row b0 + r's ((p1 - p0) * H) alpha
    for (int32_t i = b0; i < b1; ++i) a[i - b0] = softmax_row(i, tiles[i - b0]);
    for (int32_t i = b0; i < b1; ++i) {
      const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
      V acc[NV];
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[v] = vzero();
      for (int32_t p = p0; p < p1; ++p)
        edge_fma<NV, VPF>(acc, a[i - b0] + int64_t(p - p0) * H, wh + int64_t(g.col_idx[p]) * HF);
      float* o = out + int64_t(i) * HF;  // (H·F)
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) vstore(o + v * kW, acc[v]);
    }
  }
}

// lo + hi halves of one vector (the first step of vhsum)
inline __m128 half_sum(V v) { return _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1)); }
inline V pair(__m128 lo, __m128 hi) { return _mm256_insertf128_ps(_mm256_castps128_ps256(lo), hi, 1); }

// H = 1: the dot products of gi with the rows of edges q.. (up to 8, fewer at the row's end) as
// one vector, lane l = vhsum(Σ_v gi_v·x_v) of edge q + l, by vhsum's tree in lanes
inline V dots8_h1(const V* gi, const float* wh, const int32_t* col, int32_t q, int32_t p1) {
  __m128 s[kW];
#pragma GCC unroll 8
  for (int l = 0; l < kW; ++l) {
    if (q + l >= p1) {
      s[l] = _mm_setzero_ps();
      continue;
    }
    const float* x = wh + int64_t(col[q + l]) * 64;  // (64)
    V hs = vfma(gi[0], vload(x), vmul(gi[1], vload(x + kW)));
#pragma GCC unroll 8
    for (int v = 2; v < 8; ++v) hs = vfma(gi[v], vload(x + v * kW), hs);
    s[l] = half_sum(hs);
  }
  // lanes (e0 | e4), (e1 | e5), (e2 | e6), (e3 | e7): s0 + s2, s1 + s3, then their sum
  const V w04 = pair(s[0], s[4]), w15 = pair(s[1], s[5]), w26 = pair(s[2], s[6]), w37 = pair(s[3], s[7]);
  const V x0 = vadd(_mm256_shuffle_ps(w04, w15, 0x44), _mm256_shuffle_ps(w04, w15, 0xEE));
  const V x1 = vadd(_mm256_shuffle_ps(w26, w37, 0x44), _mm256_shuffle_ps(w26, w37, 0xEE));
  return vadd(_mm256_shuffle_ps(x0, x1, 0x88), _mm256_shuffle_ps(x0, x1, 0xDD));
}

// H = 4 (F = 16): the per-head dot products of edges q and q + 1 (if < p1) as one vector, lanes
// 4e + h, by vhsum4's tree
inline V dots2_h4(const V* gi, const float* wh, const int32_t* col, int32_t q, int32_t p1) {
  __m128 s[2];
#pragma GCC unroll 2
  for (int e = 0; e < 2; ++e) {
    if (q + e >= p1) {
      s[e] = _mm_setzero_ps();
      continue;
    }
    const float* x = wh + int64_t(col[q + e]) * 64;  // (64)
    V hs[4];
#pragma GCC unroll 4
    for (int h = 0; h < 4; ++h) hs[h] = vfma(gi[2 * h], vload(x + 2 * h * kW), vmul(gi[2 * h + 1], vload(x + (2 * h + 1) * kW)));
    s[e] = half_sum(_mm256_hadd_ps(_mm256_hadd_ps(hs[0], hs[1]), _mm256_hadd_ps(hs[2], hs[3])));
  }
  return pair(s[0], s[1]);
}

// row i's dalpha block into tile d: aggregate_backward_rows_wide's dot products
template <int H>
inline void tile_dots(float* d, const float* dout, const float* wh, const int32_t* col, int32_t i, int32_t p0,
                      int32_t p1) {
  V gi[8];
#pragma GCC unroll 8
  for (int v = 0; v < 8; ++v) gi[v] = vload(dout + int64_t(i) * 64 + v * kW);
  const int32_t n = (p1 - p0) * H;
  for (int32_t k = 0; k < n; k += kW) {
    const int32_t q = p0 + k / H;
    vstore(d + k, H == 1 ? dots8_h1(gi, wh, col, q, p1) : dots2_h4(gi, wh, col, q, p1));
  }
}

// through the softmax and the LeakyReLU from tile d (row i's dalpha): row_softmax_backward_block
template <int H>
inline void tile_softmax_backward(float* dpre, float* ds_l, const float* d, const float* alpha, const float* s_l,
                                  const float* s_r, const int32_t* col, int32_t i, int32_t p0, int32_t p1, int64_t lim,
                                  Base base) {
  const int32_t n = (p1 - p0) * H;
  const float* a = alpha + int64_t(p0) * H;  // ((p1 - p0) * H)
  auto alpha_at = [&](int32_t k) { return k + kW <= n ? vload(a + k) : vload_n(a + k, n - k); };
  V vc = vzero();
  for (int32_t k = 0; k < n; k += kW) vc = vfma(alpha_at(k), vload(d + k), vc);
  vc = vfold_heads_sum<H>(vc);
  const V vsl = tile_s_l<H>(s_l, i);
  float* o = dpre + (p0 - base.e0) * H;  // ((p1 - p0) * H)
  const int64_t room = lim - int64_t(p0) * H;
  V vsum = vzero();
  for (int32_t k = 0; k < n; k += kW) {
    const V de = vmul(alpha_at(k), vsub(vload(d + k), vc));
    const V pre = vadd(vsl, tile_s_r<H>(s_r, col, p0 + k / H, p1));
    V gr = vmul(de, vselect(vgt(pre, vzero()), vset1(1.f), vset1(kSlope)));
    if (k + kW > n) gr = vkeep(gr, mask_n(n - k));
    tile_store(o, k, n, room, gr);
    vsum = vadd(vsum, gr);
  }
  const V sl = vfold_heads_sum<H>(vsum);
  if constexpr (H == 1) ds_l[i - base.n0] = _mm256_cvtss_f32(sl);
  else _mm_storeu_ps(ds_l + int64_t(i - base.n0) * 4, _mm256_castps256_ps128(sl));
}

template <int VPF>
void tile_backward_rows(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh,
                        const float* s_l, const float* s_r, const CsrView& g, int32_t r0, int32_t r1,
                        Base base = {}) {
  constexpr int H = 8 / VPF;
  alignas(32) float tiles[kBatch][kTileVecs * kW];
  const int64_t lim = int64_t(g.row_ptr[r1]) * H;
  auto fits = [&](int32_t i) { return (g.row_ptr[i + 1] - g.row_ptr[i]) * H <= kTileVecs * kW; };
  // a long row, in place: the wide form's dot products into dpre, then its second pass there
  auto long_row = [&](int32_t i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    V gi[8];
#pragma GCC unroll 8
    for (int v = 0; v < 8; ++v) gi[v] = vload(dout + int64_t(i) * 64 + v * kW);
    for (int32_t p = p0; p < p1; ++p) {
      const float* x = wh + int64_t(g.col_idx[p]) * 64;  // (64)
      V prod[8];
#pragma GCC unroll 8
      for (int v = 0; v < 8; ++v) prod[v] = vmul(gi[v], vload(x + v * kW));
      head_sums<8, VPF>(prod, dpre + (p - base.e0) * H);
    }
    row_softmax_backward_block<H>(dpre + (p0 - base.e0) * H, ds_l + int64_t(i - base.n0) * H, alpha, s_l, s_r,
                                  g.col_idx, i, p0, p1);
  };
  for (int32_t b0 = r0; b0 < r1; b0 += kBatch) {
    const int32_t b1 = b0 + kBatch < r1 ? b0 + kBatch : r1;
    for (int32_t i = b0; i < b1; ++i)
      if (fits(i)) tile_dots<H>(tiles[i - b0], dout, wh, g.col_idx, i, g.row_ptr[i], g.row_ptr[i + 1]);
    // dpre is written in row order (a tail vector stored whole is overwritten by the next rows)
    for (int32_t i = b0; i < b1; ++i) {
      const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
      if (p1 == p0)
        for (int h = 0; h < H; ++h) ds_l[int64_t(i - base.n0) * H + h] = 0.f;
      else if (fits(i))
        tile_softmax_backward<H>(dpre, ds_l, tiles[i - b0], alpha, s_l, s_r, g.col_idx, i, p0, p1, lim, base);
      else
        long_row(i);
    }
  }
}

// da[v] += s[j, head of v]·x_j[v] over nodes j = 0..n of a chunk, in node order, in registers
template <int VPF>
inline void attention_vector_grad(float* da, const float* s, const float* x, int32_t n) {
  constexpr int NV = 8, H = NV / VPF;
  V acc[NV];
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) acc[v] = vload(da + v * kW);
  for (int32_t j = 0; j < n; ++j) {
    V sh[H];
#pragma GCC unroll 4
    for (int h = 0; h < H; ++h) sh[h] = vset1(s[j * H + h]);
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[v] = vfma(sh[v / VPF], vload(x + int64_t(j) * 64 + v * kW), acc[v]);
  }
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) vstore(da + v * kW, acc[v]);
}

constexpr int kColChunk = 64;       // nodes per chunk of backward_cols (their ds_r on the stack)
constexpr int kColPrefetch = 16;    // in-edges ahead whose alpha / dpre backward_cols prefetches

// Set: dwh rows written (the in-edge sums from 0, dwh not read), else accumulated
template <int VPF, bool Set = false>
void tile_backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                        const float* dpre, const float* ds_l, const float* wh, const float* a_l, const float* a_r,
                        const CsrTransposeView& gt, int32_t r0, int32_t r1, Base base = {}) {
  constexpr int NV = 8, H = NV / VPF, HF = NV * kW;
  alignas(16) float ds_r[kColChunk * H];  // (chunk, H)
  const int32_t t_last = gt.view.row_ptr[r1] - 1;  // the range's last in-edge
  for (int32_t c0 = r0; c0 < r1; c0 += kColChunk) {
    const int32_t c1 = c0 + kColChunk < r1 ? c0 + kColChunk : r1;
    for (int32_t j = c0; j < c1; ++j) {
      const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
      // Σ alpha_ij g_i over in-edges (i -> j), and ds_r[j] = Σ dpre_ij (per head)
      V acc[NV];
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[v] = vzero();
      float sr1 = 0.f;
      __m128 sr4 = _mm_setzero_ps();
      for (int32_t t = t0; t < t1; ++t) {
        // alpha / dpre are read in the permuted (forward) edge order, which the hardware
        // prefetchers do not follow: at E3200 H4 (4 edges per cache line) this pass took 40% of
        // the time, 24% at E32; prefetch the edge kColPrefetch in-edges ahead (H1, 16 edges per
        // line, gained nothing)
        if constexpr (H > 1) {
          const int64_t ep = int64_t(gt.perm[t + kColPrefetch < t_last ? t + kColPrefetch : t_last]) * H;
          _mm_prefetch(reinterpret_cast<const char*>(alpha + ep), _MM_HINT_T0);
          if (!base.tile) _mm_prefetch(reinterpret_cast<const char*>(dpre + ep), _MM_HINT_T0);
        }
        const int64_t e = int64_t(gt.perm[t]) * H, ed = e - base.e0 * H;
        if constexpr (H == 1) sr1 += dpre[ed];
        else sr4 = _mm_add_ps(sr4, _mm_loadu_ps(dpre + ed));
        edge_fma<NV, VPF>(acc, alpha + e, dout + int64_t(gt.view.col_idx[t]) * HF);
      }
      float* sr = ds_r + (j - c0) * H;  // (H)
      if constexpr (H == 1) sr[0] = sr1;
      else _mm_store_ps(sr, sr4);
      // score part
      float* dx = dwh + int64_t(j) * HF;                  // (H·F)
      const float* sl = ds_l + int64_t(j - base.n0) * H;  // (H)
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) {
        const V d0 = Set ? vzero() : vload(dx + v * kW);
        const V y = vfma(vset1(sl[v / VPF]), vload(a_l + v * kW), vadd(d0, acc[v]));
        vstore(dx + v * kW, vfma(vset1(sr[v / VPF]), vload(a_r + v * kW), y));
      }
    }
    // the attention-vector gradients of the chunk's nodes (the wide form's per-node updates, in
    // the same order, kept in registers instead of reloaded from da_l / da_r per node)
    if (da_l) attention_vector_grad<VPF>(da_l, ds_l + int64_t(c0 - base.n0) * H, wh + int64_t(c0) * HF, c1 - c0);
    if (da_r) attention_vector_grad<VPF>(da_r, ds_r, wh + int64_t(c0) * HF, c1 - c0);
  }
}

// the tiled kernels take concatenated heads with H·F = 64, H = 1 or 4
inline int tile_vpf(int32_t H, int32_t F, bool mean_heads) {
  if (mean_heads || H * F != 64) return 0;
  return H == 1 ? 8 : H == 4 ? 2 : 0;
}
