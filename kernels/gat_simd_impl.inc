// The fused GAT kernels, written once over a small vector vocabulary that gat_avx2.cpp and
// gat_avx512.cpp define (V, kW, vzero, vset1, vload, vstore, vfma, vadd, vsub, vmul, vexp, vload_n,
// vstore_n, vhsum, vhsum4; kernels/vec_avx512.inc, vec_avx2.inc)
// before including this file inside an anonymous namespace, so each TU keeps its own copy (no
// inline or template symbols are shared between ISAs). Features are SIMD; per-edge scalars
// scores are scalar gathers; exp and softmax are vectorised over a row's (edges x heads) block.

constexpr int kAcc = 4;  // accumulators per feature chunk: a chunk is kAcc * kW features

inline int32_t imin(int32_t a, int32_t b) { return a < b ? a : b; }

// Where a backward phase keeps its per-edge dpre and per-node ds_l: edge p's at dpre[(p - e0)·H],
// node i's at ds_l[(i - n0)·H]. The two-phase API: {0, 0, false}, whole (nnz, H) / (N, H) arrays;
// the one-pass backward (gat_aggregate_backward): one env block's stack tiles, e0 its first edge,
// n0 its first node, tile = true (nothing to prefetch there).
struct Base {
  int64_t e0 = 0;
  int32_t n0 = 0;
  bool tile = false;
};

// acc[v] of a chunk of n features starting at x: x[0..n) as kAcc vectors (last one partial)
struct Chunk {
  int32_t nfull, rem;
};
inline Chunk chunk_of(int32_t n) { return {n / kW, n % kW}; }

inline void chunk_zero(V* acc) {
  for (int v = 0; v < kAcc; ++v) acc[v] = vzero();
}
inline void chunk_load(V* acc, const float* x, Chunk c) {
#pragma GCC unroll 4
  for (int v = 0; v < kAcc; ++v)
    if (v < c.nfull) acc[v] = vload(x + v * kW);
  if (c.rem) acc[c.nfull] = vload_n(x + c.nfull * kW, c.rem);
}
inline void chunk_fma(V* acc, V a, const float* x, Chunk c) {
#pragma GCC unroll 4
  for (int v = 0; v < kAcc; ++v)
    if (v < c.nfull) acc[v] = vfma(a, vload(x + v * kW), acc[v]);
  if (c.rem) acc[c.nfull] = vfma(a, vload_n(x + c.nfull * kW, c.rem), acc[c.nfull]);
}
inline void chunk_store(float* y, const V* acc, Chunk c) {
#pragma GCC unroll 4
  for (int v = 0; v < kAcc; ++v)
    if (v < c.nfull) vstore(y + v * kW, acc[v]);
  if (c.rem) vstore_n(y + c.nfull * kW, acc[c.nfull], c.rem);
}

// dot product of two F-vectors
inline float dot(const float* a, const float* b, int32_t F) {
  V s0 = vzero(), s1 = vzero();
  int32_t f = 0;
  for (; f + 2 * kW <= F; f += 2 * kW) {
    s0 = vfma(vload(a + f), vload(b + f), s0);
    s1 = vfma(vload(a + f + kW), vload(b + f + kW), s1);
  }
  for (; f + kW <= F; f += kW) s0 = vfma(vload(a + f), vload(b + f), s0);
  if (f < F) s1 = vfma(vload_n(a + f, F - f), vload_n(b + f, F - f), s1);
  return vhsum(vadd(s0, s1));
}

// LeakyReLU as max(x, slope·x) (0 < slope < 1) and its derivative times g, both without a branch:
// the signs of random scores are unpredictable, and a mispredicted branch per (edge, head) costs
// more than the rest of the edge's work
// (scalar SSE intrinsics: GCC turns the plain-C forms back into branches)
inline float leaky(float x) {
  const __m128 v = _mm_set_ss(x);
  return _mm_cvtss_f32(_mm_max_ss(v, _mm_mul_ss(v, _mm_set_ss(kSlope))));
}
inline float leaky_grad(float pre, float g) {
  const __m128 positive = _mm_cmp_ss(_mm_set_ss(pre), _mm_setzero_ps(), _CMP_GT_OQ);
  const __m128 factor = _mm_blendv_ps(_mm_set_ss(kSlope), _mm_set_ss(1.f), positive);
  return _mm_cvtss_f32(_mm_mul_ss(_mm_set_ss(g), factor));
}

