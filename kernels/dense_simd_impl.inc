// The SIMD dense kernels (layernorm forward/backward, GELU forward/backward), written once over
// the vector vocabulary of kernels/vec_avx512.inc / vec_avx2.inc. dense_avx512.cpp and
// dense_avx2.cpp include the vocabulary and then this file inside an anonymous namespace, so
// each ISA keeps its own copy. The plain references are kernels/ref/dense_ref.h.
//
// Besides the vocabulary, the including file defines vsqrt(V) (lane-wise, correctly rounded).
//
// Layernorm rows: a row of C floats is nv = ceil(C / kW) vectors, the last one under a lane mask
// (loaded as zeros beyond C, stored masked) unless C is a multiple of kW, so there is no
// per-element branch. The forward (a template on nv up to 8 vectors; wider rows, e.g. the 1288-wide
// observation, in three passes over the row from L1) and the backward of rows wider than 4 vectors
// take kLnGroup rows at a time, interleaved (below); the backward of rows up to 4 vectors keeps a
// row and the parameter gradients in registers.

// ---- layernorm ---------------------------------------------------------------------------

// the shape of a row: nv vectors, the last one holds `last` lanes (mask). Vectors v + 1 < nm are
// whole: nm = nv, or nv + 1 when C is a multiple of kW, so that a full row takes no masked load or
// store (a masked store costs ~12 cycles on Zen 1).
struct LnRow {
  int32_t nv, nm;
  Mask last;
};
inline int32_t ln_whole(int32_t C, int32_t nv) { return nv + (C % kW == 0); }
inline LnRow ln_row(int32_t C) {
  const int32_t nv = (C + kW - 1) / kW;
  return {nv, ln_whole(C, nv), mask_n(C - (nv - 1) * kW)};
}
inline V ln_load(const float* p, int v, int nm, Mask last) { return v + 1 < nm ? vload(p + v * kW) : vload_m(p + v * kW, last); }
inline void ln_store(float* p, V x, int v, int nm, Mask last) {
  if (v + 1 < nm)
    vstore(p + v * kW, x);
  else
    vstore_m(p + v * kW, x, last);
}

// Software prefetch of line v of each of rows [i, i + n) of a (M, C) array (the observation rows
// stream from memory at the PPO batch, and 4 interleaved rows per array defeat the hardware
// prefetchers, which see new short streams at every group). Steps a char pointer: GCC 12 drops
// prefetches from float-stepping inline helpers.
inline void ln_prefetch_line(const float* a, int32_t C, int32_t i, int32_t n, int v) {
  const char* p = reinterpret_cast<const char*>(a + int64_t(i) * C) + int64_t(v) * 64;
  for (int32_t g = 0; g < n; ++g, p += int64_t(C) * sizeof(float)) _mm_prefetch(p, _MM_HINT_T0);
}

// whether a call's two row arrays exceed the L2 (1 MB): only then do the software prefetches pay
inline bool ln_streams(int32_t C, int32_t r0, int32_t r1) { return int64_t(r1 - r0) * C * 2 * int64_t(sizeof(float)) > (1 << 20); }

// Rows are taken kLnGroup at a time with each row's operations in its one-row order, interleaved
// across the group, so the rows' reduction chains (serial adds over the row's vectors, then the
// horizontal sum and the square root) overlap instead of running back to back; a row's vectors
// are re-read from L1 where a pass needs them again. Results are those of one row at a time.
constexpr int32_t kLnGroup = 4;

// the horizontal sums of G <= 4 row vectors in lanes 0..G-1, all by vhsum4's tree, so a row's sum
// has the same bits whichever group (or none) it is taken in
template <int G>
V hsum_rows(const V* s) {
  static_assert(G >= 1 && G <= 4, "hsum_rows: 1 to 4 rows");
  const V z = vzero();
  return vhsum4_v(s[0], G > 1 ? s[1] : z, G > 2 ? s[2] : z, G > 3 ? s[3] : z);
}

