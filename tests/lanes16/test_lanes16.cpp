// The shared SIMD kernel templates at the AVX-512 width on any CPU: dense_simd_impl.inc
// (layernorm, GELU) and distributions_simd_impl.inc (softmax family, categorical) instantiated
// over the plain 16-lane vocabulary of vec_lanes16.inc and checked against the references, at
// row widths around every multiple of 16 and over row sub-ranges. Where the CPU has AVX-512 the
// kernels tests run the real instantiation as well; these keep its template logic tested where
// it does not.
#include <gtest/gtest.h>
#include <immintrin.h>
#include <math.h>

#include <cfloat>
#include <cmath>
#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include "kernels/dense.h"
#include "kernels/distributions.h"
#include "kernels/ref/dense_ref.h"
#include "kernels/ref/distributions_ref.h"
#include "tests/kernels/dist_test_util.h"
#include "tests/kernels/kernel_test_util.h"

namespace matgat::lanes16_dense {
namespace {
constexpr float kEps = kLayerNormEps;
#include "tests/lanes16/vec_lanes16.inc"
inline V vsqrt(V a) { return vmap([&](int k) { return std::sqrt(a.l[k]); }); }
#include "kernels/dense_simd_impl.inc"
}  // namespace
void layernorm_forward(float* y, float* mean, float* rstd, const float* x, const float* g, const float* b, int32_t C,
                       int32_t r0, int32_t r1) {
  layernorm_forward_impl(y, mean, rstd, x, g, b, C, r0, r1);
}
void layernorm_backward(float* dx, float* dg, float* db, const float* dy, const float* x, const float* mean,
                        const float* rstd, const float* g, int32_t C, int32_t r0, int32_t r1, bool set_dx = false) {
  layernorm_backward_impl(dx, dg, db, dy, x, mean, rstd, g, C, r0, r1, set_dx);
}
void gelu_forward(float* y, const float* x, int64_t i0, int64_t i1) { gelu_forward_impl(y, x, i0, i1); }
void gelu_backward(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1) {
  gelu_backward_impl(dx, dy, x, i0, i1);
}
void gelu_forward_train(float* y, float* s, int64_t i0, int64_t i1) { gelu_forward_train_impl(y, s, i0, i1); }
void gelu_backward_slope(float* dx, const float* dy, const float* s, int64_t i0, int64_t i1, bool set_dx = false) {
  gelu_backward_slope_impl(dx, dy, s, i0, i1, set_dx);
}
}  // namespace matgat::lanes16_dense

namespace matgat::lanes16_dist {
namespace {
#include "tests/lanes16/vec_lanes16.inc"
inline V vexp_dist(V x) { return vexp(x); }  // the exp of the template's kernels
inline V vexp_dist(V x, Mask keep) { return vkeep(vexp_dist(x), keep); }  // 0 outside keep
inline V vexp_dist_in(V x, Mask keep) { return vexp_dist(x, keep); }     // keep lanes hold x > -87
#include "kernels/distributions_simd_impl.inc"
}  // namespace
// the public signatures (M unused), for the tests' kernel tables
void softmax_forward(float* p, const float* z, const uint8_t* m, int32_t, int32_t K, int32_t r0, int32_t r1) {
  softmax_forward_impl(p, z, m, K, r0, r1);
}
void softmax_backward(float* dz, const float* dp, const float* p, int32_t, int32_t K, int32_t r0, int32_t r1) {
  softmax_backward_impl(dz, dp, p, K, r0, r1);
}
void log_softmax_forward(float* lp, const float* z, const uint8_t* m, int32_t, int32_t K, int32_t r0, int32_t r1) {
  log_softmax_forward_impl(lp, z, m, K, r0, r1);
}
void log_softmax_backward(float* dz, const float* g, const float* lp, const uint8_t* m, int32_t, int32_t K, int32_t r0,
                          int32_t r1) {
  log_softmax_backward_impl(dz, g, lp, m, K, r0, r1);
}
void categorical_forward(float* la, float* ent, float* lse, const float* z, const uint8_t* m, const int32_t* a,
                         int32_t, int32_t K, int32_t r0, int32_t r1) {
  categorical_forward_impl(la, ent, lse, z, m, a, K, r0, r1);
}
void categorical_backward(float* dz, const float* ga, const float* gh, const float* z, const float* lse,
                          const uint8_t* m, const float* ent, const int32_t* a, int32_t, int32_t K, int32_t r0,
                          int32_t r1, Dx dx_mode) {
  categorical_backward_impl(dz, ga, gh, z, lse, m, ent, a, K, r0, r1, dx_mode);
}
}  // namespace matgat::lanes16_dist

