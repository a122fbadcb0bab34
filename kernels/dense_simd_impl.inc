// The SIMD dense kernels (layernorm forward/backward, GELU forward/backward), written once over
// the vector vocabulary of kernels/vec_avx512.inc / vec_avx2.inc. dense_avx512.cpp and
// dense_avx2.cpp include the vocabulary and then this file inside an anonymous namespace, so
// each ISA keeps its own copy. The plain references are kernels/ref/dense_ref.h.
//
// Layernorm rows: a row of C floats is nv = ceil(C / kW) vectors, the last one under a lane mask
// (loaded as zeros beyond C, stored masked), so there is no per-element branch. Rows that fit in
// 8 vectors (forward) / 4 vectors (backward) stay in registers (a template on nv); wider rows (e.g. the 1288-wide
// observation) stream over the row from L1 in two (forward: three) passes.

// ---- layernorm ---------------------------------------------------------------------------

// the shape of a row: nv vectors, the last one holds `last` lanes (mask)
struct LnRow {
  int32_t nv;
  Mask last;
};
inline LnRow ln_row(int32_t C) {
  const int32_t nv = (C + kW - 1) / kW;
  return {nv, mask_n(C - (nv - 1) * kW)};
}
inline V ln_load(const float* p, int v, int nv, Mask last) { return v + 1 < nv ? vload(p + v * kW) : vload_m(p + v * kW, last); }
inline void ln_store(float* p, V x, int v, int nv, Mask last) {
  if (v + 1 < nv)
    vstore(p + v * kW, x);
  else
    vstore_m(p + v * kW, x, last);
}

// forward over rows [r0, r1) of NV-vector rows held in registers
template <int NV>
void ln_forward_reg(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                    int32_t C, Mask last, int32_t r0, int32_t r1) {
  const float inv_c = 1.f / float(C);
  for (int32_t i = r0; i < r1; ++i) {
    const float* xi = x + int64_t(i) * C;  // (C)
    V xv[NV];
    V s = vzero();
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) xv[v] = ln_load(xi, v, NV, last), s = vadd(s, xv[v]);
    const float m = vhsum(s) * inv_c;
    // centred row (zero beyond C) and its variance
    const V vm = vset1(m);
    V q = vzero();
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      xv[v] = vsub(xv[v], vm);
      if (v + 1 == NV) xv[v] = vkeep(xv[v], last);
      q = vfma(xv[v], xv[v], q);
    }
    const float rs = 1.f / fsqrt(vhsum(q) * inv_c + kEps);
    const V vrs = vset1(rs);
    float* yi = y + int64_t(i) * C;  // (C)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v)
      ln_store(yi, vfma(vmul(xv[v], vrs), ln_load(gamma, v, NV, last), ln_load(beta, v, NV, last)), v, NV, last);
    mean[i] = m;
    rstd[i] = rs;
  }
}

// forward over rows wider than the register path: sum, centred sum of squares, output
void ln_forward_stream(float* y, float* mean, float* rstd, const float* x, const float* gamma, const float* beta,
                       int32_t C, LnRow r, int32_t r0, int32_t r1) {
  const float inv_c = 1.f / float(C);
  for (int32_t i = r0; i < r1; ++i) {
    const float* xi = x + int64_t(i) * C;  // (C)
    V s0 = vzero(), s1 = vzero();
    int v = 0;
    for (; v + 2 < r.nv; v += 2) s0 = vadd(s0, vload(xi + v * kW)), s1 = vadd(s1, vload(xi + (v + 1) * kW));
    for (; v < r.nv; ++v) s0 = vadd(s0, ln_load(xi, v, r.nv, r.last));
    const float m = vhsum(vadd(s0, s1)) * inv_c;
    const V vm = vset1(m);
    V q0 = vzero(), q1 = vzero();
    for (v = 0; v + 2 < r.nv; v += 2) {
      const V d0 = vsub(vload(xi + v * kW), vm), d1 = vsub(vload(xi + (v + 1) * kW), vm);
      q0 = vfma(d0, d0, q0), q1 = vfma(d1, d1, q1);
    }
    for (; v < r.nv; ++v) {
      const V d = v + 1 < r.nv ? vsub(vload(xi + v * kW), vm) : vkeep(vsub(vload_m(xi + v * kW, r.last), vm), r.last);
      q0 = vfma(d, d, q0);
    }
    const float rs = 1.f / fsqrt(vhsum(vadd(q0, q1)) * inv_c + kEps);
    const V vrs = vset1(rs);
    float* yi = y + int64_t(i) * C;  // (C)
    for (v = 0; v < r.nv; ++v) {
      const V xh = vmul(vsub(ln_load(xi, v, r.nv, r.last), vm), vrs);
      ln_store(yi, vfma(xh, ln_load(gamma, v, r.nv, r.last), ln_load(beta, v, r.nv, r.last)), v, r.nv, r.last);
    }
    mean[i] = m;
    rstd[i] = rs;
  }
}

