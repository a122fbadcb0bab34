// The SIMD softmax family and categorical kernels, written once over the vector vocabulary of
// kernels/vec_avx512.inc / vec_avx2.inc (included before this file inside an anonymous namespace
// of distributions_avx512.cpp / distributions_avx2.cpp). A row of K logits is nv = ceil(K / kW)
// vectors; availability is a lane mask built from the uint8 mask row (and the row's tail), so
// unavailable lanes are never branched on: they are loaded as 0, excluded from the max and the
// sum by selects, and written as exactly 0 (probabilities) or kMaskedLogit (log-probabilities).
// Rows of up to kGroupMaxNv vectors go four at a time (a group): the four rows' max, sum and log
// reductions are independent chains the core overlaps (one row alone is a chain of dependent
// horizontal reductions, ~150 cycles for 36 logits), and exp(z - max) is kept in registers for
// the probabilities (p = e / Σe: one exp per entry, not two). Wider rows go one at a time
// (the *_by_row kernels). The categorical and log-softmax forwards take rows in lanes instead
// (their section below); the backwards go row by row or in groups, the categorical's at K >= kW
// as one flat run of vectors (categorical_backward_flat). Each row's arithmetic is the same in
// every group slot (vhsum4 and vhmax4 reduce each of their four vectors by the same tree), so
// results do not depend on how [r0, r1) falls into groups: 1 vs 2 threads stay bit-identical.
// Rows follow each other in memory, so a row's last vector is loaded and stored whole wherever
// the next row of [r0, r1) comes after it (Spill below): only the range's last row goes through
// the tail mask (rows shorter than a vector: every row). Spilled lanes are cut away before any
// arithmetic reaches the row's lanes, so both ways give the same bits. The including TU defines
// vexp_dist(V) and vexp_dist(V, Mask keep) (0 outside keep), the exp these kernels use (AVX2:
// exp_fast_ps, AVX-512: vexp_lut without its upper clamp, lanes16: vexp); x <= 0 on every lane
// that counts; and vexp_dist_in(V, Mask keep), the same where every keep lane holds x > -87
// (AVX-512: no lower clamp either).
// The references are kernels/ref/distributions_ref.h.

// the lanes of vector v of a row that exist (< K) and are available
struct Row {
  int32_t K, nv;
  int tail;  // lanes in the last vector
};
inline Row row_of(int32_t K) {
  const int32_t nv = (K + kW - 1) / kW;
  return {K, nv, int(K - (nv - 1) * kW)};
}
inline int lanes(const Row& r, int v) { return v + 1 < r.nv ? kW : r.tail; }
inline Mask avail_lanes(const uint8_t* mrow, const Row& r, int v) {
  return mrow ? mask_bytes(mrow + v * kW, lanes(r, v)) : mask_n(lanes(r, v));
}
// Vector v of a row in memory: whole vectors with plain loads and stores, only a last vector the
// row ends inside under the tail mask (an AVX2 masked store costs ~12 cycles on Zen 1). Lanes a
// row does not have available are selected away after the load, or keep their old value by a
// select before the store, never skipped by the memory access. NV = 0: the width is r.nv.
// Spill: the row is followed by a row of the same call at least a vector long (K >= kW), so its
// last vector is accessed whole (lanes past K are the next row's: selected away after the load; a
// store over them comes before that row's own store, or writes them back unchanged).
template <int NV = 0, bool Spill = false>
inline bool whole(const Row& r, int v) { return Spill || v + 1 < (NV ? NV : r.nv) || r.tail == kW; }
template <int NV = 0, bool Spill = false>
inline V row_load(const float* p, const Row& r, int v) {
  return whole<NV, Spill>(r, v) ? vload(p + v * kW) : vload_n(p + v * kW, r.tail);
}
template <int NV = 0, bool Spill = false>
inline void row_store(float* p, V x, const Row& r, int v) {
  if (whole<NV, Spill>(r, v))
    vstore(p + v * kW, x);
  else
    vstore_n(p + v * kW, x, r.tail);
}
// x on the lanes of vector v that the row has, d past its end (a spilled store writes the next
// row's d back unchanged)
template <int NV = 0, bool Spill = false>
inline V row_keep(V x, V d, const Row& r, int v) {
  return Spill && v + 1 == (NV ? NV : r.nv) && r.tail < kW ? vselect(mask_n(r.tail), x, d) : x;
}

// log-sum-exp of the available entries of z (K); e (K) receives exp(z - max) (0 where
// unavailable or beyond K is not written). Returns -inf when nothing is available.
inline float row_lse(float* e, const float* z, const uint8_t* mrow, const Row& r) {
  V vmx = vset1(-INFINITY);
  for (int v = 0; v < r.nv; ++v) {
    const Mask a = avail_lanes(mrow, r, v);
    vmx = vmax(vmx, vselect(a, row_load(z, r, v), vset1(-INFINITY)));
  }
  const float m = vhmax(vmx);
  if (m == -INFINITY) return m;
  const V vm = vset1(m);
  V vs = vzero();
  for (int v = 0; v < r.nv; ++v) {
    const Mask a = avail_lanes(mrow, r, v);
    const V x = vexp_dist(vsub(row_load(z, r, v), vm), a);
    row_store(e, x, r, v);
    vs = vadd(vs, x);
  }
  return m + logf(vhsum(vs));
}