namespace matgat::test {
namespace {

// widths around the multiples of 16 (whole / masked last vectors, the register paths of 1..8
// vectors and the streaming ones beyond), the model width and the 27m_vs_30m obs width (not C = 1:
// x̂ = 0 there, and all that is left to compare is the float reference's rounding)
const std::vector<int> kLnWidths = {2, 5, 15, 16, 17, 31, 32, 33, 48, 63, 64, 65, 80, 127, 128, 129, 200, 1288};

// row ranges of M rows: all, from row 1, and a middle piece (groups of 4 cut anywhere)
std::vector<std::pair<int, int>> row_ranges(int M) { return {{0, M}, {1, M}, {M / 3, M - M / 4}}; }

struct LnOut {
  std::vector<float> y, mean, rstd, dx, dg, db;
};

LnOut run_ln(const std::vector<float>& x, const std::vector<float>& g, const std::vector<float>& b,
             const std::vector<float>& dy, int M, int C, int r0, int r1, bool with_dx, bool with_params, bool reference) {
  LnOut o{std::vector<float>(size_t(M) * C, 9.f), std::vector<float>(M, 7.f), std::vector<float>(M, 7.f),
          std::vector<float>(size_t(M) * C, 0.5f), std::vector<float>(C, 0.25f), std::vector<float>(C, -1.f)};
  float* dx = with_dx ? o.dx.data() : nullptr;
  float* dg = with_params ? o.dg.data() : nullptr;
  float* db = with_params ? o.db.data() : nullptr;
  if (reference) {
    ref::layernorm_forward(o.y.data(), o.mean.data(), o.rstd.data(), x.data(), g.data(), b.data(), M, C, r0, r1,
                           kLayerNormEps);
    ref::layernorm_backward(dx, dg, db, dy.data(), x.data(), o.mean.data(), o.rstd.data(), g.data(), M, C, r0, r1);
  } else {
    lanes16_dense::layernorm_forward(o.y.data(), o.mean.data(), o.rstd.data(), x.data(), g.data(), b.data(), C, r0,
                                     r1);
    lanes16_dense::layernorm_backward(dx, dg, db, dy.data(), x.data(), o.mean.data(), o.rstd.data(), g.data(), C, r0,
                                      r1);
  }
  return o;
}

TEST(Lanes16, LayerNormMatchesReference) {
  for (int C : kLnWidths)
    for (int M : {1, 4, 9, 13}) {
      const auto x = random_vec<float>(size_t(M) * C, 71, -3, 5), g = random_vec<float>(C, 72, 0.5, 1.5);
      const auto b = random_vec<float>(C, 73), dy = random_vec<float>(size_t(M) * C, 74);
      for (auto [r0, r1] : row_ranges(M))
        for (int w = 0; w < 3; ++w) {
          const bool with_dx = w != 1, with_params = w != 2;
          const std::string tag = "C=" + std::to_string(C) + " M=" + std::to_string(M) + " rows [" +
                                  std::to_string(r0) + "," + std::to_string(r1) + ") w=" + std::to_string(w);
          const LnOut want = run_ln(x, g, b, dy, M, C, r0, r1, with_dx, with_params, true);
          const LnOut got = run_ln(x, g, b, dy, M, C, r0, r1, with_dx, with_params, false);
          expect_close(got.y, want.y, 1e-5, tag + " y");
          expect_close(got.mean, want.mean, 1e-5, tag + " mean");
          expect_close(got.rstd, want.rstd, 1e-5, tag + " rstd");
          expect_close(got.dx, want.dx, 1e-5, tag + " dx");
          expect_close(got.dg, want.dg, 1e-5, tag + " dgamma");
          expect_close(got.db, want.db, 1e-5, tag + " dbeta");
          // rows outside [r0, r1) untouched
          for (int i = 0; i < M; ++i)
            if (i < r0 || i >= r1) {
              ASSERT_EQ(got.mean[i], 7.f) << tag;
              for (int c = 0; c < C; ++c) ASSERT_EQ(got.y[size_t(i) * C + c], 9.f) << tag;
              for (int c = 0; c < C; ++c) ASSERT_EQ(got.dx[size_t(i) * C + c], 0.5f) << tag;
            }
        }
    }
}

// The row split does not change a bit: groups of four rows compute each row as one row alone.
TEST(Lanes16, LayerNormRowSplitIsBitIdentical) {
  const int M = 23;
  for (int C : {16, 64, 65, 1288}) {
    const auto x = random_vec<float>(size_t(M) * C, 75, -3, 5), g = random_vec<float>(C, 76, 0.5, 1.5);
    const auto b = random_vec<float>(C, 77), dy = random_vec<float>(size_t(M) * C, 78);
    const LnOut one = run_ln(x, g, b, dy, M, C, 0, M, true, false, false);
    LnOut two = one;
    for (auto [r0, r1] : {std::pair{0, 10}, std::pair{10, M}}) {
      const LnOut part = run_ln(x, g, b, dy, M, C, r0, r1, true, false, false);
      for (int i = r0; i < r1; ++i) {
        two.mean[i] = part.mean[i], two.rstd[i] = part.rstd[i];
        for (int c = 0; c < C; ++c) {
          const size_t k = size_t(i) * C + c;
          two.y[k] = part.y[k], two.dx[k] = part.dx[k];
        }
      }
    }
    expect_bitwise(two.y, one.y, "C=" + std::to_string(C) + " y");
    expect_bitwise(two.mean, one.mean, "mean");
    expect_bitwise(two.rstd, one.rstd, "rstd");
    expect_bitwise(two.dx, one.dx, "C=" + std::to_string(C) + " dx");
  }
}

TEST(Lanes16, GeluMatchesReference) {
  for (int n : {1, 15, 16, 17, 31, 33, 64, 65, 1005}) {
    const int off = 3;  // an unaligned start
    const auto x = random_vec<float>(n + off, 79, -6, 6), dy = random_vec<float>(n + off, 80);
    std::vector<float> y(n + off, 9.f), yr(y), dx(n + off, 0.25f), dxr(dx);
    lanes16_dense::gelu_forward(y.data(), x.data(), off, off + n);
    lanes16_dense::gelu_backward(dx.data(), dy.data(), x.data(), off, off + n);
    ref::gelu_forward(yr.data(), x.data(), off, off + n);
    ref::gelu_backward(dxr.data(), dy.data(), x.data(), off, off + n);
    // the tolerances of the kernels tests (erf approximations: absolute errors)
    for (int i = 0; i < n + off; ++i) {
      ASSERT_NEAR(y[i], yr[i], 2e-6 * std::max(1.f, std::abs(x[i]))) << "n=" << n << " " << i;
      ASSERT_NEAR(dx[i], dxr[i], 4e-6) << "n=" << n << " " << i;
    }
  }
}

// set_dx writes what the accumulating form writes onto a zeroed dx, bitwise, and nothing outside
// the rows / elements of the range
TEST(Lanes16, SetDxIsAddOntoZero) {
  for (int C : kLnWidths) {
    const int M = 9, r0 = 1, r1 = 8;
    const auto x = random_vec<float>(size_t(M) * C, 91, -3, 5), g = random_vec<float>(C, 92, 0.5, 1.5);
    const auto b = random_vec<float>(C, 93), dy = random_vec<float>(size_t(M) * C, 94);
    std::vector<float> y(size_t(M) * C), mean(M), rstd(M), dg(C), db(C);
    lanes16_dense::layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), C, 0, M);
    std::vector<float> add(size_t(M) * C, 0.5f), set(add);
    std::fill(add.begin() + r0 * C, add.begin() + r1 * C, 0.f);
    lanes16_dense::layernorm_backward(add.data(), dg.data(), db.data(), dy.data(), x.data(), mean.data(), rstd.data(),
                                      g.data(), C, r0, r1);
    lanes16_dense::layernorm_backward(set.data(), dg.data(), db.data(), dy.data(), x.data(), mean.data(), rstd.data(),
                                      g.data(), C, r0, r1, true);
    for (size_t i = 0; i < add.size(); ++i) ASSERT_EQ(add[i], set[i]) << "layernorm C=" << C << " [" << i << "]";
  }
  for (int n : {1, 15, 16, 17, 33, 1005}) {
    const int off = 3, len = off + n + 2;
    const auto dy = random_vec<float>(len, 95), s = random_vec<float>(len, 96);
    std::vector<float> add(len, 0.5f), set(add);
    std::fill(add.begin() + off, add.begin() + off + n, 0.f);
    lanes16_dense::gelu_backward_slope(add.data(), dy.data(), s.data(), off, off + n);
    lanes16_dense::gelu_backward_slope(set.data(), dy.data(), s.data(), off, off + n, true);
    for (int i = 0; i < len; ++i) ASSERT_EQ(add[i], set[i]) << "gelu n=" << n << " [" << i << "]";
  }
}

