// The SIMD sparse-row kernels (kernels/sparse_rows.h), written once over the vector vocabulary of
// kernels/vec_avx512.inc / vec_avx2.inc. sparse_rows_avx512.cpp and sparse_rows_avx2.cpp include
// the vocabulary, define compress_row (their ISA's compress), then include this file inside an
// anonymous namespace.
//
// The products run over column panels of up to 4 vectors (64 columns on AVX-512, 32 on AVX2),
// the last panel's last vector under a lane mask. A forward row keeps two accumulator sets
// (even and odd nonzeros), so consecutive FMAs into one vector are two nonzeros apart. Rows wider
// than kBlockCols (27m_vs_30m's 1,288) go through K in blocks (below); narrower rows (MMM2's 370)
// in one pass a row. (The product by columns, each gradient row summed in registers, measured
// the same as the row form: 3,730-3,739 against 3,733-3,764 µs, session 16; dropped.)

constexpr int32_t kPanelVecs = 4;
constexpr int32_t kPanel = kPanelVecs * kW;

// vector v of a panel row: whole, or the panel's last under the mask
template <int NV, bool Whole>
inline V sr_load(const float* p, int v, Mask last) {
  return Whole || v + 1 < NV ? vload(p + v * kW) : vload_m(p + v * kW, last);
}
template <int NV, bool Whole>
inline void sr_store(float* p, V x, int v, Mask last) {
  if (Whole || v + 1 < NV)
    vstore(p + v * kW, x);
  else
    vstore_m(p + v * kW, x, last);
}

// Σ of n floats (vector lanes, then vhsum)
inline float sr_sum(const float* a, int32_t n) {
  V s = vzero();
  int32_t j = 0;
  for (; j + kW <= n; j += kW) s = vadd(s, vload(a + j));
  if (j < n) s = vadd(s, vload_n(a + j, n - j));
  return vhsum(s);
}
// Σ (a − m)² of n floats
inline float sr_sum_sq_dev(const float* a, int32_t n, float m) {
  const V mv = vset1(m);
  V s = vzero();
  int32_t j = 0;
  for (; j + kW <= n; j += kW) {
    const V d = vsub(vload(a + j), mv);
    s = vfma(d, d, s);
  }
  if (j < n) {
    const V d = vkeep(vsub(vload_n(a + j, n - j), mv), mask_n(n - j));
    s = vfma(d, d, s);
  }
  return vhsum(s);
}

void ln_stats_impl(float* mean, float* rstd, const SparseRows& x) {
  for (int32_t r = 0; r < x.n; ++r) {
    const int32_t j0 = x.row_ptr[r], nz = x.row_ptr[r + 1] - j0;
    const float m = sr_sum(x.val + j0, nz) / float(x.K);
    const float zeros = float(x.K - nz) * m * m;
    mean[r] = m;
    rstd[r] = 1.0f / fsqrt((sr_sum_sq_dev(x.val + j0, nz, m) + zeros) / float(x.K) + kLnEps);
  }
}

// t[q] = val[q]·gamma[col[q]], q < 4, by one SSE multiply (SSE4.1: both ISAs' files have it)
inline void scaled4(float* t, const int32_t* col, const float* val, const float* gamma) {
  __m128 gm = _mm_load_ss(gamma + col[0]);
  gm = _mm_insert_ps(gm, _mm_load_ss(gamma + col[1]), 0x10);
  gm = _mm_insert_ps(gm, _mm_load_ss(gamma + col[2]), 0x20);
  gm = _mm_insert_ps(gm, _mm_load_ss(gamma + col[3]), 0x30);
  _mm_store_ps(t, _mm_mul_ps(_mm_loadu_ps(val), gm));
}