void softmax_forward_by_row(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float lse = row_lse(p + o, z + o, mrow, r);
    // p = exp(z - lse) on available lanes, 0 elsewhere (e holds exp(z - max) already)
    const V vl = vset1(lse);
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = lse == -INFINITY ? mask_n(0) : avail_lanes(mrow, r, v);
      row_store(p + o, vexp_dist(vsub(row_load(z + o, r, v), vl), a), r, v);
    }
  }
}

void softmax_backward_by_row(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    V vd = vzero();
    for (int v = 0; v < r.nv; ++v) vd = vfma(row_load(p + o, r, v), row_load(dp + o, r, v), vd);
    const V dot = vset1(vhsum(vd));
    for (int v = 0; v < r.nv; ++v)
      row_store(dz + o, vfma(row_load(p + o, r, v), vsub(row_load(dp + o, r, v), dot), row_load(dz + o, r, v)), r, v);
  }
}

void log_softmax_forward_by_row(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float lse = row_lse(logp + o, z + o, mrow, r);  // (logp as scratch for exp)
    const V vl = vset1(lse), masked = vset1(kMaskedLogit);
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = avail_lanes(mrow, r, v);
      row_store(logp + o, vselect(a, vsub(row_load(z + o, r, v), vl), masked), r, v);
    }
  }
}

void log_softmax_backward_by_row(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    V vs = vzero();
    for (int v = 0; v < r.nv; ++v) vs = vadd(vs, vkeep(row_load(dlogp + o, r, v), avail_lanes(mrow, r, v)));
    const V sum = vset1(vhsum(vs));
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = avail_lanes(mrow, r, v);
      const V g = vfnma(vexp_dist(row_load(logp + o, r, v)), sum, row_load(dlogp + o, r, v));
      const V d = row_load(dz + o, r, v);
      row_store(dz + o, vselect(a, vadd(d, g), d), r, v);
    }
  }
}

void categorical_forward_by_row(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    // max over available lanes, then Σe and Σe·d, d = z - max, e = exp(d) (none available: lse -inf, H 0)
    V vmx = vset1(-INFINITY);
    for (int v = 0; v < r.nv; ++v) vmx = vmax(vmx, vselect(avail_lanes(mrow, r, v), row_load(z + o, r, v), vset1(-INFINITY)));
    const float m = vhmax(vmx);
    float l = -INFINITY, h = 0.f;
    if (m != -INFINITY) {
      const V vm = vset1(m);
      V vs = vzero(), ve = vzero();
      for (int v = 0; v < r.nv; ++v) {
        const Mask a = avail_lanes(mrow, r, v);
        const V d = vkeep(vsub(row_load(z + o, r, v), vm), a);
        const V e = vexp_dist(d, a);
        vs = vadd(vs, e);
        ve = vfma(e, d, ve);
      }
      const float sum = vhsum(vs), ls = logf(sum);
      l = m + ls;
      h = ls - vhsum(ve) / sum;  // H = -Σ p (d - log Σe)
    }
    lse[i] = l;
    if (entropy) entropy[i] = h;
    if (logp_a) {
      const int32_t act = actions[i];
      logp_a[i] = (!mrow || mrow[act]) && l != -INFINITY ? z[o + act] - l : kMaskedLogit;
    }
  }
}


// ---- four rows at a time ----

constexpr int kGroupRows = 4;

// lanes() / avail_lanes() for a row of NV vectors known at compile time (NV = 0: r.nv)
template <int NV>
inline int lanes_nv(const Row& r, int v) {
  return v + 1 < (NV ? NV : r.nv) ? kW : r.tail;
}
// Spill: the mask row's last vector is read as kW bytes (the next row's follow it) and cut to the
// row's lanes, instead of byte by byte
template <int NV, bool Spill = false>
inline Mask avail_lanes_nv(const uint8_t* mrow, const Row& r, int v) {
  const int n = lanes_nv<NV>(r, v);
  if (!mrow) return mask_n(n);
  if (Spill && n < kW) return mand(mask_bytes(mrow + v * kW, kW), mask_n(n));
  return mask_bytes(mrow + v * kW, n);
}
constexpr int kGroupMaxNv = 5;  // AVX-512: K <= 80, AVX2: K <= 40

// rows i .. i + n - 1 (n <= 4); slots >= n repeat row i (computed, never written)
struct Group {
  int64_t o[kGroupRows];  // row offsets (row · K)
  int n;
};
inline Group group_at(int32_t i, int32_t r1, int32_t K) {
  Group g;
  g.n = r1 - i < kGroupRows ? int(r1 - i) : kGroupRows;
  for (int s = 0; s < kGroupRows; ++s) g.o[s] = int64_t(s < g.n ? i + s : i) * K;
  return g;
}

// Software prefetch of the rows a prefetch distance ahead of a group, for each array a kernel
// streams: at the PPO batch (86,400 rows) the hardware prefetchers alone keep 4-6 interleaved
// streams at ~9 GB/s, a quarter of the measured triad bandwidth.
constexpr int32_t kPrefetchRows = 32;
template <typename T>
inline void prefetch_rows(const T* a, int32_t i, int32_t r1, int32_t K, int32_t n) {
  const int32_t p = i + kPrefetchRows;
  if (!a || p >= r1) return;
  const char* b = reinterpret_cast<const char*>(a + int64_t(p) * K);
  const char* e = reinterpret_cast<const char*>(a + int64_t(p + n < r1 ? p + n : r1) * K);
  for (; b < e; b += 64) _mm_prefetch(b, _MM_HINT_T0);
}