// alpha[p*H+h] for the edges of row i, every head at once: LeakyReLU scores (scalar gathers),
// then exp and normalisation vectorised over the row's contiguous (edges x heads) block. When H
// divides the vector width, lane l of every vector belongs to head l % H.
inline void row_softmax_all_heads(float* alpha, const float* s_l, const float* s_r, const int32_t* col, int32_t i,
                                  int32_t p0, int32_t p1, int32_t H) {
  float m[kW], sum[kW];
  for (int32_t h = 0; h < H; ++h) m[h] = -INFINITY, sum[h] = 0.f;
  const float* sli = s_l + int64_t(i) * H;  // (H)
  for (int32_t p = p0; p < p1; ++p) {
    const float* srj = s_r + int64_t(col[p]) * H;  // (H)
    for (int32_t h = 0; h < H; ++h) {
      const float e = leaky(sli[h] + srj[h]);
      alpha[int64_t(p) * H + h] = e;
      m[h] = e > m[h] ? e : m[h];
    }
  }
  float* a = alpha + int64_t(p0) * H;  // ((p1 - p0) * H)
  const int32_t n = (p1 - p0) * H;
  if (kW % H != 0) {
    // heads do not tile the vector: scalar exp
    for (int32_t k = 0; k < n; ++k) sum[k % H] += (a[k] = expf(a[k] - m[k % H]));
    for (int32_t k = 0; k < n; ++k) a[k] /= sum[k % H];
    return;
  }
  float lane[kW];
  for (int l = 0; l < kW; ++l) lane[l] = m[l % H];
  const V vm = vload(lane);
  V vs = vzero();
  int32_t k = 0;
  for (; k + kW <= n; k += kW) {
    const V e = vexp(vsub(vload(a + k), vm));
    vstore(a + k, e);
    vs = vadd(vs, e);
  }
  if (k < n) {
    const int r = n - k;
    const V e = vexp(vsub(vload_n(a + k, r), vm));
    vstore_n(a + k, e, r);
    vstore(lane, e);
    for (int l = 0; l < r; ++l) sum[l % H] += lane[l];
  }
  vstore(lane, vs);
  for (int l = 0; l < kW; ++l) sum[l % H] += lane[l];
  for (int l = 0; l < kW; ++l) lane[l] = 1.f / sum[l % H];
  const V vinv = vload(lane);
  for (k = 0; k + kW <= n; k += kW) vstore(a + k, vmul(vload(a + k), vinv));
  if (k < n) vstore_n(a + k, vmul(vload_n(a + k, n - k), vinv), n - k);
}

// ---- concatenated heads as one wide vector per edge --------------------------------------
// When heads are concatenated and F is whole vectors, a row of Wh (and of dout) is NV = H·F/kW
// vectors, vector v belonging to head v / VPF (VPF = F / kW vectors per head). Every edge is then
// one pass over NV vectors with the head's alpha broadcast to its vectors: NV independent
// accumulator chains for H = 4, F = 16 as for H = 1, F = 64, instead of one chain per head.
// The per-head dot products of backward_rows are reduced together (vhsum4).