// one row's nonzeros in one block of K columns (those of [j, e) below kend, j advanced past
// them; Last: all of the rest): z = the block's partial sum Σ_j (val_j·gamma[col_j])·W[col_j]
// added to z's (First: to zero), the last block z = rstd·(Σ − mean·g) + c, so <First, Last> is a
// whole row's panel. Two accumulator sets (even / odd nonzeros of the block); W, g, c, z at the
// panel's column.
// Four nonzeros a step where the block holds them, their val·gamma by one 4-lane multiply (the
// scalar multiply and gamma load a nonzero were ~0.15 of the row form's ~1.25 ns a nonzero); same
// products, same FMAs in the same order, so the same bits. Harness on the bench's env rows
// (/tmp/obs/h.cpp, 256-row chunks, 64-byte aligned, min of 15, 3 rounds): 1.241-1.306 -> 1.206-1.245
// ns a nonzero, 1.191-1.194 with the cursor in a register; in the harness's copy an 8-lane gather
// of gamma 1.268 (copy 1.273), a 4-lane gather 1.30, pairs by one 2-lane multiply 1.23.
template <int NV, bool Whole, bool First, bool Last>
void forward_row_block(float* z, const int32_t* col, const float* val, int32_t& jr, int32_t e, int32_t kend,
                       const float* gamma, const float* W, int32_t N, float m, float s, const float* g, const float* c,
                       Mask last) {
  int32_t j = jr;  // the cursor in a register (through jr the compiler stored it every step)
  V a0[NV], a1[NV];
  for (int v = 0; v < NV; ++v) a0[v] = First ? vzero() : sr_load<NV, Whole>(z, v, last), a1[v] = vzero();
  for (; j + 3 < e && (Last || col[j + 3] < kend); j += 4) {
    alignas(16) float t[4];  // (4) val·gamma of nonzeros j .. j + 3
    scaled4(t, col + j, val + j, gamma);
    for (int q = 0; q < 4; q += 2) {
      const V x0 = vset1(t[q]), x1 = vset1(t[q + 1]);
      const float* w0 = W + int64_t(col[j + q]) * N;
      const float* w1 = W + int64_t(col[j + q + 1]) * N;
      for (int v = 0; v < NV; ++v) {
        a0[v] = vfma(x0, sr_load<NV, Whole>(w0, v, last), a0[v]);
        a1[v] = vfma(x1, sr_load<NV, Whole>(w1, v, last), a1[v]);
      }
    }
  }
  for (; j + 1 < e && (Last || col[j + 1] < kend); j += 2) {
    const V x0 = vset1(val[j] * gamma[col[j]]), x1 = vset1(val[j + 1] * gamma[col[j + 1]]);
    const float* w0 = W + int64_t(col[j]) * N;
    const float* w1 = W + int64_t(col[j + 1]) * N;
    for (int v = 0; v < NV; ++v) {
      a0[v] = vfma(x0, sr_load<NV, Whole>(w0, v, last), a0[v]);
      a1[v] = vfma(x1, sr_load<NV, Whole>(w1, v, last), a1[v]);
    }
  }
  if (j < e && (Last || col[j] < kend)) {
    const V x0 = vset1(val[j] * gamma[col[j]]);
    const float* w0 = W + int64_t(col[j]) * N;
    for (int v = 0; v < NV; ++v) a0[v] = vfma(x0, sr_load<NV, Whole>(w0, v, last), a0[v]);
    ++j;
  }
  jr = j;
  if constexpr (Last) {
    const V mv = vset1(m), sv = vset1(s);
    for (int v = 0; v < NV; ++v) {
      const V t = vfnma(mv, sr_load<NV, Whole>(g, v, last), vadd(a0[v], a1[v]));
      sr_store<NV, Whole>(z, vfma(sv, t, sr_load<NV, Whole>(c, v, last)), v, last);
    }
  } else {
    for (int v = 0; v < NV; ++v) sr_store<NV, Whole>(z, vadd(a0[v], a1[v]), v, last);
  }
}

// one row's nonzeros in one block of K columns (those of [j, e) below kend, j advanced past
// them; Last: all of the rest): dW[col_j] += val_j·(s·dy). Two nonzeros a step, then the odd one: the same
// updates in the same order (bitwise), the cursor in a register. Harness on the bench's env rows
// (/tmp/obs/p.cpp, 256-row chunks, min of 15, 4 rounds alternated): 1.696-1.739 -> 1.607-1.677 ns a
// nonzero (pairs with the cursor through jr: 1.745-1.761, slower); in the harness's copy four a
// step 1.73 against 1.74, a pair's loads before its stores 1.70 against 1.68.
template <int NV, bool Whole, bool Last>
void tmatmul_row_block(float* dW, const int32_t* col, const float* val, int32_t& jr, int32_t e, int32_t kend,
                       const float* dy, float s, int32_t N, Mask last) {
  int32_t j = jr;  // the cursor in a register
  V d[NV];
  for (int v = 0; v < NV; ++v) d[v] = vmul(vset1(s), sr_load<NV, Whole>(dy, v, last));
  for (; j + 1 < e && (Last || col[j + 1] < kend); j += 2) {  // two nonzeros a step (distinct dW rows)
    const V x0 = vset1(val[j]), x1 = vset1(val[j + 1]);
    float* p0 = dW + int64_t(col[j]) * N;
    float* p1 = dW + int64_t(col[j + 1]) * N;
    for (int v = 0; v < NV; ++v) sr_store<NV, Whole>(p0, vfma(x0, d[v], sr_load<NV, Whole>(p0, v, last)), v, last);
    for (int v = 0; v < NV; ++v) sr_store<NV, Whole>(p1, vfma(x1, d[v], sr_load<NV, Whole>(p1, v, last)), v, last);
  }
  for (; j < e && (Last || col[j] < kend); ++j) {
    const V x = vset1(val[j]);
    float* p = dW + int64_t(col[j]) * N;
    for (int v = 0; v < NV; ++v) sr_store<NV, Whole>(p, vfma(x, d[v], sr_load<NV, Whole>(p, v, last)), v, last);
  }
  jr = j;
}