TEST(Lanes16, GeluTrainingPairMatchesReference) {
  for (int n : {1, 15, 16, 17, 31, 33, 64, 65, 1005}) {
    const int off = 3, len = off + n + 2;  // unaligned start; two untouched elements after the range
    const auto x = random_vec<float>(len, 81, -6, 6), dy = random_vec<float>(len, 82);
    std::vector<float> y(len, 9.f), yr(y), s(x), sr(x), dx(len, 0.25f), dxr(dx);
    lanes16_dense::gelu_forward_train(y.data(), s.data(), off, off + n);
    lanes16_dense::gelu_backward_slope(dx.data(), dy.data(), s.data(), off, off + n);
    ref::gelu_forward_train(yr.data(), sr.data(), off, off + n);
    ref::gelu_backward_slope(dxr.data(), dy.data(), sr.data(), off, off + n);
    for (int i = 0; i < len; ++i) {
      ASSERT_NEAR(y[i], yr[i], 2e-6 * std::max(1.f, std::abs(x[i]))) << "n=" << n << " " << i;
      ASSERT_NEAR(s[i], sr[i], 4e-6) << "n=" << n << " " << i;
      ASSERT_NEAR(dx[i], dxr[i], 4e-6) << "n=" << n << " " << i;
      if (i < off || i >= off + n) {
        ASSERT_EQ(s[i], x[i]) << "n=" << n << " " << i << " outside the range";
      }
    }
  }
}