// the call's rows stream from memory (more than 1 MB of them for the arrays the kernel reads and
// writes, bytes per entry): only then do software prefetches pay (an L2-resident call, M = 864,
// ran ~4% slower with them)
inline bool streams_from_memory(int32_t r0, int32_t r1, int32_t K, int bytes_per_entry) {
  return int64_t(r1 - r0) * K * bytes_per_entry > (int64_t{1} << 20);
}

// exp(z - max) of a group's rows over their available lanes, and the rows' log-sum-exp; the
// per-row scalars live in lanes 0..3 of vectors (no round trip through memory)
template <int NV>
struct GroupExp {
  Mask a[kGroupRows][NV];  // available lanes (none in a row with nothing available)
  V x[kGroupRows][NV];     // z - max
  V e[kGroupRows][NV];     // exp(z - max) on available lanes, 0 elsewhere
  V lsum, inv, lse;        // lane s: log Σe, 1 / Σe, max + log Σe of row s
  int empty;               // bit s: row s has nothing available (lse = -inf)
};
template <int NV, bool S>
inline void group_exp(GroupExp<NV>& G, const float* z, const uint8_t* mask, const Row& r, const Group& gr) {
  V mx[kGroupRows];
  for (int s = 0; s < kGroupRows; ++s) {
    const uint8_t* mrow = mask ? mask + gr.o[s] : nullptr;
    mx[s] = vset1(-INFINITY);
    for (int v = 0; v < NV; ++v) {
      G.a[s][v] = avail_lanes_nv<NV, S>(mrow, r, v);
      G.x[s][v] = vselect(G.a[s][v], row_load<NV, S>(z + gr.o[s], r, v), vset1(-INFINITY));
      mx[s] = vmax(mx[s], G.x[s][v]);
    }
  }
  const V m = vhmax4_v(mx[0], mx[1], mx[2], mx[3]);
  G.empty = ~mask_bits(vgt(m, vset1(-INFINITY))) & ((1 << kGroupRows) - 1);
  V vs[kGroupRows];
  for (int s = 0; s < kGroupRows; ++s) {
    const V vm = vbroadcast_lane(m, s);
    vs[s] = vzero();
    for (int v = 0; v < NV; ++v) {
      G.x[s][v] = vsub(G.x[s][v], vm);
      G.e[s][v] = vexp_dist(G.x[s][v], G.a[s][v]);
      vs[s] = vadd(vs[s], G.e[s][v]);
    }
  }
  // the four logs and reciprocals in one vector each (lanes beyond the group's rows are unused)
  const V sum = vselect(mask_n(kGroupRows), vhsum4_v(vs[0], vs[1], vs[2], vs[3]), vset1(1.f));
  G.lsum = vlog(sum);
  G.inv = vdiv(vset1(1.f), sum);
  G.lse = vadd(m, G.lsum);
  for (int s = 0; s < kGroupRows; ++s)
    if (G.empty >> s & 1)
      for (int v = 0; v < NV; ++v) G.a[s][v] = mask_n(0);
}

// f(group, its first row, spill) over [r0, r1) a group at a time; spill is std::true_type when
// a row of the call (K >= kW) follows the group's last row (its rows' last vectors are accessed whole)
template <typename F>
void for_groups(int32_t r0, int32_t r1, int32_t K, F&& f) {
  for (int32_t i = r0; i < r1; i += kGroupRows) {
    const Group gr = group_at(i, r1, K);
    if (i + kGroupRows < r1 && K >= kW)
      f(gr, i, std::true_type{});
    else
      f(gr, i, std::false_type{});
  }
}

template <int NV>
void softmax_forward_groups(float* p, const float* z, const uint8_t* mask, const Row& r, int32_t r0, int32_t r1) {
  for_groups(r0, r1, r.K, [&](const Group& gr, int32_t i, auto spill) {
    constexpr bool S = decltype(spill)::value;
    prefetch_rows(z, i, r1, r.K, kGroupRows);
    prefetch_rows(mask, i, r1, r.K, kGroupRows);
    prefetch_rows(p, i, r1, r.K, kGroupRows);
    GroupExp<NV> G;
    group_exp<NV, S>(G, z, mask, r, gr);
    for (int s = 0; s < gr.n; ++s) {
      const V vi = vbroadcast_lane(G.inv, s);
      for (int v = 0; v < NV; ++v)
        row_store<NV, S>(p + gr.o[s], vkeep(vmul(G.e[s][v], vi), G.a[s][v]), r, v);
    }
  });
}

// ---- categorical and log-softmax forwards with rows in lanes ----
// A block of kW rows is read kW columns at a time and each kW x kW piece transposed, so lane l of
// column vector k is z(i + l, k): the row maxima, Σe and Σe·d (d = z - max, e = exp(d)) are then
// lane-wise, with no horizontal reductions and no lanes past K (a 4-row group of 36 logits spent
// 12 vectors on 144 entries and five reductions). Masked entries enter as -FLT_MAX (e = 0 by a
// compare; finite, so e·d stays 0). H = log Σe - Σe·d / Σe. Each row's arithmetic is its lane's
// alone, in column order, so the row split does not change it.
constexpr int32_t kColsMaxK = 128;  // widest row taken this way (its columns live on the stack)