// fn.template operator()<NV, Whole>(column offset, last mask) for each panel of N columns
template <typename F>
void for_panels(int32_t N, F&& fn) {
  for (int32_t o = 0; o < N; o += kPanel) {
    const int32_t w = std::min(kPanel, N - o), nv = (w + kW - 1) / kW;
    const bool whole = w == nv * kW;
    const Mask last = mask_n(w - (nv - 1) * kW);
    switch (nv * 2 + whole) {
      case 2: fn.template operator()<1, false>(o, last); break;
      case 3: fn.template operator()<1, true>(o, last); break;
      case 4: fn.template operator()<2, false>(o, last); break;
      case 5: fn.template operator()<2, true>(o, last); break;
      case 6: fn.template operator()<3, false>(o, last); break;
      case 7: fn.template operator()<3, true>(o, last); break;
      case 8: fn.template operator()<4, false>(o, last); break;
      default: fn.template operator()<4, true>(o, last); break;
    }
  }
}

// Rows of K > kBlockCols go in tiles of kRowTile rows and, within a tile, through K in blocks of
// kBlockCols columns: each tile row takes its nonzeros of the block (a cursor per row into its
// ascending columns), its z partial between blocks (the tile's z, 64 KB, through L2); the
// product's last block is the row form on each row's rest. Why (session 23, docs/kernels.md): in
// real 27m_vs_30m observations a live agent's row holds ~178 nonzeros (46% of the rows hold < 20),
// 45 KB of W rows at N = 64, about the 48 KB L1, and shares ~85% of its columns with the previous
// live row (the agents of an env see the same units): in one pass a row evicts what the next row
// reuses, while a row's half in each of two blocks (~92 nonzeros below column 768, ~90 above,
// ~23 KB) stays in L1 for the next row. (Synthetic rows of ~100 nonzeros with the same sharing run
// the one-pass form at the blocked form's rate, 1.24 ns.) Harness, 256-row calls, 64-byte aligned
// buffers: real rows forward 2.05 -> 1.29 ns a nonzero, product 2.32 -> 1.78; i.i.d. rows of the
// same density 1.67 -> 1.67 and 2.45 -> 2.33. Blocks of 128 columns (W rows of a block in L1
// whatever the rows) lost on every input (i.i.d. forward 1.69 -> 2.74 ns: each row-block's loop
// exit and z round trip cost more than the L2 fetches they save); 512 to 1,024 measured within 5%
// of 768 on real rows. A row's result depends on its own nonzeros only: not on the tile, the
// call's rows or the thread count.
constexpr int32_t kBlockCols = 768;
constexpr int32_t kRowTile = 256;

// the rows [t0, t1) of one panel through one block of K below kend
template <int NV, bool Whole, bool First, bool Last>
void forward_tile_block(float* z, const SparseRows& x, int32_t* cur, int32_t t0, int32_t t1, int32_t kend,
                        const float* mean, const float* rstd, const float* gamma, const float* W, const float* g,
                        const float* c, int32_t N, Mask last) {
  for (int32_t r = t0; r < t1; ++r) {
    int32_t& j = cur[r - t0];
    const int32_t e = x.row_ptr[r + 1];
    if (!First && !Last && !(j < e && x.col[j] < kend)) continue;  // nothing of this row in the block
    forward_row_block<NV, Whole, First, Last>(z + int64_t(r) * N, x.col, x.val, j, e, kend, gamma, W, N, mean[r],
                                              rstd[r], g, c, last);
  }
}

