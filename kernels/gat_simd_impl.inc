// The fused GAT kernels, written once over a small vector vocabulary that gat_avx2.cpp and
// gat_avx512.cpp define (V, kW, vzero, vset1, vload, vstore, vfma, vadd, vsub, vmul, vexp, vload_n,
// vstore_n, vhsum)
// before including this file inside an anonymous namespace, so each TU keeps its own copy (no
// inline or template symbols are shared between ISAs). Features are SIMD; per-edge scalars
// scores are scalar gathers; exp and softmax are vectorised over a row's (edges x heads) block.

constexpr int kAcc = 4;  // accumulators per feature chunk: a chunk is kAcc * kW features

inline int32_t imin(int32_t a, int32_t b) { return a < b ? a : b; }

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

inline float leaky(float x) { return x > 0.f ? x : kSlope * x; }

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

void aggregate_forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                       int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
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
                             bool mean_heads, int32_t r0, int32_t r1) {
  const float w = mean_heads ? 1.f / float(H) : 1.f;
  for (int32_t i = r0; i < r1; ++i) {
    const int32_t p0 = g.row_ptr[i], p1 = g.row_ptr[i + 1];
    for (int32_t h = 0; h < H; ++h) {
      const float* gi = mean_heads ? dout + int64_t(i) * F : dout + (int64_t(i) * H + h) * F;  // (F)
      // dalpha_ij = w * g_i . Wh_j and its alpha-weighted mean
      float c = 0.f;
      for (int32_t p = p0; p < p1; ++p) {
        const float d = dot(gi, wh + (int64_t(g.col_idx[p]) * H + h) * F, F) * w;
        dpre[int64_t(p) * H + h] = d;
        c += alpha[int64_t(p) * H + h] * d;
      }
      // through the softmax and the LeakyReLU
      float sl = 0.f;
      const float sli = s_l[int64_t(i) * H + h];
      for (int32_t p = p0; p < p1; ++p) {
        const float de = alpha[int64_t(p) * H + h] * (dpre[int64_t(p) * H + h] - c);
        const float d = sli + s_r[int64_t(g.col_idx[p]) * H + h] > 0.f ? de : kSlope * de;
        dpre[int64_t(p) * H + h] = d;
        sl += d;
      }
      ds_l[int64_t(i) * H + h] = sl;
    }
  }
}

void aggregate_backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                             const float* dpre, const float* ds_l, const float* wh, const float* a_l, const float* a_r,
                             const CsrTransposeView& gt, int32_t H, int32_t F, bool mean_heads, int32_t r0,
                             int32_t r1) {
  const float w = mean_heads ? 1.f / float(H) : 1.f;
  for (int32_t j = r0; j < r1; ++j) {
    const int32_t t0 = gt.view.row_ptr[j], t1 = gt.view.row_ptr[j + 1];
    for (int32_t h = 0; h < H; ++h) {
      float sr = 0.f;
      for (int32_t t = t0; t < t1; ++t) sr += dpre[int64_t(gt.perm[t]) * H + h];
      const float sl = ds_l[int64_t(j) * H + h];
      float* dx = dwh + (int64_t(j) * H + h) * F;      // (F)
      const float* x = wh + (int64_t(j) * H + h) * F;  // (F)
      for (int32_t c0 = 0; c0 < F; c0 += kAcc * kW) {
        const Chunk c = chunk_of(imin(kAcc * kW, F - c0));
        // aggregation part: sum over in-edges (i -> j) of alpha_ij * g_i
        V acc[kAcc];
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