// columns [c0, c0 + kW) of block rows [i, i + n) into zt[c0 ..), transposed in place (columns
// past K are left as junk there): masked entries and rows past n are -FLT_MAX; a piece row is
// read whole where the call's rows continue past it (end = r1·K), else its w columns
inline void load_columns(V* zt, const float* z, const uint8_t* mask, int32_t K, int32_t i, int n, int32_t c0, int w,
                         int64_t end) {
  V* r = zt + c0;
  for (int l = 0; l < kW; ++l) {
    if (l >= n) {
      r[l] = vset1(-FLT_MAX);
      continue;
    }
    const int64_t o = int64_t(i + l) * K + c0;
    const V x = o + kW <= end ? vload(z + o) : vload_n(z + o, w);
    r[l] = vselect(mask ? mask_bytes(mask + o, w) : mask_n(w), x, vset1(-FLT_MAX));
  }
  vtranspose(r);
}

// load_columns for a block of kW rows whose every piece row can be read whole (the call's rows
// continue past the block's last piece): no per-row tests, 16 mask bytes per piece row (the
// columns past K then hold the next row's entries: junk, as above)
template <bool Masked>
inline void load_columns_whole(V* zt, const float* z, const uint8_t* mask, int32_t K, int32_t i, int32_t c0) {
  V* r = zt + c0;
  const int64_t o = int64_t(i) * K + c0;
  for (int l = 0; l < kW; ++l) {
    const V x = vload(z + o + int64_t(l) * K);
    r[l] = Masked ? vselect(mask_bytes(mask + o + int64_t(l) * K, kW), x, vset1(-FLT_MAX)) : x;
  }
  vtranspose(r);
}

// columns [c0, c0 + 4) of the kW block rows [i, i + kW) into zt[c0 ..): each row's 4 floats
// from c0 on (read whole: the caller checks they lie inside the call's rows) go in quads, kW/4
// rows a vector (lane 4b + c of q[g] = z(i + g + 4b, c0 + c)), and a 4 x 4 transpose inside the
// quads makes lane 4b + g of column c0 + c row i + g + 4b: 8 shuffles for a 16-row block's last
// 4 columns against the full transpose's 64 (masked entries -FLT_MAX, columns past K junk)
template <bool Masked>
inline void load_columns_quads(V* zt, const float* z, const uint8_t* mask, int32_t K, int32_t i, int32_t c0) {
  V* q = zt + c0;
  for (int g = 0; g < 4; ++g) {
    const int64_t o = int64_t(i + g) * K + c0;
    const V x = vload_quads(z + o, int64_t(4) * K);
    q[g] = Masked ? vselect(mask_quads(mask + o, int64_t(4) * K), x, vset1(-FLT_MAX)) : x;
  }
  vtranspose_quads(q);
}

// the columns of block rows [i, i + n) into zt (K columns; n <= kW; Tail: n < kW); a last piece
// of at most 4 columns (K = 36, 18) by quads when its reads stay inside the call's rows (inlined:
// GCC 12 otherwise makes it a call, and the block's columns then go through memory twice more)
template <bool Tail>
[[gnu::always_inline]] inline void load_block(V* zt, const float* z, const uint8_t* mask, int32_t K, int32_t i, int n, int64_t end) {
  const int32_t c_last = (K - 1) / kW * kW;  // the last piece's first column
  const bool quads = !Tail && K - c_last <= 4 && int64_t(i + kW - 1) * K + c_last + 4 <= end;
  const int32_t c_end = quads ? c_last : K;  // the pieces taken kW columns at a time
  if (!Tail && int64_t(i + kW - 1) * K + c_last + kW <= end) {
    for (int32_t c0 = 0; c0 < c_end; c0 += kW)
      mask ? load_columns_whole<true>(zt, z, mask, K, i, c0) : load_columns_whole<false>(zt, z, mask, K, i, c0);
  } else {
    for (int32_t c0 = 0; c0 < c_end; c0 += kW)
      load_columns(zt, z, mask, K, i, n, c0, K - c0 < kW ? K - c0 : kW, end);
  }
  if (quads) mask ? load_columns_quads<true>(zt, z, mask, K, i, c_last) : load_columns_quads<false>(zt, z, mask, K, i, c_last);
}
// lane-wise maximum of columns [0, K) (two chains)
inline V columns_max(const V* zt, int32_t K) {
  V m0 = vset1(-FLT_MAX), m1 = m0;
  int32_t k = 0;
  for (; k + 2 <= K; k += 2) m0 = vmax(m0, zt[k]), m1 = vmax(m1, zt[k + 1]);
  if (k < K) m0 = vmax(m0, zt[k]);
  return vmax(m0, m1);
}

// Σe and (WithEd) Σe·d over columns [0, K), d = zt[k] - ms, e = exp(d), each over four partial
// sums (columns k mod 4: four chains, not one of K) added in a fixed order. e = 0 where d <= -87:
// masked entries (-FLT_MAX in zt) and entries whose exp (< 1.7e-38) no sum holding the row's
// maximum's e = 1 can show; one compare then both zeroes them and spares the exp its clamp.
template <bool WithEd>
inline void columns_sum_exp(const V* zt, int32_t K, V ms, V& sum, V& ed) {
  const V floor = vset1(-87.f);
  V s[4] = {vzero(), vzero(), vzero(), vzero()}, t[4] = {vzero(), vzero(), vzero(), vzero()};
  auto add_column = [&](int32_t c, int j) {
    const V d = vsub(zt[c], ms);
    const V e = vexp_dist_in(d, vgt(d, floor));
    s[j] = vadd(s[j], e);
    if constexpr (WithEd) t[j] = vfma(e, d, t[j]);
  };
  int32_t k = 0;
  for (; k + 4 <= K; k += 4)
    for (int j = 0; j < 4; ++j) add_column(k + j, j);
  for (int j = 0; k + j < K; ++j) add_column(k + j, j);
  sum = vadd(vadd(s[0], s[1]), vadd(s[2], s[3]));
  ed = vadd(vadd(t[0], t[1]), vadd(t[2], t[3]));
}