// the per-head sums of NV product vectors (VPF per head): out[h], h < NV / VPF
template <int NV, int VPF>
inline void head_sums(const V* prod, float* out) {
  constexpr int H = NV / VPF;
  V hs[H];
#pragma GCC unroll 8
  for (int h = 0; h < H; ++h) {
    hs[h] = prod[h * VPF];
#pragma GCC unroll 8
    for (int k = 1; k < VPF; ++k) hs[h] = vadd(hs[h], prod[h * VPF + k]);
  }
  if constexpr (H == 1) {
    out[0] = vhsum(hs[0]);
  } else if constexpr (H == 2) {
    float t[4];
    vhsum4(hs[0], hs[1], vzero(), vzero(), t);
    out[0] = t[0], out[1] = t[1];
  } else {
#pragma GCC unroll 2
    for (int h = 0; h < H; h += 4) vhsum4(hs[h], hs[h + 1], hs[h + 2], hs[h + 3], out + h);
  }
}

// A row's (edges x heads) block (alpha, dpre at p0·H, n = (p1 - p0)·H floats) as vectors whose
// lane l is head l % H of edge l / H of that vector (H divides kW): per-head totals are lane
// folds (vfold_heads_*), s_r of every (edge, head) lane is one gather.
template <int H>
struct HeadBlock {
  static constexpr int kLog2H = H == 1 ? 0 : H == 2 ? 1 : H == 4 ? 2 : H == 8 ? 3 : 4;
  static constexpr int kEdges = kW / H;  // edges per vector
  VI edge = vi_shr(vi_iota(), kLog2H), head = vi_and(vi_iota(), vi_set1(H - 1));
  // s_l[i] of every lane
  V s_l_lanes(const float* s_l, int32_t i) const { return vpermute(vload_n(s_l + int64_t(i) * H, H), head); }
  // s_r[col[q + l / H]·H + l % H] of the r lanes of the vector starting at edge q (< q1)
  V s_r_lanes(const float* s_r, const int32_t* col, int32_t q, int32_t q1, int r) const {
    const int ne = q1 - q < kEdges ? int(q1 - q) : kEdges;
    VI c = vi_load_n(col + q, ne);
    if constexpr (H > 1) c = vi_permute(c, edge);
    return vgather_m(s_r, vi_add(vi_shl(c, kLog2H), head), mask_n(r));
  }
};

// alpha of row i for every head, vectorised over the (edges x heads) block: LeakyReLU scores
// from gathered s_r, per-head max and sum by lane folds, exp, normalisation
template <int H>
inline void row_softmax_block(float* alpha, const float* s_l, const float* s_r, const int32_t* col, int32_t i,
                              int32_t p0, int32_t p1) {
  const HeadBlock<H> hb;
  float* a = alpha + int64_t(p0) * H;  // ((p1 - p0) * H)
  const int32_t n = (p1 - p0) * H;
  const V vsl = hb.s_l_lanes(s_l, i);
  V vmx = vset1(-INFINITY);
  for (int32_t k = 0; k < n; k += kW) {
    const int r = n - k < kW ? int(n - k) : kW;
    const V pre = vadd(vsl, hb.s_r_lanes(s_r, col, p0 + k / H, p1, r));
    const V e = vmax(pre, vmul(pre, vset1(kSlope)));  // LeakyReLU, as leaky()
    vstore_n(a + k, e, r);
    vmx = vmax(vmx, vselect(mask_n(r), e, vset1(-INFINITY)));
  }
  const V vm = vfold_heads_max<H>(vmx);
  V vs = vzero();
  for (int32_t k = 0; k < n; k += kW) {
    const int r = n - k < kW ? int(n - k) : kW;
    const V e = vkeep(vexp(vsub(vload_n(a + k, r), vm)), mask_n(r));
    vstore_n(a + k, e, r);
    vs = vadd(vs, e);
  }
  const V vinv = vdiv(vset1(1.f), vfold_heads_sum<H>(vs));
  for (int32_t k = 0; k < n; k += kW) {
    const int r = n - k < kW ? int(n - k) : kW;
    vstore_n(a + k, vmul(vload_n(a + k, r), vinv), r);
  }
}