// backward over NV-vector rows in registers; dgamma / dbeta accumulate in registers over the
// rows and are added once at the end (nullptr: not stored). dx == nullptr skips the reductions.
template <int NV>
void ln_backward_reg(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                     const float* rstd, const float* gamma, int32_t C, Mask last, int32_t r0, int32_t r1) {
  const float inv_c = 1.f / float(C);
  V dg[NV], db[NV], g[NV];
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) dg[v] = vzero(), db[v] = vzero(), g[v] = ln_load(gamma, v, NV, last);
  for (int32_t i = r0; i < r1; ++i) {
    const float* xi = x + int64_t(i) * C;    // (C)
    const float* dyi = dy + int64_t(i) * C;  // (C)
    const V vm = vset1(mean[i]), vrs = vset1(rstd[i]);
    V xh[NV], dxh[NV];
    V s1 = vzero(), s2 = vzero();
    // x̂ and dx̂ = dy·γ; the lanes beyond C have dy = 0, so they add nothing anywhere
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const V d = ln_load(dyi, v, NV, last);
      xh[v] = vmul(vsub(ln_load(xi, v, NV, last), vm), vrs);
      dg[v] = vfma(d, xh[v], dg[v]);
      db[v] = vadd(db[v], d);
      dxh[v] = vmul(d, g[v]);
      s1 = vadd(s1, dxh[v]);
      s2 = vfma(dxh[v], xh[v], s2);
    }
    if (!dx) continue;
    // dx = rstd·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂))
    float sums[4];
    vhsum4(s1, s2, vzero(), vzero(), sums);
    const V m1 = vset1(sums[0] * inv_c), m2 = vset1(sums[1] * inv_c);
    float* dxi = dx + int64_t(i) * C;  // (C)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const V t = vfnma(xh[v], m2, vsub(dxh[v], m1));
      ln_store(dxi, vfma(vrs, t, ln_load(dxi, v, NV, last)), v, NV, last);
    }
  }
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) {
    if (dgamma) ln_store(dgamma, vadd(ln_load(dgamma, v, NV, last), dg[v]), v, NV, last);
    if (dbeta) ln_store(dbeta, vadd(ln_load(dbeta, v, NV, last), db[v]), v, NV, last);
  }
}

// dgamma += dy·x̂, dbeta += dy of one row, in memory (streaming rows)
inline void ln_param_grads_row(float* dgamma, float* dbeta, const float* dyi, const float* xi, V vm, V vrs, LnRow r) {
  for (int v = 0; v < r.nv; ++v) {
    const V d = ln_load(dyi, v, r.nv, r.last);
    const V xh = vmul(vsub(ln_load(xi, v, r.nv, r.last), vm), vrs);
    if (dgamma) ln_store(dgamma, vfma(d, xh, ln_load(dgamma, v, r.nv, r.last)), v, r.nv, r.last);
    if (dbeta) ln_store(dbeta, vadd(ln_load(dbeta, v, r.nv, r.last), d), v, r.nv, r.last);
  }
}

// backward over rows wider than the register path: reductions, then dx; parameter gradients
// accumulate in memory row by row
void ln_backward_stream(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x, const float* mean,
                        const float* rstd, const float* gamma, int32_t C, LnRow r, int32_t r0, int32_t r1) {
  const float inv_c = 1.f / float(C);
  for (int32_t i = r0; i < r1; ++i) {
    const float* xi = x + int64_t(i) * C;    // (C)
    const float* dyi = dy + int64_t(i) * C;  // (C)
    const V vm = vset1(mean[i]), vrs = vset1(rstd[i]);
    if (dgamma || dbeta) ln_param_grads_row(dgamma, dbeta, dyi, xi, vm, vrs, r);
    if (!dx) continue;
    // mean(dx̂) and mean(dx̂·x̂)
    V s1 = vzero(), s2 = vzero();
    for (int v = 0; v < r.nv; ++v) {
      const V dxh = vmul(ln_load(dyi, v, r.nv, r.last), ln_load(gamma, v, r.nv, r.last));
      s1 = vadd(s1, dxh);
      s2 = vfma(dxh, vmul(vsub(ln_load(xi, v, r.nv, r.last), vm), vrs), s2);
    }
    float sums[4];
    vhsum4(s1, s2, vzero(), vzero(), sums);
    const V m1 = vset1(sums[0] * inv_c), m2 = vset1(sums[1] * inv_c);
    float* dxi = dx + int64_t(i) * C;  // (C)
    for (int v = 0; v < r.nv; ++v) {
      const V dxh = vmul(ln_load(dyi, v, r.nv, r.last), ln_load(gamma, v, r.nv, r.last));
      const V xh = vmul(vsub(ln_load(xi, v, r.nv, r.last), vm), vrs);
      ln_store(dxi, vfma(vrs, vfnma(xh, m2, vsub(dxh, m1)), ln_load(dxi, v, r.nv, r.last)), v, r.nv, r.last);
    }
  }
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

void layernorm_backward_impl(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                             const float* mean, const float* rstd, const float* gamma, int32_t C, int32_t r0,
                             int32_t r1) {
  const LnRow r = ln_row(C);
  switch (r.nv) {
    case 1: return ln_backward_reg<1>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 2: return ln_backward_reg<2>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 3: return ln_backward_reg<3>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    case 4: return ln_backward_reg<4>(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r.last, r0, r1);
    default: break;
  }
  ln_backward_stream(dx, dgamma, dbeta, dy, x, mean, rstd, gamma, C, r, r0, r1);
}

// ---- GELU --------------------------------------------------------------------------------

// Φ(x) = ½(1 + erf(x/√2)) and φ(x) = exp(-x²/2)/√(2π) together. erf by Abramowitz & Stegun
// 7.1.26 (|error| <= 1.5e-7): erf(z) = 1 - t(a1 + t(a2 + t(a3 + t(a4 + t a5)))) e^{-z²},
// t = 1/(1 + p z), z >= 0, odd symmetry for z < 0.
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

// y = x·Φ(x) over [i0, i1); the tail under a mask
void gelu_forward_impl(float* y, const float* x, int64_t i0, int64_t i1) {
  int64_t i = i0;
  V cdf, pdf;
  for (; i + kW <= i1; i += kW) {
    const V v = vload(x + i);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore(y + i, vmul(v, cdf));
  }
  if (i < i1) {
    const Mask m = mask_n(int(i1 - i));
    const V v = vload_m(x + i, m);
    normal_cdf_pdf(v, &cdf, &pdf);
    vstore_m(y + i, vmul(v, cdf), m);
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