// forward of G rows from row i, NV-vector rows: the G rows' two reductions each take one
// vhsum4 (instead of one horizontal sum per row), their mean and 1/std stay in lanes 0..G-1
template <int NV, int G>
void ln_forward_rows(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                     int32_t C, Mask last, int32_t i) {
  const V inv_c = vset1(1.f / float(C));
  const int nm = ln_whole(C, NV);
  const float* xr[G];  // (G)(C)
  V s[G], q[G], vm[G], vrs[G];
  for (int g = 0; g < G; ++g) xr[g] = x + int64_t(i + g) * C, s[g] = vzero(), q[g] = vzero();
  // row sums, then the centred sums of squares (zero beyond C)
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v)
    for (int g = 0; g < G; ++g) s[g] = vadd(s[g], ln_load(xr[g], v, nm, last));
  const V means = vmul(hsum_rows<G>(s), inv_c);  // (G) in lanes
  for (int g = 0; g < G; ++g) vm[g] = vbroadcast_lane(means, g);
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v)
    for (int g = 0; g < G; ++g) {
      V d = vsub(ln_load(xr[g], v, nm, last), vm[g]);
      if (v + 1 == nm) d = vkeep(d, last);
      q[g] = vfma(d, d, q[g]);
    }
  const V rs = vdiv(vset1(1.f), vsqrt(vfma(hsum_rows<G>(q), inv_c, vset1(kEps))));  // (G) in lanes
  for (int g = 0; g < G; ++g) vrs[g] = vbroadcast_lane(rs, g);
  vstore_n(mean + i, means, G), vstore_n(rstd + i, rs, G);
  // y = x̂·γ + β
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) {
    const V gv = ln_load(gamma, v, nm, last), bv = ln_load(beta, v, nm, last);
    for (int g = 0; g < G; ++g) {
      V d = vsub(ln_load(xr[g], v, nm, last), vm[g]);
      if (v + 1 == nm) d = vkeep(d, last);
      ln_store(y + int64_t(i + g) * C, vfma(vmul(d, vrs[g]), gv, bv), v, nm, last);
    }
  }
}

// forward over rows [r0, r1) of NV-vector rows: groups of kLnGroup, then single rows
template <int NV>
void ln_forward_reg(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                    int32_t C, Mask last, int32_t r0, int32_t r1) {
  int32_t i = r0;
  for (; i + kLnGroup <= r1; i += kLnGroup) ln_forward_rows<NV, kLnGroup>(y, mean, rstd, x, gamma, beta, C, last, i);
  for (; i < r1; ++i) ln_forward_rows<NV, 1>(y, mean, rstd, x, gamma, beta, C, last, i);
}

// forward of G rows from row i, rows wider than the register path: sum, centred sum of squares,
// output, each over the row from L1 (two accumulators per row); PF: the output pass prefetches the
// next group's x rows (calls whose rows stream from memory)
template <int G, bool PF>
void ln_forward_stream_rows(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                            int32_t C, LnRow r, int32_t i, int32_t r1) {
  const int32_t pf = PF ? std::max(0, std::min(G, r1 - (i + G))) : 0;  // rows of the next group
  const float inv_c = 1.f / float(C);
  const float* xr[G];  // (G)(C)
  V s0[G], s1[G], vm[G], vrs[G];
  for (int g = 0; g < G; ++g) xr[g] = x + int64_t(i + g) * C, s0[g] = vzero(), s1[g] = vzero();
  int v = 0;
  for (; v + 2 < r.nv; v += 2)
    for (int g = 0; g < G; ++g)
      s0[g] = vadd(s0[g], vload(xr[g] + v * kW)), s1[g] = vadd(s1[g], vload(xr[g] + (v + 1) * kW));
  for (; v < r.nv; ++v)
    for (int g = 0; g < G; ++g) s0[g] = vadd(s0[g], ln_load(xr[g], v, r.nm, r.last));
  float m[G];
  for (int g = 0; g < G; ++g) m[g] = vhsum(vadd(s0[g], s1[g])) * inv_c, vm[g] = vset1(m[g]);
  // the centred sums of squares reuse the accumulators
  for (int g = 0; g < G; ++g) s0[g] = vzero(), s1[g] = vzero();
  for (v = 0; v + 2 < r.nv; v += 2)
    for (int g = 0; g < G; ++g) {
      const V d0 = vsub(vload(xr[g] + v * kW), vm[g]), d1 = vsub(vload(xr[g] + (v + 1) * kW), vm[g]);
      s0[g] = vfma(d0, d0, s0[g]), s1[g] = vfma(d1, d1, s1[g]);
    }
  for (; v < r.nv; ++v)
    for (int g = 0; g < G; ++g) {
      const V d = v + 1 < r.nm ? vsub(vload(xr[g] + v * kW), vm[g])
                               : vkeep(vsub(vload_m(xr[g] + v * kW, r.last), vm[g]), r.last);
      s0[g] = vfma(d, d, s0[g]);
    }
  for (int g = 0; g < G; ++g) {
    const float rs = 1.f / fsqrt(vhsum(vadd(s0[g], s1[g])) * inv_c + kEps);
    vrs[g] = vset1(rs), mean[i + g] = m[g], rstd[i + g] = rs;
  }
  // y = x̂·γ + β
  for (v = 0; v < r.nv; ++v) {
    if (PF) ln_prefetch_line(x, C, i + G, pf, v);
    const V gv = ln_load(gamma, v, r.nm, r.last), bv = ln_load(beta, v, r.nm, r.last);
    for (int g = 0; g < G; ++g) {
      const V xh = vmul(vsub(ln_load(xr[g], v, r.nm, r.last), vm[g]), vrs[g]);
      ln_store(y + int64_t(i + g) * C, vfma(xh, gv, bv), v, r.nm, r.last);
    }
  }
}