// backward_rows' second pass over row i's block d (its dpre, (p1 - p0)·H floats): d holds dalpha
// on entry and the gradient of the pre-LeakyReLU score on exit, dpre = LeakyReLU'(pre)·alpha·
// (dalpha - c_h) with c_h = Σ_j alpha·dalpha; dsl (H) = ds_l[i] = Σ_j dpre per head
template <int H>
inline void row_softmax_backward_block(float* d, float* dsl, const float* alpha, const float* s_l, const float* s_r,
                                       const int32_t* col, int32_t i, int32_t p0, int32_t p1) {
  const HeadBlock<H> hb;
  const float* a = alpha + int64_t(p0) * H;  // ((p1 - p0) * H)
  const int32_t n = (p1 - p0) * H;
  V vc = vzero();
  for (int32_t k = 0; k < n; k += kW) {
    const int r = n - k < kW ? int(n - k) : kW;
    vc = vfma(vload_n(a + k, r), vload_n(d + k, r), vc);
  }
  vc = vfold_heads_sum<H>(vc);
  const V vsl = hb.s_l_lanes(s_l, i);
  V vsum = vzero();
  for (int32_t k = 0; k < n; k += kW) {
    const int r = n - k < kW ? int(n - k) : kW;
    const V de = vmul(vload_n(a + k, r), vsub(vload_n(d + k, r), vc));
    const V pre = vadd(vsl, hb.s_r_lanes(s_r, col, p0 + k / H, p1, r));
    const V g = vkeep(vmul(de, vselect(vgt(pre, vzero()), vset1(1.f), vset1(kSlope))), mask_n(r));
    vstore_n(d + k, g, r);
    vsum = vadd(vsum, g);
  }
  vstore_n(dsl, vfold_heads_sum<H>(vsum), H);
}

// accumulator sets of the wide forms' edge loops: two when the vectors of both fit in registers
template <int NV>
constexpr int kSets = NV <= 4 ? 2 : 1;

// acc += alpha_j,h · Wh_j for one edge, all heads (alpha (H), x (H·F))
template <int NV, int VPF>
inline void edge_fma(V* acc, const float* a, const float* x) {
  constexpr int H = NV / VPF;
  V al[H];
#pragma GCC unroll 8
  for (int h = 0; h < H; ++h) al[h] = vset1(a[h]);
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) acc[v] = vfma(al[v / VPF], vload(x + v * kW), acc[v]);
}

// The row loops are software-pipelined by one row: row i + 1's softmax (a chain of gathers,
// folds, exp and a division) is issued before row i's edge loop (forward), row i - 1's softmax
// backward after row i's dot products (backward): each row's dependent chain then overlaps
// another row's independent FMAs. Each row's arithmetic is unchanged by the order.
template <int NV, int VPF>
void aggregate_forward_wide(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                            const CsrView& g, int32_t r0, int32_t r1) {
  constexpr int H = NV / VPF, HF = NV * kW;
  auto softmax_row = [&](int32_t i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    if (p1 > p0) row_softmax_block<H>(alpha, s_l, s_r, g.col_idx, i, p0, p1);
  };
  if (r0 < r1) softmax_row(r0);
  for (int32_t i = r0; i < r1; ++i) {
    if (i + 1 < r1) softmax_row(i + 1);
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    // out_i = Σ_j alpha_ij Wh_j, all heads at once; edges alternate between kSets accumulator
    // sets so the FMA chains are half as long (a row of ~14 edges is otherwise latency-bound)
    V acc[kSets<NV>][NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v)
      for (int k = 0; k < kSets<NV>; ++k) acc[k][v] = vzero();
    int32_t p = p0;
    for (; p + kSets<NV> <= p1; p += kSets<NV>)
#pragma GCC unroll 2
      for (int k = 0; k < kSets<NV>; ++k)
        edge_fma<NV, VPF>(acc[k], alpha + int64_t(p + k) * H, wh + int64_t(g.col_idx[p + k]) * HF);
    if (p < p1) edge_fma<NV, VPF>(acc[0], alpha + int64_t(p) * H, wh + int64_t(g.col_idx[p]) * HF);
    float* o = out + int64_t(i) * HF;  // (H·F)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v)
      vstore(o + v * kW, kSets<NV> == 2 ? vadd(acc[0][v], acc[kSets<NV> - 1][v]) : acc[0][v]);
  }
}