// logp_a (n) of block rows [i, i + n): each row's action entry read from the block's columns (an
// available entry is there as it is in z, a masked one as -FLT_MAX), minus the row's lse, in one
// vector; a block where some action entry reads -FLT_MAX (masked, or a logit of -FLT_MAX) or
// some row has nothing available goes row by row from z and the mask
template <bool Tail>
inline void columns_logp_a(float* logp_a, const V* zt, const float* z, const uint8_t* mask, const int32_t* actions,
                           V l, Mask live, int32_t K, int32_t i, int n) {
  const float* col = reinterpret_cast<const float*>(zt);  // (K, kW) column k, lane r
  alignas(64) float pick[kW];                              // (kW) row r's action entry
  for (int r = 0; r < kW; ++r) pick[r] = r < n ? col[actions[r] * kW + r] : 0.f;
  const V a = vload(pick);
  const Mask rows = mask_n(n);
  if (mask_bits(mand(mand(vgt(a, vset1(-FLT_MAX)), live), rows)) == mask_bits(rows)) {
    Tail ? vstore_n(logp_a, vsub(a, l), n) : vstore(logp_a, vsub(a, l));
    return;
  }
  for (int r = 0; r < n; ++r) {
    const int64_t o = int64_t(i + r) * K;
    const float lr = vlane(l, r);
    logp_a[r] = (!mask || mask[o + actions[r]]) && lr != -INFINITY ? z[o + actions[r]] - lr : kMaskedLogit;
  }
}

// rows [i, i + n) of the categorical (n <= kW; Tail: n < kW, outputs under the tail mask)
template <bool Tail>
void categorical_forward_block(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                               const int32_t* actions, int32_t K, int32_t i, int n, int64_t end) {
  V zt[kColsMaxK + kW];  // (K) column k over the block's rows (+ a piece's spare columns)
  load_block<Tail>(zt, z, mask, K, i, n, end);
  // the maxima, then Σe and Σe·d
  const V lowest = vset1(-FLT_MAX);
  const V m = columns_max(zt, K);
  const Mask live = vgt(m, lowest);  // rows with an available entry
  const V ms = vkeep(m, live);
  V sum, ed;
  columns_sum_exp<true>(zt, K, ms, sum, ed);
  // lse and entropy per lane (a row with nothing available: -inf, 0)
  const V safe = vselect(live, sum, vset1(1.f));
  const V ls = vlog(safe);
  const V l = vselect(live, vadd(ms, ls), vset1(-INFINITY));
  const V h = vkeep(vfnma(ed, vdiv(vset1(1.f), safe), ls), live);
  if constexpr (Tail) {
    vstore_n(lse + i, l, n);
    if (entropy) vstore_n(entropy + i, h, n);
  } else {
    vstore(lse + i, l);
    if (entropy) vstore(entropy + i, h);
  }
  if (logp_a) columns_logp_a<Tail>(logp_a + i, zt, z, mask, actions + i, l, live, K, i, n);
}

// block(i, n, std::bool_constant<Tail>) over [r0, r1) in blocks of kW rows (the last may be
// short: Tail), with z and the mask prefetched two blocks ahead when the call streams from memory
// (bytes per entry of all the kernel's arrays)
template <typename F>
void for_column_blocks(const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1, int bytes_per_entry,
                       F&& block) {
  const bool streams = streams_from_memory(r0, r1, K, bytes_per_entry);
  int32_t i = r0;
  for (; i + kW <= r1; i += kW) {
    if (streams) {
      prefetch_rows(z, i, r1, K, kW);
      prefetch_rows(mask, i, r1, K, kW);
    }
    block(i, kW, std::false_type{});
  }
  if (i < r1) block(i, int(r1 - i), std::true_type{});
}

void categorical_forward_columns(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                                 const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  const int64_t end = int64_t(r1) * K;
  for_column_blocks(z, mask, K, r0, r1, /*z, mask=*/5, [&](int32_t i, int n, auto tail) {
    categorical_forward_block<decltype(tail)::value>(logp_a, entropy, lse, z, mask, actions, K, i, n, end);
  });
}

// row i's last vector may be accessed whole: a row of the call (K >= kW) follows it
inline bool row_spills(int32_t i, int32_t K, int64_t end) { return K >= kW && int64_t(i + 1) * K < end; }