// forward over rows wider than the register path: groups of kLnGroup (prefetching when the call's
// rows exceed the L2), then single rows
void ln_forward_stream(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                       int32_t C, LnRow r, int32_t r0, int32_t r1) {
  int32_t i = r0;
  if (ln_streams(C, r0, r1)) {
    for (; i + kLnGroup <= r1; i += kLnGroup)
      ln_forward_stream_rows<kLnGroup, true>(y, mean, rstd, x, gamma, beta, C, r, i, r1);
  } else {
    for (; i + kLnGroup <= r1; i += kLnGroup)
      ln_forward_stream_rows<kLnGroup, false>(y, mean, rstd, x, gamma, beta, C, r, i, r1);
  }
  for (; i < r1; ++i) ln_forward_stream_rows<1, false>(y, mean, rstd, x, gamma, beta, C, r, i, r1);
}

// The rows of one backward group: pointers, mean and rstd broadcast, and the two row reductions
// mean(dx̂) and mean(dx̂·x̂) (dx̂ = dy·γ) once summed.
template <int G>
struct LnBackRows {
  const float* x[G];   // (G)(C)
  const float* dy[G];  // (G)(C)
  V vm[G], vrs[G], s1[G], s2[G];
  LnBackRows(const float* xs, const float* dys, const float* mean, const float* rstd, int32_t C, int32_t i) {
    for (int g = 0; g < G; ++g) {
      x[g] = xs + int64_t(i + g) * C, dy[g] = dys + int64_t(i + g) * C;
      vm[g] = vset1(mean[i + g]), vrs[g] = vset1(rstd[i + g]), s1[g] = vzero(), s2[g] = vzero();
    }
  }
  V xhat(int g, int v, int nm, Mask last) const { return vmul(vsub(ln_load(x[g], v, nm, last), vm[g]), vrs[g]); }
};

// dx += rstd·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂)) for the G rows of b, their sums reduced by vhsum4
// (two rows per call; a row's sums do not depend on the other row's)
// (Set: dx = ..., no load of dx)
template <int G, bool Set>
void ln_backward_dx(float* dx, const LnBackRows<G>& b, const float* gamma, int32_t C, LnRow r, int32_t i) {
  const float inv_c = 1.f / float(C);
  V m1[G], m2[G];
  for (int g = 0; g < G; g += 2) {
    float sums[4];
    if (g + 1 < G) vhsum4(b.s1[g], b.s2[g], b.s1[g + 1], b.s2[g + 1], sums);
    else vhsum4(b.s1[g], b.s2[g], vzero(), vzero(), sums);
    m1[g] = vset1(sums[0] * inv_c), m2[g] = vset1(sums[1] * inv_c);
    if (g + 1 < G) m1[g + 1] = vset1(sums[2] * inv_c), m2[g + 1] = vset1(sums[3] * inv_c);
  }
#pragma GCC unroll 8
  for (int v = 0; v < r.nv; ++v) {
    const V gv = ln_load(gamma, v, r.nm, r.last);
    for (int g = 0; g < G; ++g) {
      float* dxi = dx + int64_t(i + g) * C;  // (C)
      const V t = vfnma(b.xhat(g, v, r.nm, r.last), m2[g], vsub(vmul(ln_load(b.dy[g], v, r.nm, r.last), gv), m1[g]));
      ln_store(dxi, Set ? vmul(b.vrs[g], t) : vfma(b.vrs[g], t, ln_load(dxi, v, r.nm, r.last)), v, r.nm, r.last);
    }
  }
}