// PF > 0: each row first prefetches (L1) the Wh row of node i + PF (an env's neighbour rows are
// read ahead of its rows at batches larger than the caches)
template <int NV, int VPF, int PF = 0>
void aggregate_backward_rows_wide(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh,
                                  const float* s_l, const float* s_r, const CsrView& g, int32_t r0, int32_t r1,
                                  Base base = {}) {
  constexpr int H = NV / VPF, HF = NV * kW;
  // through the softmax and the LeakyReLU (row i's dalpha in dpre)
  auto softmax_backward_row = [&](int32_t i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    float* dsl = ds_l + int64_t(i - base.n0) * H;  // (H)
    if (p1 > p0)
      row_softmax_backward_block<H>(dpre + (p0 - base.e0) * H, dsl, alpha, s_l, s_r, g.col_idx, i, p0, p1);
    else
      for (int h = 0; h < H; ++h) dsl[h] = 0.f;
  };
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    if constexpr (PF > 0)
      if (i + PF < g.n_rows) {
        const char* pw = reinterpret_cast<const char*>(wh + int64_t(i + PF) * HF);
#pragma GCC unroll 8
        for (int c = 0; c < HF / 16; ++c) _mm_prefetch(pw + 64 * c, _MM_HINT_T0);
      }
    V gi[NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) gi[v] = vload(dout + int64_t(i) * HF + v * kW);
    // dalpha_ij,h = g_i,h · Wh_j,h for every head
    for (int32_t p = p0; p < p1; ++p) {
      const float* x = wh + int64_t(g.col_idx[p]) * HF;  // (H·F)
      V prod[NV];
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) prod[v] = vmul(gi[v], vload(x + v * kW));
      head_sums<NV, VPF>(prod, dpre + (p - base.e0) * H);
    }
    if (i > r0) softmax_backward_row(i - 1);
  }
  if (r0 < r1) softmax_backward_row(r1 - 1);
}

// Set: dwh rows written (acc from 0, dwh not read), else accumulated
template <int NV, int VPF, bool Set = false>
void aggregate_backward_cols_wide(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                  const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                  const float* a_r, const CsrTransposeView& gt, int32_t r0, int32_t r1,
                                  Base base = {}) {
  constexpr int H = NV / VPF, HF = NV * kW;
  for (int32_t j = r0; j < r1; ++j) {
    const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
    float* dx = dwh + int64_t(j) * HF;      // (H·F)
    const float* x = wh + int64_t(j) * HF;  // (H·F)
    // aggregation part over in-edges (i -> j): Σ alpha_ij g_i (edges alternating between kSets
    // accumulator sets, as in the forward), and ds_r[j] = Σ dpre_ij
    V acc[NV], acc2[kSets<NV>][NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      acc[v] = Set ? vzero() : vload(dx + v * kW);
      for (int k = 0; k < kSets<NV>; ++k) acc2[k][v] = vzero();
    }
    float sr[H] = {};
    int32_t t = t0;
    for (; t + kSets<NV> <= t1; t += kSets<NV>)
#pragma GCC unroll 2
      for (int k = 0; k < kSets<NV>; ++k) {
        const int64_t e = int64_t(gt.perm[t + k]) * H, ed = e - base.e0 * H;
#pragma GCC unroll 8
        for (int h = 0; h < H; ++h) sr[h] += dpre[ed + h];
        edge_fma<NV, VPF>(acc2[k], alpha + e, dout + int64_t(gt.view.col_idx[t + k]) * HF);
      }
    if (t < t1) {
      const int64_t e = int64_t(gt.perm[t]) * H, ed = e - base.e0 * H;
#pragma GCC unroll 8
      for (int h = 0; h < H; ++h) sr[h] += dpre[ed + h];
      edge_fma<NV, VPF>(acc2[0], alpha + e, dout + int64_t(gt.view.col_idx[t]) * HF);
    }
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[v] = vadd(acc[v], kSets<NV> == 2 ? vadd(acc2[0][v], acc2[kSets<NV> - 1][v]) : acc2[0][v]);
    // score part, then the attention-vector gradients
    const float* sl = ds_l + int64_t(j - base.n0) * H;  // (H)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const V vsl = vset1(sl[v / VPF]), vsr = vset1(sr[v / VPF]);
      acc[v] = vfma(vsl, vload(a_l + v * kW), acc[v]);
      vstore(dx + v * kW, vfma(vsr, vload(a_r + v * kW), acc[v]));
      if (da_l) vstore(da_l + v * kW, vfma(vsl, vload(x + v * kW), vload(da_l + v * kW)));
      if (da_r) vstore(da_r + v * kW, vfma(vsr, vload(x + v * kW), vload(da_r + v * kW)));
    }
  }
}