// Log-softmax forward with rows in lanes for the max and Σe (as the categorical's), then
// logp = (z - max) - log Σe a row at a time, re-reading the block's rows from L1 (masked lanes and
// rows with nothing available: kMaskedLogit): 1.6-1.7x the 4-row groups with their horizontal
// reductions. The same operations per entry as before.
template <int NV, bool Tail>
void log_softmax_forward_block(float* logp, const float* z, const uint8_t* mask, const Row& r, int32_t i, int n,
                               int64_t end) {
  const int32_t K = r.K;
  V zt[kColsMaxK + kW];  // (K) column k over the block's rows
  load_block<Tail>(zt, z, mask, K, i, n, end);
  const V lowest = vset1(-FLT_MAX);
  const V m = columns_max(zt, K);
  const Mask live = vgt(m, lowest);
  const V ms = vkeep(m, live);
  V sum, unused;
  columns_sum_exp<false>(zt, K, ms, sum, unused);
  alignas(64) float mx[kW], ls[kW];  // (kW) per block row: max, log Σe
  vstore(mx, ms);
  vstore(ls, vlog(vselect(live, sum, vset1(1.f))));
  const int live_rows = mask_bits(live);
  const V masked = vset1(kMaskedLogit);
  auto row = [&](int s, auto spill) {
    constexpr bool S = decltype(spill)::value;
    const int64_t o = int64_t(i + s) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const V vm = vset1(mx[s]), vl = vset1(ls[s]);
    for (int v = 0; v < (NV ? NV : r.nv); ++v) {
      const Mask a = live_rows >> s & 1 ? avail_lanes_nv<NV, S>(mrow, r, v) : mask_n(0);
      row_store<NV, S>(logp + o, vselect(a, vsub(vsub(row_load<NV, S>(z + o, r, v), vm), vl), masked), r, v);
    }
  };
  for (int s = 0; s < n; ++s) {
    if (row_spills(i + s, K, end))
      row(s, std::true_type{});
    else
      row(s, std::false_type{});
  }
}
template <int NV>
void log_softmax_forward_columns(float* logp, const float* z, const uint8_t* mask, const Row& r, int32_t r0,
                                 int32_t r1) {
  const int64_t end = int64_t(r1) * r.K;
  for_column_blocks(z, mask, r.K, r0, r1, /*z, mask read, logp written=*/9, [&](int32_t i, int n, auto tail) {
    log_softmax_forward_block<NV, decltype(tail)::value>(logp, z, mask, r, i, n, end);
  });
}

template <int NV>
void softmax_backward_groups(float* dz, const float* dp, const float* p, const Row& r, int32_t r0, int32_t r1) {
  for_groups(r0, r1, r.K, [&](const Group& gr, int32_t i, auto spill) {
    constexpr bool S = decltype(spill)::value;
    prefetch_rows(p, i, r1, r.K, kGroupRows);
    prefetch_rows(dp, i, r1, r.K, kGroupRows);
    prefetch_rows(dz, i, r1, r.K, kGroupRows);
    // dot_s = Σ p·dp per row, then dz += p ⊙ (dp - dot) (p cut to the row's lanes)
    V pv[kGroupRows][NV], dv[kGroupRows][NV], vd[kGroupRows];
    for (int s = 0; s < kGroupRows; ++s) {
      vd[s] = vzero();
      for (int v = 0; v < NV; ++v) {
        pv[s][v] = row_keep<NV, S>(row_load<NV, S>(p + gr.o[s], r, v), vzero(), r, v);
        dv[s][v] = row_keep<NV, S>(row_load<NV, S>(dp + gr.o[s], r, v), vzero(), r, v);
        vd[s] = vfma(pv[s][v], dv[s][v], vd[s]);
      }
    }
    const V dot = vhsum4_v(vd[0], vd[1], vd[2], vd[3]);
    for (int s = 0; s < gr.n; ++s) {
      const V vdot = vbroadcast_lane(dot, s);
      for (int v = 0; v < NV; ++v) {
        const V d = row_load<NV, S>(dz + gr.o[s], r, v);
        row_store<NV, S>(dz + gr.o[s], row_keep<NV, S>(vfma(pv[s][v], vsub(dv[s][v], vdot), d), d, r, v), r, v);
      }
    }
  });
}

template <int NV>
void log_softmax_backward_groups(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, const Row& r,
                                 int32_t r0, int32_t r1) {
  for_groups(r0, r1, r.K, [&](const Group& gr, int32_t i, auto spill) {
    constexpr bool S = decltype(spill)::value;
    prefetch_rows(dlogp, i, r1, r.K, kGroupRows);
    prefetch_rows(logp, i, r1, r.K, kGroupRows);
    prefetch_rows(mask, i, r1, r.K, kGroupRows);
    prefetch_rows(dz, i, r1, r.K, kGroupRows);
    // sum_s = Σ dlogp over available lanes, then dz += dlogp - exp(logp)·sum there
    Mask a[kGroupRows][NV];
    V g[kGroupRows][NV], vs[kGroupRows];
    for (int s = 0; s < kGroupRows; ++s) {
      const uint8_t* mrow = mask ? mask + gr.o[s] : nullptr;
      vs[s] = vzero();
      for (int v = 0; v < NV; ++v) {
        a[s][v] = avail_lanes_nv<NV, S>(mrow, r, v);
        g[s][v] = vkeep(row_load<NV, S>(dlogp + gr.o[s], r, v), a[s][v]);
        vs[s] = vadd(vs[s], g[s][v]);
      }
    }
    const V sum = vhsum4_v(vs[0], vs[1], vs[2], vs[3]);
    for (int s = 0; s < gr.n; ++s) {
      const V vsum = vbroadcast_lane(sum, s);
      for (int v = 0; v < NV; ++v) {
        const V gv = vfnma(vexp_dist(row_load<NV, S>(logp + gr.o[s], r, v)), vsum, g[s][v]);
        const V d = row_load<NV, S>(dz + gr.o[s], r, v);
        row_store<NV, S>(dz + gr.o[s], vselect(a[s][v], vadd(d, gv), d), r, v);
      }
    }
  });
}