// One row of the register backward: x̂, dx̂ = dy·γ and the two row sums s1 = Σ dx̂, s2 = Σ dx̂·x̂
// (the lanes beyond C have dy = 0, so they add nothing anywhere); dgamma, dbeta accumulate.
template <int NV>
struct LnBackRow {
  V xh[NV], dxh[NV], s1, s2, vrs;
  LnBackRow(const float* xi, const float* dyi, float mean, float rstd, const V* g, V* dg, V* db, int nm, Mask last) {
    const V vm = vset1(mean);
    vrs = vset1(rstd), s1 = vzero(), s2 = vzero();
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const V d = ln_load(dyi, v, nm, last);
      xh[v] = vmul(vsub(ln_load(xi, v, nm, last), vm), vrs);
      dg[v] = vfma(d, xh[v], dg[v]);
      db[v] = vadd(db[v], d);
      dxh[v] = vmul(d, g[v]);
      s1 = vadd(s1, dxh[v]);
      s2 = vfma(dxh[v], xh[v], s2);
    }
  }
  // dx += rstd·(dx̂ − m1 − x̂·m2), m1 = mean(dx̂), m2 = mean(dx̂·x̂) broadcast (Set: dx = ...)
  template <bool Set>
  void add_dx(float* dxi, V m1, V m2, int nm, Mask last) const {
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const V t = vfnma(xh[v], m2, vsub(dxh[v], m1));
      ln_store(dxi, Set ? vmul(vrs, t) : vfma(vrs, t, ln_load(dxi, v, nm, last)), v, nm, last);
    }
  }
};

// backward over NV-vector rows in registers, two rows at a time (their four row sums in one
// vhsum4; a row's sums are the same bits alone or paired); dgamma / dbeta accumulate in registers
// over the rows in order and are added once at the end (nullptr: not stored). dx == nullptr skips
// the dx pass; Set writes dx instead of adding to it.
template <int NV, bool Set>
void ln_backward_reg(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                     const float* rstd, const float* gamma, int32_t C, Mask last, int32_t r0, int32_t r1) {
  const V inv_c = vset1(1.f / float(C));
  const int nm = ln_whole(C, NV);
  V dg[NV], db[NV], g[NV];
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) dg[v] = vzero(), db[v] = vzero(), g[v] = ln_load(gamma, v, nm, last);
  int32_t i = r0;
  for (; i + 2 <= r1; i += 2) {
    const int64_t o = int64_t(i) * C;
    const LnBackRow<NV> a(x + o, dy + o, mean[i], rstd[i], g, dg, db, nm, last);
    const LnBackRow<NV> b(x + o + C, dy + o + C, mean[i + 1], rstd[i + 1], g, dg, db, nm, last);
    if (!dx) continue;
    const V m = vmul(vhsum4_v(a.s1, a.s2, b.s1, b.s2), inv_c);  // (4) m1, m2 of a, then of b
    a.template add_dx<Set>(dx + o, vbroadcast_lane(m, 0), vbroadcast_lane(m, 1), nm, last);
    b.template add_dx<Set>(dx + o + C, vbroadcast_lane(m, 2), vbroadcast_lane(m, 3), nm, last);
  }
  if (i < r1) {
    const int64_t o = int64_t(i) * C;
    const LnBackRow<NV> a(x + o, dy + o, mean[i], rstd[i], g, dg, db, nm, last);
    if (dx) {
      const V m = vmul(vhsum4_v(a.s1, a.s2, vzero(), vzero()), inv_c);  // (2) m1, m2
      a.template add_dx<Set>(dx + o, vbroadcast_lane(m, 0), vbroadcast_lane(m, 1), nm, last);
    }
  }
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) {
    if (dgamma) ln_store(dgamma, vadd(ln_load(dgamma, v, nm, last), dg[v]), v, nm, last);
    if (dbeta) ln_store(dbeta, vadd(ln_load(dbeta, v, nm, last), db[v]), v, nm, last);
  }
}