// the wide form's (NV, VPF) for concatenated heads of whole-vector width, else {0, 0}
struct WideShape {
  int nv, vpf;
};
inline WideShape wide_shape(int32_t H, int32_t F, bool mean_heads) {
  if (mean_heads || F % kW != 0) return {0, 0};
  const int nv = H * F / kW, vpf = F / kW;
  const bool pow2 = (nv == 1 || nv == 2 || nv == 4 || nv == 8) && (vpf == 1 || vpf == 2 || vpf == 4 || vpf == 8);
  return pow2 ? WideShape{nv, vpf} : WideShape{0, 0};
}

// calls fn.template operator()<NV, VPF>() for the wide shape s (one of the instantiated pairs)
template <typename Fn>
bool with_wide_shape(WideShape s, Fn&& fn) {
  switch (s.nv * 16 + s.vpf) {
    case 1 * 16 + 1: fn.template operator()<1, 1>(); return true;
    case 2 * 16 + 1: fn.template operator()<2, 1>(); return true;
    case 2 * 16 + 2: fn.template operator()<2, 2>(); return true;
    case 4 * 16 + 1: fn.template operator()<4, 1>(); return true;
    case 4 * 16 + 2: fn.template operator()<4, 2>(); return true;
    case 4 * 16 + 4: fn.template operator()<4, 4>(); return true;
    case 8 * 16 + 1: fn.template operator()<8, 1>(); return true;
    case 8 * 16 + 2: fn.template operator()<8, 2>(); return true;
    case 8 * 16 + 4: fn.template operator()<8, 4>(); return true;
    case 8 * 16 + 8: fn.template operator()<8, 8>(); return true;
    default: return false;
  }
}

void aggregate_forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                       int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  if (with_wide_shape(wide_shape(H, F, mean_heads), [&]<int NV, int VPF>() {
        aggregate_forward_wide<NV, VPF>(out, alpha, wh, s_l, s_r, g, r0, r1);
      }))
    return;
  const int32_t out_w = mean_heads ? F : H * F;
  const float w = mean_heads ? 1.f / float(H) : 1.f;
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    if (p1 > p0) row_softmax_all_heads(alpha, s_l, s_r, g.col_idx, i, p0, p1, H);
    for (int32_t h = 0; h < H; ++h) {
      float* o = out + int64_t(i) * out_w + (mean_heads ? 0 : h * F);  // (F)
      // weighted sum of neighbour features, one chunk of features at a time
      for (int32_t c0 = 0; c0 < F; c0 += kAcc * kW) {
        const Chunk c = chunk_of(imin(kAcc * kW, F - c0));
        V acc[kAcc];
        if (mean_heads && h > 0)
          chunk_load(acc, o + c0, c);
        else
          chunk_zero(acc);
        for (int32_t p = p0; p < p1; ++p)
          chunk_fma(acc, vset1(alpha[int64_t(p) * H + h] * w), wh + (int64_t(g.col_idx[p]) * H + h) * F + c0, c);
        chunk_store(o + c0, acc, c);
      }
    }
  }
}

