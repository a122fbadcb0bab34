// The softmax family and categorical run together over one batch, for the kernels tests: the
// public (dispatched) kernels, the float references, or another instantiation of the same
// templates (tests/lanes16), each given as a table of functions with the public signatures.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "kernels/distributions.h"
#include "kernels/ref/distributions_ref.h"
#include "kernel_test_util.h"

namespace matgat::test {

struct DistKernels {
  void (*softmax_forward)(float*, const float*, const uint8_t*, int32_t, int32_t, int32_t, int32_t);
  void (*softmax_backward)(float*, const float*, const float*, int32_t, int32_t, int32_t, int32_t);
  void (*log_softmax_forward)(float*, const float*, const uint8_t*, int32_t, int32_t, int32_t, int32_t);
  void (*log_softmax_backward)(float*, const float*, const float*, const uint8_t*, int32_t, int32_t, int32_t,
                               int32_t);
  void (*categorical_forward)(float*, float*, float*, const float*, const uint8_t*, const int32_t*, int32_t, int32_t,
                              int32_t, int32_t);
  void (*categorical_backward)(float*, const float*, const float*, const float*, const float*, const uint8_t*,
                               const float*, const int32_t*, int32_t, int32_t, int32_t, int32_t, Dx);
};
inline DistKernels public_dists() {
  return {softmax_forward,     softmax_backward,    log_softmax_forward,
          log_softmax_backward, categorical_forward, categorical_backward};
}
inline DistKernels reference_dists() {
  return {ref::softmax_forward<float>,      ref::softmax_backward<float>,     ref::log_softmax_forward<float>,
          ref::log_softmax_backward<float>, ref::categorical_forward<float>, ref::categorical_backward<float>};
}

// rows of random availability, each with >= 1 available entry; row 0 all available, row 1 only
// the last entry
inline std::vector<uint8_t> random_mask(int rows, int k, uint32_t seed) {
  auto u = random_vec<double>(size_t(rows) * k, seed, 0, 1);
  std::vector<uint8_t> m(u.size());
  for (size_t x = 0; x < u.size(); ++x) m[x] = u[x] < 0.6 ? 1 : 0;
  for (int i = 0; i < rows; ++i) m[size_t(i) * k + size_t(i * 7) % k] = 1;
  for (int c = 0; c < k; ++c) m[c] = 1, m[size_t(k) + c] = c == k - 1;
  return m;
}

// every output of the softmax family and categorical
struct DistOut {
  std::vector<float> p, dzp, lp, dzl, la, ent, lse, dzc, dzs;  // dzs: categorical dz by Dx::Set
};
// rows [r0, r1) of a (rows, k) batch; outputs start at non-zero values (backwards accumulate)
inline DistOut run_dists(const DistKernels& f, const std::vector<float>& z, const std::vector<uint8_t>* mask,
                         const std::vector<int32_t>& act, const std::vector<float>& g, int rows, int k, int r0,
                         int r1) {
  const size_t n = size_t(rows) * k;
  DistOut o{std::vector<float>(n, 3.f),  std::vector<float>(n, 0.5f),   std::vector<float>(n, 3.f),
            std::vector<float>(n, 0.5f), std::vector<float>(rows, 3.f), std::vector<float>(rows, 3.f),
            std::vector<float>(rows, 3.f), std::vector<float>(n, 0.5f), std::vector<float>(n, 0.5f)};
  const uint8_t* m = mask ? mask->data() : nullptr;
  const float* gk = g.data();             // (rows, k) upstream gradients
  const float* gr = g.data() + n;         // (rows) dlogp_a
  const float* gh = g.data() + n + rows;  // (rows) dentropy
  f.softmax_forward(o.p.data(), z.data(), m, rows, k, r0, r1);
  f.softmax_backward(o.dzp.data(), gk, o.p.data(), rows, k, r0, r1);
  f.log_softmax_forward(o.lp.data(), z.data(), m, rows, k, r0, r1);
  f.log_softmax_backward(o.dzl.data(), gk, o.lp.data(), m, rows, k, r0, r1);
  f.categorical_forward(o.la.data(), o.ent.data(), o.lse.data(), z.data(), m, act.data(), rows, k, r0, r1);
  f.categorical_backward(o.dzc.data(), gr, gh, z.data(), o.lse.data(), m, o.ent.data(), act.data(), rows, k, r0, r1,
                         Dx::Add);
  f.categorical_backward(o.dzs.data(), gr, gh, z.data(), o.lse.data(), m, o.ent.data(), act.data(), rows, k, r0, r1,
                         Dx::Set);
  return o;
}

inline void expect_dists_close(const DistOut& a, const DistOut& b, const std::string& tag) {
  expect_close(a.p, b.p, 1e-5, tag + " softmax p");
  expect_close(a.dzp, b.dzp, 1e-5, tag + " softmax dz");
  expect_close(a.lp, b.lp, 1e-5, tag + " log_softmax");
  expect_close(a.dzl, b.dzl, 1e-5, tag + " log_softmax dz");
  expect_close(a.la, b.la, 1e-5, tag + " logp_a");
  expect_close(a.ent, b.ent, 1e-5, tag + " entropy");
  expect_close(a.lse, b.lse, 1e-5, tag + " lse");
  expect_close(a.dzc, b.dzc, 1e-5, tag + " categorical dz");
  expect_close(a.dzs, b.dzs, 1e-5, tag + " categorical dz (Set)");
}

}  // namespace matgat::test