// backward of G rows from row i over rows wider than the register path: dgamma / dbeta in memory,
// each vector loaded and stored once per group with the rows added in order
template <int G, bool Set>
void ln_backward_stream_rows(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, LnRow r,
                             int32_t i) {
  LnBackRows<G> b(x, dy, mean, rstd, C, i);
  for (int v = 0; v < r.nv; ++v) {
    const V gv = ln_load(gamma, v, r.nm, r.last);
    V dgv = dgamma ? ln_load(dgamma, v, r.nm, r.last) : vzero();
    V dbv = dbeta ? ln_load(dbeta, v, r.nm, r.last) : vzero();
    for (int g = 0; g < G; ++g) {
      const V d = ln_load(b.dy[g], v, r.nm, r.last), xh = b.xhat(g, v, r.nm, r.last);
      dgv = vfma(d, xh, dgv);
      dbv = vadd(dbv, d);
      if (!dx) continue;
      const V dxh = vmul(d, gv);
      b.s1[g] = vadd(b.s1[g], dxh);
      b.s2[g] = vfma(dxh, xh, b.s2[g]);
    }
    if (dgamma) ln_store(dgamma, dgv, v, r.nm, r.last);
    if (dbeta) ln_store(dbeta, dbv, v, r.nm, r.last);
  }
  if (dx) ln_backward_dx<G, Set>(dx, b, gamma, C, r, i);
}

// dgamma += Σ dy·x̂ and dbeta += Σ dy over G rows from i, for a layer with no input gradient (the
// observation layernorm): whole vectors without per-vector tests, then the masked tail; each
// vector adds the rows in order, as ln_backward_stream_rows does, so the bits are the same. PF:
// the next group's rows are prefetched (for calls that stream from memory; from L3 the hints cost
// more than they save).
template <int G, bool PF>
void ln_param_grads_rows(float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                         const float* rstd, int32_t C, LnRow r, int32_t i, int32_t r1) {
  const float* xr = x + int64_t(i) * C;    // (G, C)
  const float* dyr = dy + int64_t(i) * C;  // (G, C)
  const int32_t pf = std::max(0, std::min(G, r1 - (i + G)));  // next group's rows, prefetched as this one goes
  V vm[G], vrs[G];
  for (int g = 0; g < G; ++g) vm[g] = vset1(mean[i + g]), vrs[g] = vset1(rstd[i + g]);
  // vector v of the G rows into dgamma / dbeta; Tail: under the row's mask (dy = 0 beyond C)
  auto column = [&]<bool Tail>(int v) {
    auto load = [&](const float* p) { return Tail ? vload_m(p + v * kW, r.last) : vload(p + v * kW); };
    V dgv = load(dgamma), dbv = load(dbeta);
    for (int g = 0; g < G; ++g) {
      const V d = load(dyr + int64_t(g) * C);
      const V xh = vmul(vsub(load(xr + int64_t(g) * C), vm[g]), vrs[g]);
      dgv = vfma(d, xh, dgv), dbv = vadd(dbv, d);
    }
    if (Tail) vstore_m(dgamma + v * kW, dgv, r.last), vstore_m(dbeta + v * kW, dbv, r.last);
    else vstore(dgamma + v * kW, dgv), vstore(dbeta + v * kW, dbv);
  };
  const int whole = r.nm - 1;  // vectors without a mask
  int v = 0;
  for (; v < whole; ++v) {
    if (PF) ln_prefetch_line(x, C, i + G, pf, v);
    if (PF) ln_prefetch_line(dy, C, i + G, pf, v);
    column.template operator()<false>(v);
  }
  if (v < r.nv) column.template operator()<true>(v);
}