void aggregate_backward_rows(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh,
                             const float* s_l, const float* s_r, const CsrView& g, int32_t H, int32_t F,
                             bool mean_heads, int32_t r0, int32_t r1, Base base = {}) {
  if (with_wide_shape(wide_shape(H, F, mean_heads), [&]<int NV, int VPF>() {
        aggregate_backward_rows_wide<NV, VPF>(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, r0, r1, base);
      }))
    return;
  const float w = mean_heads ? 1.f / float(H) : 1.f;
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    for (int32_t h = 0; h < H; ++h) {
      const float* gi = mean_heads ? dout + int64_t(i) * F : dout + (int64_t(i) * H + h) * F;  // (F)
      // dalpha_ij = w * g_i . Wh_j and its alpha-weighted mean
      float c = 0.f;
      for (int32_t p = p0; p < p1; ++p) {
        const float d = dot(gi, wh + (int64_t(g.col_idx[p]) * H + h) * F, F) * w;
        dpre[(p - base.e0) * H + h] = d;
        c += alpha[int64_t(p) * H + h] * d;
      }
      // through the softmax and the LeakyReLU
      float sl = 0.f;
      const float sli = s_l[int64_t(i) * H + h];
      for (int32_t p = p0; p < p1; ++p) {
        const float de = alpha[int64_t(p) * H + h] * (dpre[(p - base.e0) * H + h] - c);
        const float d = leaky_grad(sli + s_r[int64_t(g.col_idx[p]) * H + h], de);
        dpre[(p - base.e0) * H + h] = d;
        sl += d;
      }
      ds_l[int64_t(i - base.n0) * H + h] = sl;
    }
  }
}

template <bool Set = false>
void aggregate_backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                             const float* dpre, const float* ds_l, const float* wh, const float* a_l, const float* a_r,
                             const CsrTransposeView& gt, int32_t H, int32_t F, bool mean_heads, int32_t r0,
                             int32_t r1, Base base = {}) {
  if (with_wide_shape(wide_shape(H, F, mean_heads), [&]<int NV, int VPF>() {
        aggregate_backward_cols_wide<NV, VPF, Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, r0, r1,
                                                   base);
      }))
    return;
  const float w = mean_heads ? 1.f / float(H) : 1.f;
  for (int32_t j = r0; j < r1; ++j) {
    const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
    for (int32_t h = 0; h < H; ++h) {
      float sr = 0.f;
      for (int32_t t = t0; t < t1; ++t) sr += dpre[(gt.perm[t] - base.e0) * H + h];
      const float sl = ds_l[int64_t(j - base.n0) * H + h];
      float* dx = dwh + (int64_t(j) * H + h) * F;      // (F)
      const float* x = wh + (int64_t(j) * H + h) * F;  // (F)
      for (int32_t c0 = 0; c0 < F; c0 += kAcc * kW) {
        const Chunk c = chunk_of(imin(kAcc * kW, F - c0));
        // aggregation part: sum over in-edges (i -> j) of alpha_ij * g_i
        V acc[kAcc];
        if (Set)
          chunk_zero(acc);
        else
          chunk_load(acc, dx + c0, c);
        for (int32_t t = t0; t < t1; ++t) {
          const int64_t i = gt.view.col_idx[t];
          const float* gi = mean_heads ? dout + i * F : dout + (i * H + h) * F;
          chunk_fma(acc, vset1(alpha[int64_t(gt.perm[t]) * H + h] * w), gi + c0, c);
        }
        // score part
        chunk_fma(acc, vset1(sl), a_l + h * F + c0, c);
        chunk_fma(acc, vset1(sr), a_r + h * F + c0, c);
        chunk_store(dx + c0, acc, c);
        // attention-vector gradients
        if (da_l) {
          chunk_load(acc, da_l + h * F + c0, c);
          chunk_fma(acc, vset1(sl), x + c0, c);
          chunk_store(da_l + h * F + c0, acc, c);
        }
        if (da_r) {
          chunk_load(acc, da_r + h * F + c0, c);
          chunk_fma(acc, vset1(sr), x + c0, c);
          chunk_store(da_r + h * F + c0, acc, c);
        }
      }
    }
  }
}