// f(std::integral_constant<int, nv>) for row widths a group holds; false for wider rows
template <typename F>
bool with_group_width(int nv, F&& f) {
  switch (nv) {
    case 1: f(std::integral_constant<int, 1>{}); return true;
    case 2: f(std::integral_constant<int, 2>{}); return true;
    case 3: f(std::integral_constant<int, 3>{}); return true;
    case 4: f(std::integral_constant<int, 4>{}); return true;
    case 5: f(std::integral_constant<int, 5>{}); return true;
    default: return false;
  }
}
static_assert(kGroupMaxNv == 5, "with_group_width lists widths 1..kGroupMaxNv");

void softmax_forward_impl(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  if (!with_group_width(r.nv, [&](auto nv) { softmax_forward_groups<decltype(nv)::value>(p, z, mask, r, r0, r1); }))
    softmax_forward_by_row(p, z, mask, K, r0, r1);
}
void softmax_backward_impl(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  if (!with_group_width(r.nv, [&](auto nv) { softmax_backward_groups<decltype(nv)::value>(dz, dp, p, r, r0, r1); }))
    softmax_backward_by_row(dz, dp, p, K, r0, r1);
}
void log_softmax_forward_impl(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  if (K > kColsMaxK)
    log_softmax_forward_by_row(logp, z, mask, K, r0, r1);
  else if (!with_group_width(r.nv, [&](auto nv) { log_softmax_forward_columns<decltype(nv)::value>(logp, z, mask, r, r0, r1); }))
    log_softmax_forward_columns<0>(logp, z, mask, r, r0, r1);
}
void log_softmax_backward_impl(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  if (!with_group_width(r.nv,
                        [&](auto nv) { log_softmax_backward_groups<decltype(nv)::value>(dz, dlogp, logp, mask, r, r0, r1); }))
    log_softmax_backward_by_row(dz, dlogp, logp, mask, K, r0, r1);
}
void categorical_forward_impl(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  if (K <= kColsMaxK)
    categorical_forward_columns(logp_a, entropy, lse, z, mask, actions, K, r0, r1);
  else
    categorical_forward_by_row(logp_a, entropy, lse, z, mask, actions, K, r0, r1);
}