// backward over rows wider than the register path: groups of kLnGroup, then single rows
template <bool Set>
void ln_backward_stream(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                        const float* rstd, const float* gamma, int32_t C, LnRow r, int32_t r0, int32_t r1) {
  int32_t i = r0;
  if (!dx && dgamma && dbeta) {
    if (ln_streams(C, r0, r1)) {
      for (; i + kLnGroup <= r1; i += kLnGroup)
        ln_param_grads_rows<kLnGroup, true>(dgamma, dbeta, dy, x, mean, rstd, C, r, i, r1);
    } else {
      for (; i + kLnGroup <= r1; i += kLnGroup)
        ln_param_grads_rows<kLnGroup, false>(dgamma, dbeta, dy, x, mean, rstd, C, r, i, r1);
    }
    for (; i < r1; ++i) ln_param_grads_rows<1, false>(dgamma, dbeta, dy, x, mean, rstd, C, r, i, r1);
    return;
  }
  for (; i + kLnGroup <= r1; i += kLnGroup)
    ln_backward_stream_rows<kLnGroup, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r, i);
  for (; i < r1; ++i) ln_backward_stream_rows<1, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r, i);
}

void layernorm_forward_impl(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                            int32_t C, int32_t r0, int32_t r1) {
  const LnRow r = ln_row(C);
  switch (r.nv) {
    case 1: return ln_forward_reg<1>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 2: return ln_forward_reg<2>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 3: return ln_forward_reg<3>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 4: return ln_forward_reg<4>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 5: return ln_forward_reg<5>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 6: return ln_forward_reg<6>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 7: return ln_forward_reg<7>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    case 8: return ln_forward_reg<8>(y, mean, rstd, x, gamma, beta, C, r.last, r0, r1);
    default: break;
  }
  ln_forward_stream(y, mean, rstd, x, gamma, beta, C, r, r0, r1);
}

template <bool Set>
void layernorm_backward_rows(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                             int32_t r1) {
  const LnRow r = ln_row(C);
  switch (r.nv) {
    case 1: return ln_backward_reg<1, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 2: return ln_backward_reg<2, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 3: return ln_backward_reg<3, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 4: return ln_backward_reg<4, Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    default: break;
  }
  ln_backward_stream<Set>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r, r0, r1);
}

void layernorm_backward_impl(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                             int32_t r1, bool set_dx) {
  if (set_dx) return layernorm_backward_rows<true>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r0, r1);
  layernorm_backward_rows<false>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r0, r1);
}

// ---- GELU --------------------------------------------------------------------------------

// Φ(x) = ½(1 + erf(x/√2)) and φ(x) = exp(-x²/2)/√(2π) together, for the backward. erf by
// Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7): erf(z) = 1 - t(a1 + t(a2 + t(a3 + t(a4 + t a5))))
// e^{-z²}, t = 1/(1 + p z), z >= 0, odd symmetry for z < 0; the e^{-z²} it needs is φ's.
inline void normal_cdf_pdf(V x, V* cdf, V* pdf) {
  const V z = vmul(x, vset1(0.70710678118654752f));
  const V az = vabs(z);
  const V t = vdiv(vset1(1.f), vfma(vset1(0.3275911f), az, vset1(1.f)));
  V poly = vset1(1.061405429f);
  poly = vfma(poly, t, vset1(-1.453152027f));
  poly = vfma(poly, t, vset1(1.421413741f));
  poly = vfma(poly, t, vset1(-0.284496736f));
  poly = vfma(poly, t, vset1(0.254829592f));
  poly = vmul(poly, t);
  const V g = vexp(vmul(vset1(-1.f), vmul(az, az)));  // e^{-z²} = e^{-x²/2}
  const V erf = vcopysign(vfnma(poly, g, vset1(1.f)), z);
  *cdf = vmul(vset1(0.5f), vadd(vset1(1.f), erf));
  *pdf = vmul(g, vset1(0.39894228040143267794f));
}