// ---- the one-pass backward ---------------------------------------------------------------
constexpr int64_t kBlockDsl = 1024;  // floats of a block's ds_l stack tile (256 nodes x 4 heads)
constexpr int32_t kJoinRows = 24;    // env blocks shorter than this are joined with the next ones
constexpr int32_t kJoinMaxRows = 32; // but never past this: the AVX-512 dense tiles' block size

// For each block [b, e) of whole envs of [r0, r1) (gat_next_block), rows(dpre, ds_l, b, e, base) fills
// the block's dpre and ds_l tiles, then cols(dpre, ds_l, b, e, base) reads them: one env's Wh,
// dout, alpha, dpre and ds_l stay in L1 between the phases, and dpre / ds_l never reach memory.
template <typename Rows, typename Cols>
void backward_blocks(const CsrView& g, const CsrTransposeView& gt, int32_t H, int32_t r0, int32_t r1, Rows&& rows,
                     Cols&& cols) {
  alignas(64) float dpre_tile[kGatBlockTile];
  alignas(64) float dsl_tile[kBlockDsl];
  for (int32_t b = r0; b < r1;) {
    // env blocks of a few nodes (3m: 3) are joined up to kJoinRows rows while the tiles hold
    // them: the per-block set-up cost more than the block's work (a union of env blocks is closed)
    int32_t e = gat_next_block(g, gt, b, r0, r1);
    while (e < r1 && e - b < kJoinRows) {
      const int32_t e2 = gat_next_block(g, gt, e, r0, r1);
      if (int64_t(g.row_ptr[e2] - g.row_ptr[b]) * H > kGatBlockTile || int64_t(e2 - b) * H > kBlockDsl) break;
      // a joined block stays within the dense tiles' 32 nodes, so whether an env runs dense depends
      // on its own size, not on where the range began: the bits do not depend on the thread split
      if (e2 - b > kJoinMaxRows) break;
      e = e2;
    }
    const int64_t nd = int64_t(g.row_ptr[e] - g.row_ptr[b]) * H, ns = int64_t(e - b) * H;
    float* dpre = nd <= kGatBlockTile ? dpre_tile : gat_block_spill(0, nd);  // (block nnz, H)
    float* ds_l = ns <= kBlockDsl ? dsl_tile : gat_block_spill(1, ns);      // (e - b, H)
    const Base base{g.row_ptr[b], b, true};
    rows(dpre, ds_l, b, e, base);
    cols(dpre, ds_l, b, e, base);
    b = e;
  }
}

// the including TU's phases (gat_avx2.cpp, gat_avx512.cpp): the row phase over [r0, r1) and the
// column phase over rows [r0, r1) of gt (Set: dwh rows written), dpre / ds_l at base
void rows_phase(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh, const float* s_l,
                const float* s_r, const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1,
                Base base);
template <bool Set>
void cols_phase(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* dpre,
                const float* ds_l, const float* wh, const float* a_l, const float* a_r, const CsrTransposeView& gt,
                int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1, Base base);

// gat_aggregate_backward: both phases per env block
void one_pass_backward(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* wh,
                       const float* s_l, const float* s_r, const float* a_l, const float* a_r, const CsrView& g,
                       const CsrTransposeView& gt, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1,
                       bool set) {
  auto rows = [&](float* dpre, float* ds_l, int32_t b, int32_t e, Base base) {
    rows_phase(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, b, e, base);
  };
  auto run = [&]<bool Set>() {
    backward_blocks(g, gt, H, r0, r1, rows, [&](float* dpre, float* ds_l, int32_t b, int32_t e, Base base) {
      cols_phase<Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, b, e, base);
    });
  };
  if (set) run.template operator()<true>();
  else run.template operator()<false>();
}
