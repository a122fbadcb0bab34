// The SIMD sparse-row kernels (kernels/sparse_rows.h), written once over the vector vocabulary of
// kernels/vec_avx512.inc / vec_avx2.inc. sparse_rows_avx512.cpp and sparse_rows_avx2.cpp include
// the vocabulary, define compress_row (their ISA's compress), then include this file inside an
// anonymous namespace.
//
// The products run over column panels of up to 4 vectors (64 columns on AVX-512, 32 on AVX2),
// the last panel's last vector under a lane mask. A forward row keeps two accumulator sets
// (even and odd nonzeros), so consecutive FMAs into one vector are two nonzeros apart; the
// nonzeros' weight rows come from L2 (27m_vs_30m's W is 1288 x 64 floats, 330 KB). Stats, forward
// and product together take ~4.3 ns a nonzero against ~1.9 ns an entry for LN + the dense layer
// (`bench kernels --filter obs_embed`), which is why the policy takes this path only below a
// quarter of the entries. (The product by columns, each gradient row summed in registers, measured
// the same: 3,730-3,739 against 3,733-3,764 µs; dropped.)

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

// one row's panel: z = rstd·(Σ_j (val_j·gamma[col_j])·W[col_j] − mean·g) + c; W, g, c, z at the
// panel's column
template <int NV, bool Whole>
void forward_row(float* z, const int32_t* col, const float* val, int32_t nz, const float* gamma, const float* W,
                 int32_t N, float m, float s, const float* g, const float* c, Mask last) {
  V a0[NV], a1[NV];  // even / odd nonzeros
  for (int v = 0; v < NV; ++v) a0[v] = a1[v] = vzero();
  int32_t j = 0;
  for (; j + 2 <= nz; j += 2) {
    const V x0 = vset1(val[j] * gamma[col[j]]), x1 = vset1(val[j + 1] * gamma[col[j + 1]]);
    const float* w0 = W + int64_t(col[j]) * N;
    const float* w1 = W + int64_t(col[j + 1]) * N;
    for (int v = 0; v < NV; ++v) {
      a0[v] = vfma(x0, sr_load<NV, Whole>(w0, v, last), a0[v]);
      a1[v] = vfma(x1, sr_load<NV, Whole>(w1, v, last), a1[v]);
    }
  }
  if (j < nz) {
    const V x0 = vset1(val[j] * gamma[col[j]]);
    const float* w0 = W + int64_t(col[j]) * N;
    for (int v = 0; v < NV; ++v) a0[v] = vfma(x0, sr_load<NV, Whole>(w0, v, last), a0[v]);
  }
  const V mv = vset1(m), sv = vset1(s);
  for (int v = 0; v < NV; ++v) {
    const V t = vfnma(mv, sr_load<NV, Whole>(g, v, last), vadd(a0[v], a1[v]));
    sr_store<NV, Whole>(z, vfma(sv, t, sr_load<NV, Whole>(c, v, last)), v, last);
  }
}

// one row's panel: dW[col_j] += val_j·(s·dy)
template <int NV, bool Whole>
void tmatmul_row(float* dW, const int32_t* col, const float* val, int32_t nz, const float* dy, float s, int32_t N,
                 Mask last) {
  V d[NV];
  for (int v = 0; v < NV; ++v) d[v] = vmul(vset1(s), sr_load<NV, Whole>(dy, v, last));
  for (int32_t j = 0; j < nz; ++j) {
    const V x = vset1(val[j]);
    float* p = dW + int64_t(col[j]) * N;
    for (int v = 0; v < NV; ++v) sr_store<NV, Whole>(p, vfma(x, d[v], sr_load<NV, Whole>(p, v, last)), v, last);
  }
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

void ln_linear_forward_impl(float* z, const SparseRows& x, const float* mean, const float* rstd, const float* gamma,
                            const float* W, const float* g, const float* c, int32_t N) {
  for_panels(N, [&]<int NV, bool Whole>(int32_t o, Mask last) {
    for (int32_t r = 0; r < x.n; ++r) {
      const int32_t j0 = x.row_ptr[r];
      forward_row<NV, Whole>(z + int64_t(r) * N + o, x.col + j0, x.val + j0, x.row_ptr[r + 1] - j0, gamma, W + o, N,
                             mean[r], rstd[r], g + o, c + o, last);
    }
  });
}

void tmatmul_acc_impl(float* dW, const SparseRows& x, const float* s, const float* dy, int32_t N) {
  for_panels(N, [&]<int NV, bool Whole>(int32_t o, Mask last) {
    for (int32_t r = 0; r < x.n; ++r) {
      const int32_t j0 = x.row_ptr[r];
      tmatmul_row<NV, Whole>(dW + o, x.col + j0, x.val + j0, x.row_ptr[r + 1] - j0, dy + int64_t(r) * N + o,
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