// Φ(x) alone, for the forward, without an exp: erf(z) by the 13/8-degree odd/even rational
// interpolant of Eigen 3.4 (its coefficients, generic_fast_erf_float in
// unsupported/Eigen/src/SpecialFunctions/SpecialFunctionsImpl.h; a couple of ulp on [-4, 4], and
// erf = ±1 in float beyond). Cheaper than the A&S form once no φ is wanted (~1.6x on AVX2).
inline V normal_cdf(V x) {
  const V z = vmax(vmin(vmul(x, vset1(0.70710678118654752f)), vset1(4.f)), vset1(-4.f));
  const V z2 = vmul(z, z);
  V p = vfma(z2, vset1(-2.72614225801306e-10f), vset1(2.77068142495902e-08f));
  p = vfma(z2, p, vset1(-2.10102402082508e-06f));
  p = vfma(z2, p, vset1(-5.69250639462346e-05f));
  p = vfma(z2, p, vset1(-7.34990630326855e-04f));
  p = vfma(z2, p, vset1(-2.95459980854025e-03f));
  p = vfma(z2, p, vset1(-1.60960333262415e-02f));
  V q = vfma(z2, vset1(-1.45660718464996e-05f), vset1(-2.13374055278905e-04f));
  q = vfma(z2, q, vset1(-1.68282697438203e-03f));
  q = vfma(z2, q, vset1(-7.37332916720468e-03f));
  q = vfma(z2, q, vset1(-1.42647390514189e-02f));
  return vfma(vset1(0.5f), vdiv(vmul(z, p), q), vset1(0.5f));
}

// y = x·Φ(x) over [i0, i1); the tail under a mask
void gelu_forward_impl(float* y, const float* x, int64_t i0, int64_t i1) {
  int64_t i = i0;
  for (; i + kW <= i1; i += kW) {
    const V v = vload(x + i);
    vstore(y + i, vmul(v, normal_cdf(v)));
  }
  if (i < i1) {
    const Mask m = mask_n(int(i1 - i));
    const V v = vload_m(x + i, m);
    vstore_m(y + i, vmul(v, normal_cdf(v)), m);
  }
}

// dx += dy·(Φ(x) + x·φ(x)) over [i0, i1)
void gelu_backward_impl(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1) {
  int64_t i = i0;
  V cdf, pdf;
  for (; i + kW <= i1; i += kW) {
    const V v = vload(x + i);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore(dx + i, vfma(vload(dy + i), vfma(v, pdf, cdf), vload(dx + i)));
  }
  if (i < i1) {
    const Mask m = mask_n(int(i1 - i));
    const V v = vload_m(x + i, m);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore_m(dx + i, vfma(vload_m(dy + i, m), vfma(v, pdf, cdf), vload_m(dx + i, m)), m);
  }
}

// y = x·Φ(x) and x ← Φ(x) + x·φ(x) over [i0, i1): Φ by the A&S form, whose e^{-x²/2} is φ's
void gelu_forward_train_impl(float* y, float* x_slope, int64_t i0, int64_t i1) {
  int64_t i = i0;
  V cdf, pdf;
  for (; i + kW <= i1; i += kW) {
    const V v = vload(x_slope + i);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore(y + i, vmul(v, cdf));
    vstore(x_slope + i, vfma(v, pdf, cdf));
  }
  if (i < i1) {
    const Mask m = mask_n(int(i1 - i));
    const V v = vload_m(x_slope + i, m);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore_m(y + i, vmul(v, cdf), m);
    vstore_m(x_slope + i, vfma(v, pdf, cdf), m);
  }
}

// dx += dy·slope over [i0, i1)
void gelu_backward_slope_impl(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1, bool set_dx) {
  int64_t i = i0;
  if (set_dx) {  // dx = dy·slope
    for (; i + kW <= i1; i += kW) vstore(dx + i, vmul(vload(dy + i), vload(slope + i)));
  } else {
    for (; i + kW <= i1; i += kW) vstore(dx + i, vfma(vload(dy + i), vload(slope + i), vload(dx + i)));
  }
  if (i < i1) {
    const Mask m = mask_n(int(i1 - i));
    const V p = vload_m(dy + i, m), s = vload_m(slope + i, m);
    vstore_m(dx + i, set_dx ? vmul(p, s) : vfma(p, s, vload_m(dx + i, m)), m);
  }
}