// One row of dz: p = exp(z - lse), u = ga·onehot - p·(ga + gh·(log p + H)) on available lanes;
// Set stores u (0 elsewhere), Add adds it (other lanes keep dz exactly). No reduction: rows are
// independent, the core overlaps them. NV = 0: the row width is r.nv.
template <int NV, bool S, bool Set>
inline void categorical_backward_row(float* dz, const float* z, const uint8_t* mrow, float l, float ga, float gh,
                                     float H, int act, const Row& r) {
  const int nv = NV ? NV : r.nv;
  const V vl = vset1(l), vga = vset1(ga), vgh = vset1(gh), vH = vset1(H);
  for (int v = 0; v < nv; ++v) {
    const Mask a = avail_lanes_nv<NV, S>(mrow, r, v);
    // u = onehot·ga - p·(ga + gh·(log p + H)) as one explicit FNMA: a mul and a sub left to the
    // compiler may be contracted in one of the Add / Set instantiations and not the other
    const V lp = vsub(row_load<NV, S>(z, r, v), vl);
    const V u = vfnma(vexp_dist(lp), vfma(vgh, vadd(lp, vH), vga), vkeep(vga, lane_eq(act < 0 ? -1 : act - v * kW)));
    if constexpr (Set) {
      row_store<NV, S>(dz, vkeep(u, a), r, v);
    } else {
      const V d = row_load<NV, S>(dz, r, v);
      row_store<NV, S>(dz, vselect(a, vadd(d, u), d), r, v);
    }
  }
}
// rows shorter than a vector (K < kW; longer ones go flat, below): one masked vector a row
template <bool Set>
void categorical_backward_rows(float* dz, const float* dlogp_a, const float* dentropy, const float* z,
                               const float* lse, const uint8_t* mask, const float* entropy, const int32_t* actions,
                               const Row& r, int32_t r0, int32_t r1) {
  const int32_t K = r.K;
  // hints four rows at a time, and only when the rows stream from memory (z, the mask, dz)
  const bool streams = streams_from_memory(r0, r1, K, 9);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    if (streams && ((i - r0) & 3) == 0) {
      prefetch_rows(z, i, r1, K, 4);
      prefetch_rows(mask, i, r1, K, 4);
      prefetch_rows(dz, i, r1, K, 4);
    }
    const float l = lse[i];
    if (l == -INFINITY) {  // nothing available: no gradient
      if constexpr (Set)
        for (int v = 0; v < r.nv; ++v) row_store(dz + o, vzero(), r, v);
      continue;
    }
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float ga = dlogp_a ? dlogp_a[i] : 0.f;
    const float gh = dentropy ? dentropy[i] : 0.f;
    const float H = entropy ? entropy[i] : 0.f;
    const int act = actions ? actions[i] : -1;  // (no action: no onehot lane)
    categorical_backward_row<1, false, Set>(dz + o, z + o, mrow, l, ga, gh, H, act, r);
  }
}
// The flat backward's per-row inputs from row i on: each array or, where the caller passed none,
// one zero read for every row (step 0), so the row loop has no tests
struct FlatRows {
  const float *l, *ga, *gh, *H;
  const int32_t* act;
  int64_t sa, sh, sH, sact, o, K;  // strides (1, or 0 for the zero), row i's flat offset, K
};
inline FlatRows flat_rows(const float* lse, const float* dlogp_a, const float* dentropy, const float* entropy,
                          const int32_t* actions, int32_t i, int32_t K) {
  static const float kZero = 0.f;
  static const int32_t kNoAction = INT32_MIN / 2;  // no lane matches o + kNoAction
  const int64_t sa = dlogp_a ? 1 : 0, sh = dentropy ? 1 : 0, sH = entropy ? 1 : 0, sact = actions ? 1 : 0;
  return {lse + i,        dlogp_a ? dlogp_a + i : &kZero,
          dentropy ? dentropy + i : &kZero, entropy ? entropy + i : &kZero,
          actions ? actions + i : &kNoAction, sa, sh, sH, sact, int64_t(i) * K, K};
}
// one row's scalars broadcast (l = lse); at = the row's flat offset + its action (at - f for a
// vector f of the row or the one before it is an int: |at - f| < 2K + kW, or with no action
// about INT32_MIN / 2 - K)
struct FlatRow {
  V l, ga, gh, H;
  int64_t at;
};
// the cursor's row, and the cursor on to the next
inline FlatRow next_row(FlatRows& r) {
  const FlatRow x{vset1(*r.l), vset1(*r.ga), vset1(*r.gh), vset1(*r.H), r.o + *r.act};
  r.l += 1, r.ga += r.sa, r.gh += r.sh, r.H += r.sH, r.act += r.sact, r.o += r.K;
  return x;
}
// Vector [f, f + n) of the flat backward, all of it row c's or (Straddle) lanes [0, lo) row c's
// and the rest row x's: the row-wise kernel's u (categorical_backward_row) lane by lane
template <bool Set, bool Straddle>
inline void flat_vector(float* dz, const float* z, const uint8_t* mask, int64_t f, int n, const FlatRow& c,
                        const FlatRow& x, int lo) {
  V vl = c.l, vga = c.ga, vgh = c.gh, vH = c.H;
  V oh = vkeep(c.ga, lane_eq(int(c.at - f)));  // ga on the action's lane
  if constexpr (Straddle) {
    const Mask m = mask_n(lo);
    vl = vselect(m, vl, x.l), vga = vselect(m, vga, x.ga), vgh = vselect(m, vgh, x.gh), vH = vselect(m, vH, x.H);
    oh = vselect(lane_eq(int(x.at - f)), x.ga, oh);
  }
  const Mask a = mask ? mask_bytes(mask + f, n) : mask_n(n);
  const bool whole = n == kW;
  const V lp = vsub(whole ? vload(z + f) : vload_n(z + f, n), vl);
  const V u = vfnma(vexp_dist(lp), vfma(vgh, vadd(lp, vH), vga), oh);
  V out;
  if constexpr (Set) {
    out = vkeep(u, a);
  } else {
    const V d = whole ? vload(dz + f) : vload_n(dz + f, n);
    out = vselect(a, vadd(d, u), d);
  }
  if (whole)
    vstore(dz + f, out);
  else
    vstore_n(dz + f, out, n);
}
// The call's entries as one run of vectors from r0·K (K >= kW), row by row: row i takes the
// vectors that start inside it, the last of which may run into row i + 1 (then its lanes take
// that row's scalars by selects). At K = 36 that is 2.25 vectors a row against the row-wise
// kernel's 3; same bits. A row with nothing available has no available lane: no gradient,
// whatever p comes out there.
template <bool Set>
void categorical_backward_flat(float* dz, const float* dlogp_a, const float* dentropy, const float* z,
                               const float* lse, const uint8_t* mask, const float* entropy, const int32_t* actions,
                               int32_t K, int32_t r0, int32_t r1) {
  FlatRows rows = flat_rows(lse, dlogp_a, dentropy, entropy, actions, r0, K);
  const bool streams = streams_from_memory(r0, r1, K, 9);
  int64_t f = int64_t(r0) * K;  // the next vector
  FlatRow c = next_row(rows);
  for (int32_t i = r0; i < r1; ++i) {
    if (streams && ((i - r0) & 3) == 0) {
      prefetch_rows(z, i, r1, K, 4);
      prefetch_rows(mask, i, r1, K, 4);
      prefetch_rows(dz, i, r1, K, 4);
    }
    const int64_t end = int64_t(i + 1) * K;
    for (; f + kW <= end; f += kW) flat_vector<Set, false>(dz, z, mask, f, kW, c, c, kW);
    if (i + 1 == r1) {  // the call's last entries
      if (f < end) flat_vector<Set, false>(dz, z, mask, f, int(end - f), c, c, kW);
      break;
    }
    const FlatRow x = next_row(rows);
    if (f < end) {
      flat_vector<Set, true>(dz, z, mask, f, kW, c, x, int(end - f));
      f += kW;
    }
    c = x;
  }
}
template <bool Set>
void categorical_backward_as(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                             const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t K, int32_t r0,
                             int32_t r1) {
  if (K >= kW) return categorical_backward_flat<Set>(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1);
  categorical_backward_rows<Set>(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, row_of(K), r0, r1);
}
void categorical_backward_impl(float* dz, const float* dlogp_a, const float* dentropy, const float* z,
                               const float* lse, const uint8_t* mask, const float* entropy, const int32_t* actions,
                               int32_t K, int32_t r0, int32_t r1, Dx dx_mode) {
  if (dx_mode == Dx::Set)
    categorical_backward_as<true>(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1);
  else
    categorical_backward_as<false>(dz, dlogp_a, dentropy, z, lse, mask, entropy, actions, K, r0, r1);
}