// one panel of the rows [t0, t1) block by block
template <int NV, bool Whole>
void forward_tile(float* z, const SparseRows& x, int32_t t0, int32_t t1, const float* mean, const float* rstd,
                  const float* gamma, const float* W, const float* g, const float* c, int32_t N, Mask last) {
  int32_t cur[kRowTile];  // (t1 - t0) each row's next nonzero
  for (int32_t r = t0; r < t1; ++r) cur[r - t0] = x.row_ptr[r];
  forward_tile_block<NV, Whole, true, false>(z, x, cur, t0, t1, kBlockCols, mean, rstd, gamma, W, g, c, N, last);
  int32_t kend = 2 * kBlockCols;
  for (; kend < x.K; kend += kBlockCols)
    forward_tile_block<NV, Whole, false, false>(z, x, cur, t0, t1, kend, mean, rstd, gamma, W, g, c, N, last);
  forward_tile_block<NV, Whole, false, true>(z, x, cur, t0, t1, kend, mean, rstd, gamma, W, g, c, N, last);
}

void ln_linear_forward_impl(float* z, const SparseRows& x, const float* mean, const float* rstd, const float* gamma,
                            const float* W, const float* g, const float* c, int32_t N) {
  for_panels(N, [&]<int NV, bool Whole>(int32_t o, Mask last) {
    if (x.K > kBlockCols) {
      for (int32_t t0 = 0; t0 < x.n; t0 += kRowTile)
        forward_tile<NV, Whole>(z + o, x, t0, std::min(x.n, t0 + kRowTile), mean, rstd, gamma, W + o, g + o, c + o, N,
                                last);
      return;
    }
    for (int32_t r = 0; r < x.n; ++r) {
      int32_t j = x.row_ptr[r];
      forward_row_block<NV, Whole, true, true>(z + int64_t(r) * N + o, x.col, x.val, j, x.row_ptr[r + 1], x.K, gamma,
                                               W + o, N, mean[r], rstd[r], g + o, c + o, last);
    }
  });
}

// one panel of the rows [t0, t1) block by block, the last block's rest of each row by tmatmul_row
template <int NV, bool Whole>
void tmatmul_tile(float* dW, const SparseRows& x, int32_t t0, int32_t t1, const float* s, const float* dy, int32_t N,
                  Mask last) {
  int32_t cur[kRowTile];  // (t1 - t0) each row's next nonzero
  for (int32_t r = t0; r < t1; ++r) cur[r - t0] = x.row_ptr[r];
  for (int32_t kend = kBlockCols; kend < x.K; kend += kBlockCols)
    for (int32_t r = t0; r < t1; ++r) {
      int32_t& j = cur[r - t0];
      const int32_t e = x.row_ptr[r + 1];
      if (!(j < e && x.col[j] < kend)) continue;  // nothing of this row in the block
      tmatmul_row_block<NV, Whole, false>(dW, x.col, x.val, j, e, kend, dy + int64_t(r) * N, s ? s[r] : 1.0f, N, last);
    }
  for (int32_t r = t0; r < t1; ++r) {
    int32_t& j = cur[r - t0];
    const int32_t e = x.row_ptr[r + 1];
    if (j < e) tmatmul_row_block<NV, Whole, true>(dW, x.col, x.val, j, e, x.K, dy + int64_t(r) * N, s ? s[r] : 1.0f, N, last);
  }
}

void tmatmul_acc_impl(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N) {
  for_panels(N, [&]<int NV, bool Whole>(int32_t o, Mask last) {
    if (x.K > kBlockCols) {
      for (int32_t t0 = 0; t0 < x.n; t0 += kRowTile)
        tmatmul_tile<NV, Whole>(dW + o, x, t0, std::min(x.n, t0 + kRowTile), s, dy + o, N, last);
      return;
    }
    for (int32_t r = 0; r < x.n; ++r) {
      int32_t j = x.row_ptr[r];
      tmatmul_row_block<NV, Whole, true>(dW + o, x.col, x.val, j, x.row_ptr[r + 1], x.K, dy + int64_t(r) * N + o,
                                         s ? s[r] : 1.0f, N, last);
    }
  });
}

int64_t count_nonzeros_impl(const float* x, int32_t n, int32_t K, int32_t* widest) {
  int64_t total = 0;
  int32_t most = 0;
  for (int32_t r = 0; r < n; ++r) {
    const int32_t k = count_row(x + int64_t(r) * K, K);
    total += k, most = std::max(most, k);
  }
  if (widest) *widest = most;
  return total;
}

int64_t compress_rows_impl(int32_t* row_ptr, int32_t* col, float* val, const float* x, int32_t n, int32_t K,
                           int64_t max_nnz, int32_t max_row) {
  int64_t p = 0;
  row_ptr[0] = 0;
  for (int32_t r = 0; r < n; ++r) {
    const int32_t k = compress_row(col + p, val + p, x + int64_t(r) * K, K);
    p += k;
    if (k > max_row || p > max_nnz) return -1;
    row_ptr[r + 1] = static_cast<int32_t>(p);
  }
  return p;
}