DistKernels lanes16_dists() {
  return {lanes16_dist::softmax_forward,     lanes16_dist::softmax_backward,    lanes16_dist::log_softmax_forward,
          lanes16_dist::log_softmax_backward, lanes16_dist::categorical_forward, lanes16_dist::categorical_backward};
}

// K: 1, 3, around 16, MAT's 9 / 18 / 36 SMAC action counts, the group limit (5 vectors = 80) and past it
TEST(Lanes16, DistributionsMatchReference) {
  const int rows = 29;
  for (int k : {1, 3, 9, 15, 16, 17, 18, 36, 47, 64, 79, 80, 81, 100, 129})
    for (bool masked : {true, false})
      for (auto [r0, r1] : row_ranges(rows)) {
        const auto z = random_vec<float>(size_t(rows) * k, 81, -4, 4);
        const auto g = random_vec<float>(size_t(rows) * (k + 2), 82);
        const auto mask = random_mask(rows, k, 83);
        std::vector<int32_t> act(rows);
        for (int i = 0; i < rows; ++i) {
          act[i] = (i * 5) % k;
          while (masked && !mask[size_t(i) * k + act[i]]) act[i] = (act[i] + 1) % k;
        }
        const std::vector<uint8_t>* m = masked ? &mask : nullptr;
        const DistOut want = run_dists(reference_dists(), z, m, act, g, rows, k, r0, r1);
        const DistOut got = run_dists(lanes16_dists(), z, m, act, g, rows, k, r0, r1);
        const std::string tag = "K=" + std::to_string(k) + (masked ? " masked" : "") + " rows [" +
                                std::to_string(r0) + "," + std::to_string(r1) + ")";
        expect_dists_close(got, want, tag);
        // masked entries: probability exactly 0, log-probability kMaskedLogit, gradients untouched (Set: 0)
        for (size_t x = 0; masked && x < mask.size(); ++x)
          if (!mask[x] && int(x / k) >= r0 && int(x / k) < r1) {
            ASSERT_EQ(got.p[x], 0.f) << tag;
            ASSERT_EQ(got.dzs[x], 0.f) << tag;
            ASSERT_EQ(got.lp[x], kMaskedLogit) << tag;
            ASSERT_EQ(got.dzl[x], 0.5f) << tag;
            ASSERT_EQ(got.dzc[x], 0.5f) << tag;
          }
      }
}

// A row with nothing available: probabilities 0, log-probabilities kMaskedLogit, no NaN.
TEST(Lanes16, SoftmaxOfAnEmptyRowIsZero) {
  for (int k : {9, 16, 36, 100}) {
    const int rows = 6;
    const auto z = random_vec<float>(size_t(rows) * k, 84, -4, 4);
    std::vector<uint8_t> mask(size_t(rows) * k, 1);
    for (int c = 0; c < k; ++c) mask[size_t(2) * k + c] = 0;
    std::vector<float> p(z.size(), 3.f), lp(z.size(), 3.f);
    lanes16_dist::softmax_forward(p.data(), z.data(), mask.data(), rows, k, 0, rows);
    lanes16_dist::log_softmax_forward(lp.data(), z.data(), mask.data(), rows, k, 0, rows);
    for (int c = 0; c < k; ++c) {
      ASSERT_EQ(p[size_t(2) * k + c], 0.f) << "K=" << k;
      ASSERT_EQ(lp[size_t(2) * k + c], kMaskedLogit) << "K=" << k;
    }
    for (float v : p) ASSERT_TRUE(std::isfinite(v)) << "K=" << k;
  }
}

}  // namespace
}  // namespace matgat::test
