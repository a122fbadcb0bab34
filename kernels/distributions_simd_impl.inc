// The SIMD softmax family and categorical kernels, written once over the vector vocabulary of
// kernels/vec_avx512.inc / vec_avx2.inc (included before this file inside an anonymous namespace
// of distributions_avx512.cpp / distributions_avx2.cpp). A row of K logits is nv = ceil(K / kW)
// vectors; availability is a lane mask built from the uint8 mask row (and the row's tail), so
// unavailable lanes are never branched on: they are loaded as 0, excluded from the max and the
// sum by selects, and written as exactly 0 (probabilities) or kMaskedLogit (log-probabilities).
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

// log-sum-exp of the available entries of z (K); e (K) receives exp(z - max) (0 where
// unavailable or beyond K is not written). Returns -inf when nothing is available.
inline float row_lse(float* e, const float* z, const uint8_t* mrow, const Row& r) {
  V vmx = vset1(-INFINITY);
  for (int v = 0; v < r.nv; ++v) {
    const Mask a = avail_lanes(mrow, r, v);
    vmx = vmax(vmx, vselect(a, vload_m(z + v * kW, a), vset1(-INFINITY)));
  }
  const float m = vhmax(vmx);
  if (m == -INFINITY) return m;
  const V vm = vset1(m);
  V vs = vzero();
  for (int v = 0; v < r.nv; ++v) {
    const Mask a = avail_lanes(mrow, r, v);
    const V x = vkeep(vexp(vsub(vload_m(z + v * kW, a), vm)), a);
    vstore_m(e + v * kW, x, mask_n(lanes(r, v)));
    vs = vadd(vs, x);
  }
  return m + logf(vhsum(vs));
}

void softmax_forward_impl(float* p, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float lse = row_lse(p + o, z + o, mrow, r);
    // p = exp(z - lse) on available lanes, 0 elsewhere (e holds exp(z - max) already)
    const V vl = vset1(lse);
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = lse == -INFINITY ? mask_n(0) : avail_lanes(mrow, r, v);
      vstore_m(p + o + v * kW, vkeep(vexp(vsub(vload_m(z + o + v * kW, a), vl)), a), mask_n(lanes(r, v)));
    }
  }
}

void softmax_backward_impl(float* dz, const float* dp, const float* p, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    V vd = vzero();
    for (int v = 0; v < r.nv; ++v) {
      const Mask t = mask_n(lanes(r, v));
      vd = vfma(vload_m(p + o + v * kW, t), vload_m(dp + o + v * kW, t), vd);
    }
    const V dot = vset1(vhsum(vd));
    for (int v = 0; v < r.nv; ++v) {
      const Mask t = mask_n(lanes(r, v));
      const V pv = vload_m(p + o + v * kW, t);
      vstore_m(dz + o + v * kW, vfma(pv, vsub(vload_m(dp + o + v * kW, t), dot), vload_m(dz + o + v * kW, t)), t);
    }
  }
}

void log_softmax_forward_impl(float* logp, const float* z, const uint8_t* mask, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float lse = row_lse(logp + o, z + o, mrow, r);  // (logp as scratch for exp)
    const V vl = vset1(lse), masked = vset1(kMaskedLogit);
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = avail_lanes(mrow, r, v);
      vstore_m(logp + o + v * kW, vselect(a, vsub(vload_m(z + o + v * kW, a), vl), masked), mask_n(lanes(r, v)));
    }
  }
}

void log_softmax_backward_impl(float* dz, const float* dlogp, const float* logp, const uint8_t* mask, int32_t K,
                               int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    V vs = vzero();
    for (int v = 0; v < r.nv; ++v) vs = vadd(vs, vload_m(dlogp + o + v * kW, avail_lanes(mrow, r, v)));
    const V sum = vset1(vhsum(vs));
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = avail_lanes(mrow, r, v);
      const V g = vfnma(vexp(vload_m(logp + o + v * kW, a)), sum, vload_m(dlogp + o + v * kW, a));
      vstore_m(dz + o + v * kW, vadd(vload_m(dz + o + v * kW, a), g), a);
    }
  }
}

void categorical_forward_impl(float* logp_a, float* entropy, float* probs, const float* z, const uint8_t* mask,
                              const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const float lse = row_lse(probs + o, z + o, mrow, r);
    // p = exp(z - lse), H = -Σ p (z - lse) over available lanes (none: p = 0, H = 0)
    const V vl = vset1(lse);
    V vh = vzero();
    for (int v = 0; v < r.nv; ++v) {
      const Mask a = lse == -INFINITY ? mask_n(0) : avail_lanes(mrow, r, v);
      const V lp = vsub(vload_m(z + o + v * kW, a), vl);
      const V p = vkeep(vexp(lp), a);
      vh = vfma(p, vkeep(lp, a), vh);
      vstore_m(probs + o + v * kW, p, mask_n(lanes(r, v)));
    }
    if (entropy) entropy[i] = -vhsum(vh);
    if (logp_a) {
      const int32_t act = actions[i];
      logp_a[i] = (!mrow || mrow[act]) && lse != -INFINITY ? z[o + act] - lse : kMaskedLogit;
    }
  }
}

void categorical_backward_impl(float* dz, const float* dlogp_a, const float* dentropy, const float* probs,
                               const float* entropy, const int32_t* actions, int32_t K, int32_t r0, int32_t r1) {
  const Row r = row_of(K);
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const float ga = dlogp_a ? dlogp_a[i] : 0.f;
    const float gh = dentropy ? dentropy[i] : 0.f;
    // dz += -ga·p - gh·p·(log p + H) where p > 0; the onehot part ga is added below
    const V vga = vset1(ga), vgh = vset1(gh), vH = vset1(entropy ? entropy[i] : 0.f);
    for (int v = 0; v < r.nv; ++v) {
      const Mask t = mask_n(lanes(r, v));
      const V p = vload_m(probs + o + v * kW, t);
      const Mask pos = vgt(p, vzero());
      const V lg = vlog(vselect(pos, p, vset1(1.f)));
      const V g = vmul(p, vfma(vgh, vadd(lg, vH), vga));  // p·(ga + gh·(log p + H))
      vstore_m(dz + o + v * kW, vsub(vload_m(dz + o + v * kW, t), vkeep(g, pos)), t);
    }
    if (actions && probs[o + actions[i]] > 0.f) dz[o + actions[i]] += ga;
  }
}
