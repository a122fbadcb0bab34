// Softmax / log-softmax / categorical / Gaussian: finite differences on the double reference,
// mask semantics, known values.
#include "kernels/distributions.h"

#include <bit>
#include <cfloat>
#include <cmath>
#include <utility>

#include "core/cpu.h"
#include "core/thread_pool.h"
#include "kernels/distributions_simd.h"
#include "kernels/ref/distributions_ref.h"
#include "dist_test_util.h"
#include "kernel_test_util.h"

namespace matgat::test {
namespace {

constexpr int M = 4, K = 6;
// row 0 all available, row 1 one masked, row 2 only one available, row 3 half
const std::vector<uint8_t> kMask = {1, 1, 1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0, 1, 0, 0, 1, 0, 1, 0, 1, 1};

TEST(Softmax, FiniteDifferenceMasked) {
  auto z = random_vec<double>(M * K, 41, -3, 3);
  const auto w = random_vec<double>(M * K, 42);
  auto loss = [&] {
    std::vector<double> p(M * K);
    ref::softmax_forward(p.data(), z.data(), kMask.data(), M, K, 0, M);
    return weighted_sum(p, w);
  };
  std::vector<double> p(M * K), dz(M * K);
  ref::softmax_forward(p.data(), z.data(), kMask.data(), M, K, 0, M);
  ref::softmax_backward(dz.data(), w.data(), p.data(), M, K, 0, M);
  fd_check(z, dz, loss, "dz");
  for (int k = 0; k < M * K; ++k)
    if (!kMask[k]) {
      EXPECT_EQ(p[k], 0.0);
    }
}

TEST(LogSoftmax, FiniteDifferenceMasked) {
  auto z = random_vec<double>(M * K, 43, -3, 3);
  auto w = random_vec<double>(M * K, 44);
  for (int k = 0; k < M * K; ++k)
    if (!kMask[k]) w[k] = 0;  // masked outputs are constants
  auto loss = [&] {
    std::vector<double> lp(M * K);
    ref::log_softmax_forward(lp.data(), z.data(), kMask.data(), M, K, 0, M);
    return weighted_sum(lp, w);
  };
  std::vector<double> lp(M * K), dz(M * K);
  ref::log_softmax_forward(lp.data(), z.data(), kMask.data(), M, K, 0, M);
  ref::log_softmax_backward(dz.data(), w.data(), lp.data(), kMask.data(), M, K, 0, M);
  fd_check(z, dz, loss, "dz");
  std::vector<float> zf = to<float>(z), lpf(M * K);
  log_softmax_forward(lpf.data(), zf.data(), kMask.data(), M, K, 0, M);
  for (int k = 0; k < M * K; ++k) {
    if (!kMask[k]) {
      EXPECT_EQ(lpf[k], kMaskedLogit);
    } else {
      EXPECT_NEAR(lpf[k], lp[k], 1e-5);
    }
  }
}

TEST(Categorical, FiniteDifferenceLogProbAndEntropy) {
  auto z = random_vec<double>(M * K, 45, -3, 3);
  const std::vector<int32_t> act = {2, 3, 3, 4};  // all available
  const std::vector<double> wa = {0.7, -1.3, 0.4, 2.0}, wh = {-0.5, 1.1, 0.9, -0.8};
  auto loss = [&] {
    std::vector<double> la(M), ent(M), lse(M);
    ref::categorical_forward(la.data(), ent.data(), lse.data(), z.data(), kMask.data(), act.data(), M, K, 0, M);
    return weighted_sum(la, wa) + weighted_sum(ent, wh);
  };
  std::vector<double> la(M), ent(M), lse(M), dz(M * K);
  ref::categorical_forward(la.data(), ent.data(), lse.data(), z.data(), kMask.data(), act.data(), M, K, 0, M);
  ref::categorical_backward(dz.data(), wa.data(), wh.data(), z.data(), lse.data(), kMask.data(), ent.data(), act.data(),
                            M, K, 0, M);
  fd_check(z, dz, loss, "dz");
  EXPECT_NEAR(ent[2], 0.0, 1e-12);  // one available action: no entropy
  for (int k = 0; k < M * K; ++k)
    if (!kMask[k]) {
      EXPECT_EQ(dz[k], 0.0);
    }
  // lse is log Σ exp over the available logits
  for (int i = 0; i < M; ++i) {
    double s = 0;
    for (int k = 0; k < K; ++k)
      if (kMask[i * K + k]) s += std::exp(z[i * K + k]);
    EXPECT_NEAR(lse[i], std::log(s), 1e-12) << "row " << i;
  }
}

TEST(Categorical, UniformEntropyIsLogK) {
  const std::vector<float> z(K, 0.3f);
  const int32_t a = 1;
  for (SimdLevel level : simd_levels()) {
    set_simd_override(level);
    float la, ent, lse;
    categorical_forward(&la, &ent, &lse, z.data(), nullptr, &a, 1, K, 0, 1);
    clear_simd_override();
    EXPECT_NEAR(ent, std::log(float(K)), 1e-6) << simd_name(level);
    EXPECT_NEAR(la, -std::log(float(K)), 1e-6) << simd_name(level);
    EXPECT_NEAR(lse, 0.3f + std::log(float(K)), 1e-6) << simd_name(level);
  }
}

// a row with nothing available: lse -inf, entropy 0, logp_a kMaskedLogit, no gradient (Add leaves
// dz, Set writes 0), its neighbours as the reference's
TEST(Categorical, RowWithNothingAvailable) {
  for (int k : {9, 36, 100, 130})  // 130: past the column form (kColsMaxK), row by row
    for (SimdLevel level : simd_levels()) {
      const int rows = 7;
      const auto z = random_vec<float>(size_t(rows) * k, 71, -4, 4);
      const auto g = random_vec<float>(size_t(rows) * 2, 72);
      auto mask = random_mask(rows, k, 73);
      for (int c = 0; c < k; ++c) mask[size_t(3) * k + c] = 0;
      std::vector<int32_t> act(rows);
      for (int i = 0; i < rows; ++i)
        for (act[i] = i % k; i != 3 && !mask[size_t(i) * k + act[i]];) act[i] = (act[i] + 1) % k;
      const std::string tag = std::string(simd_name(level)) + " K=" + std::to_string(k);
      std::vector<float> la(rows), ent(rows), lse(rows), dz(size_t(rows) * k, 0.5f), dzs(dz), la_r(la), ent_r(ent),
          lse_r(lse), dz_r(dz);
      set_simd_override(level);
      categorical_forward(la.data(), ent.data(), lse.data(), z.data(), mask.data(), act.data(), rows, k, 0, rows);
      categorical_backward(dz.data(), g.data(), g.data() + rows, z.data(), lse.data(), mask.data(), ent.data(),
                           act.data(), rows, k, 0, rows);
      categorical_backward(dzs.data(), g.data(), g.data() + rows, z.data(), lse.data(), mask.data(), ent.data(),
                           act.data(), rows, k, 0, rows, Dx::Set);
      clear_simd_override();
      ref::categorical_forward(la_r.data(), ent_r.data(), lse_r.data(), z.data(), mask.data(), act.data(), rows, k, 0,
                               rows);
      ref::categorical_backward(dz_r.data(), g.data(), g.data() + rows, z.data(), lse_r.data(), mask.data(),
                                ent_r.data(), act.data(), rows, k, 0, rows);
      EXPECT_EQ(lse[3], -INFINITY) << tag;
      EXPECT_EQ(ent[3], 0.f) << tag;
      EXPECT_EQ(la[3], kMaskedLogit) << tag;
      for (int c = 0; c < k; ++c) {
        ASSERT_EQ(dz[size_t(3) * k + c], 0.5f) << tag;
        ASSERT_EQ(dzs[size_t(3) * k + c], 0.f) << tag;
      }
      expect_close(la, la_r, 1e-5, tag + " logp_a");
      expect_close(ent, ent_r, 1e-5, tag + " entropy");
      expect_close(dz, dz_r, 1e-5, tag + " dz");
    }
}

// Dx::Set gives the bits of Dx::Add onto a zeroed dz, at every level, row ranges off the group grid
// log-softmax rows with nothing available (one in a whole 16-row block, one in the tail block)
// are kMaskedLogit throughout, and the other rows match the reference
TEST(LogSoftmax, RowWithNothingAvailable) {
  for (int k : {9, 36, 100, 130})
    for (SimdLevel level : simd_levels()) {
      const int rows = 21;
      const auto z = random_vec<float>(size_t(rows) * k, 74, -4, 4);
      auto mask = random_mask(rows, k, 75);
      for (int dead : {3, 18})
        for (int c = 0; c < k; ++c) mask[size_t(dead) * k + c] = 0;
      const std::string tag = std::string(simd_name(level)) + " K=" + std::to_string(k);
      std::vector<float> lp(size_t(rows) * k), lp_r(lp);
      set_simd_override(level);
      log_softmax_forward(lp.data(), z.data(), mask.data(), rows, k, 0, rows);
      clear_simd_override();
      ref::log_softmax_forward(lp_r.data(), z.data(), mask.data(), rows, k, 0, rows);
      for (int dead : {3, 18})
        for (int c = 0; c < k; ++c) ASSERT_EQ(lp[size_t(dead) * k + c], kMaskedLogit) << tag;
      expect_close(lp, lp_r, 1e-5, tag);
    }
}

TEST(Categorical, SetIsAddOntoZero) {
  const int rows = 23;
  for (int k : {9, 36, 7, 100, 130})
    for (SimdLevel level : simd_levels())
      for (auto [r0, r1] : {std::pair{0, 23}, {3, 18}, {5, 6}}) {
        const auto z = random_vec<float>(size_t(rows) * k, 74, -4, 4);
        const auto g = random_vec<float>(size_t(rows) * 2, 75);
        const auto mask = random_mask(rows, k, 76);
        std::vector<int32_t> act(rows);
        for (int i = 0; i < rows; ++i)
          for (act[i] = (i * 2) % k; !mask[size_t(i) * k + act[i]];) act[i] = (act[i] + 1) % k;
        std::vector<float> la(rows), ent(rows), lse(rows), add(size_t(rows) * k, 0.f), set(size_t(rows) * k, 7.f);
        set_simd_override(level);
        categorical_forward(la.data(), ent.data(), lse.data(), z.data(), mask.data(), act.data(), rows, k, 0, rows);
        categorical_backward(add.data(), g.data(), g.data() + rows, z.data(), lse.data(), mask.data(), ent.data(),
                             act.data(), rows, k, r0, r1);
        categorical_backward(set.data(), g.data(), g.data() + rows, z.data(), lse.data(), mask.data(), ent.data(),
                             act.data(), rows, k, r0, r1, Dx::Set);
        clear_simd_override();
        for (size_t x = size_t(r0) * k; x < size_t(r1) * k; ++x)
          ASSERT_EQ(std::bit_cast<uint32_t>(set[x]), std::bit_cast<uint32_t>(add[x]))
              << simd_name(level) << " K=" << k << " x=" << x;
        for (size_t x = 0; x < set.size(); ++x)
          if (x < size_t(r0) * k || x >= size_t(r1) * k) {
            ASSERT_EQ(set[x], 7.f) << "outside the rows";
          }
      }
}

// vexp_lut (the AVX-512 softmax family's and categorical's exp) against double exp over its
// whole clamped range, every lane: relative error within 2.5e-7 (~2 ulp); below the clamp
// (-87, -inf, -FLT_MAX) it gives exp(-87), above it finite, and 0 exactly 1.
TEST(Distributions, LutExpIsAccurate) {
  if (detected_simd() != SimdLevel::Avx512) GTEST_SKIP() << "no AVX-512";
  const int64_t n = 4000000;
  std::vector<float> x(n), y(n);
  for (int64_t k = 0; k < n; ++k) x[k] = -87.f + 175.37f * float(k) / float(n - 1);
  detail::exp_lut_avx512(y.data(), x.data(), n);
  double worst = 0, at = 0;
  for (int64_t k = 0; k < n; ++k) {
    const double err = std::fabs(double(y[k]) / std::exp(double(x[k])) - 1.0);
    if (err > worst) worst = err, at = x[k];
  }
  EXPECT_LT(worst, 2.5e-7) << "at x = " << at;
  const std::vector<float> ends = {0.f, 1.f, -1.f, 88.37f, -87.f, -INFINITY, -FLT_MAX, -1000.f, INFINITY, 10.f, -86.99f};
  std::vector<float> e(ends.size());
  detail::exp_lut_avx512(e.data(), ends.data(), int64_t(ends.size()));
  EXPECT_EQ(e[0], 1.f);
  EXPECT_NEAR(e[1], 2.718281828, 3e-7 * 2.72);
  EXPECT_NEAR(e[2], 0.367879441, 3e-7 * 0.37);
  for (int i : {5, 6, 7}) EXPECT_EQ(e[i], e[4]) << ends[i];
  EXPECT_NEAR(e[4], std::exp(-87.0), 3e-7 * std::exp(-87.0));
  for (float v : e) EXPECT_TRUE(std::isfinite(v) && v >= FLT_MIN) << v;
  // the distributions' form (no upper clamp) is the same function wherever x <= 88.37
  const int64_t h = n / 2;
  std::vector<float> y2(h);
  detail::exp_lut_avx512(y2.data(), x.data(), h, /*upper_clamp=*/false);
  for (int64_t k = 0; k < h; ++k) ASSERT_EQ(y2[k], y[k]) << "x = " << x[k];
}

TEST(Gaussian, FiniteDifferenceMeanAndStd) {
  const int Mg = 3, D = 4;
  const auto a = random_vec<double>(Mg * D, 51);
  auto mu = random_vec<double>(Mg * D, 52);
  auto sd = random_vec<double>(D, 53, 0.1, 0.5);
  const auto wl = random_vec<double>(Mg * D, 54), we = random_vec<double>(Mg * D, 55);
  auto loss = [&] {
    std::vector<double> lp(Mg * D), en(Mg * D);
    ref::gaussian_forward(lp.data(), en.data(), a.data(), mu.data(), sd.data(), Mg, D, 0, Mg);
    return weighted_sum(lp, wl) + weighted_sum(en, we);
  };
  std::vector<double> dmu(Mg * D), dsd(D);
  ref::gaussian_backward(dmu.data(), dsd.data(), wl.data(), we.data(), a.data(), mu.data(), sd.data(), Mg, D, 0, Mg);
  fd_check(mu, dmu, loss, "dmean");
  fd_check(sd, dsd, loss, "dstd", 1e-7, 1e-6);
  // standard normal at 0: log p = -0.5 log(2 pi), entropy = 0.5 + 0.5 log(2 pi)
  const float zero = 0.f, one = 1.f;
  float lp, en;
  gaussian_forward(&lp, &en, &zero, &zero, &one, 1, 1, 0, 1);
  EXPECT_NEAR(lp, -0.9189385f, 1e-6);
  EXPECT_NEAR(en, 1.4189385f, 1e-6);
}

}  // namespace
}  // namespace matgat::test

namespace matgat::test {
namespace {

// the public kernels at the active level, or the float references
DistOut run_dists(const std::vector<float>& z, const std::vector<uint8_t>* mask, const std::vector<int32_t>& act,
                  const std::vector<float>& g, int rows, int k, int r0, int r1, bool reference) {
  return run_dists(reference ? reference_dists() : public_dists(), z, mask, act, g, rows, k, r0, r1);
}

TEST(Distributions, SimdMatchesReferenceWithRemainders) {
  const int rows = 29;
  for (SimdLevel level : simd_levels())
    for (int k : {36, 1, 3, 7, 9, 16, 17, 18, 40, 41, 65, 70, 80, 81, 100, 130})
      for (bool masked : {true, false}) {
        const auto z = random_vec<float>(size_t(rows) * k, 61, -4, 4);
        const auto g = random_vec<float>(size_t(rows) * (k + 2), 62);
        const auto mask = random_mask(rows, k, 63);
        std::vector<int32_t> act(rows);
        for (int i = 0; i < rows; ++i) {
          act[i] = (i * 5) % k;
          while (masked && !mask[size_t(i) * k + act[i]]) act[i] = (act[i] + 1) % k;
        }
        const DistOut want = run_dists(z, masked ? &mask : nullptr, act, g, rows, k, 0, rows, true);
        set_simd_override(level);
        ASSERT_EQ(active_simd(), level);
        const DistOut got = run_dists(z, masked ? &mask : nullptr, act, g, rows, k, 0, rows, false);
        clear_simd_override();
        const std::string tag = std::string(simd_name(level)) + " K=" + std::to_string(k) + (masked ? " masked" : "");
        expect_dists_close(got, want, tag);
        // masked entries: probability exactly 0, log-probability kMaskedLogit, gradient untouched
        if (masked)
          for (size_t x = 0; x < mask.size(); ++x)
            if (!mask[x]) {
              ASSERT_EQ(got.p[x], 0.f) << tag;
              ASSERT_EQ(got.dzs[x], 0.f) << tag;
              ASSERT_EQ(got.lp[x], kMaskedLogit) << tag;
              ASSERT_EQ(got.dzl[x], 0.5f) << tag;
              ASSERT_EQ(got.dzc[x], 0.5f) << tag;
            }
      }
}

// logp_a where the fast path (the action entry read from the block's columns) cannot decide: an
// action that is masked (kMaskedLogit), an available logit of -FLT_MAX (z - lse, not masked), a row
// with nothing available; the other rows of those blocks and of the clean blocks as the reference
TEST(Categorical, LogpOfMaskedActionsAndExtremeLogits) {
  const int rows = 53;  // three 16-row blocks and a tail (AVX-512), six blocks and a tail (AVX2)
  for (int k : {9, 36, 70})
    for (SimdLevel level : simd_levels()) {
      auto z = random_vec<float>(size_t(rows) * k, 91, -4, 4);
      auto mask = random_mask(rows, k, 92);
      std::vector<int32_t> act(rows);
      for (int i = 0; i < rows; ++i)
        for (act[i] = (i * 7) % k; !mask[size_t(i) * k + act[i]];) act[i] = (act[i] + 1) % k;
      mask[size_t(5) * k + act[5]] = 0;          // a masked action (first block)
      z[size_t(20) * k + act[20]] = -FLT_MAX;    // an available logit of -FLT_MAX (second block)
      for (int c = 0; c < k; ++c) mask[size_t(50) * k + c] = 0;  // nothing available (the tail)
      std::vector<float> la(rows), ent(rows), lse(rows), la_r(rows), ent_r(rows), lse_r(rows);
      set_simd_override(level);
      categorical_forward(la.data(), ent.data(), lse.data(), z.data(), mask.data(), act.data(), rows, k, 0, rows);
      clear_simd_override();
      ref::categorical_forward(la_r.data(), ent_r.data(), lse_r.data(), z.data(), mask.data(), act.data(), rows, k, 0,
                               rows);
      const std::string tag = std::string(simd_name(level)) + " K=" + std::to_string(k);
      EXPECT_EQ(la[5], kMaskedLogit) << tag;
      EXPECT_EQ(la[50], kMaskedLogit) << tag;
      EXPECT_LT(la[20], -1e38f) << tag;
      EXPECT_NE(la[20], kMaskedLogit) << tag;
      expect_close(la, la_r, 1e-5, tag + " logp_a");
      EXPECT_EQ(lse[50], -INFINITY) << tag;
      lse[50] = lse_r[50] = 0.f;  // (-inf on both sides: expect_close takes finite values)
      expect_close(lse, lse_r, 1e-5, tag + " lse");
    }
}

// the backward's optional inputs (no mask, no actions, no dlogp_a or no dentropy / entropy) at
// row widths through the flat path (K >= the vector width, a row's last vector shared with the
// next row's first) and the row-wise one (K = 7), on a row range off the vector grid
TEST(Categorical, BackwardWithoutOptionalInputsMatchesReference) {
  const int rows = 23, r0 = 3, r1 = 21;
  for (int k : {7, 9, 16, 17, 36, 70})
    for (int drop = 0; drop < 4; ++drop)
      for (SimdLevel level : simd_levels()) {
        const auto z = random_vec<float>(size_t(rows) * k, 81, -4, 4);
        const auto g = random_vec<float>(size_t(rows) * 2, 82);
        const auto mask_v = random_mask(rows, k, 83);
        const uint8_t* mask = drop == 0 ? nullptr : mask_v.data();
        std::vector<int32_t> act_v(rows);
        for (int i = 0; i < rows; ++i)
          for (act_v[i] = (i * 5) % k; mask && !mask[size_t(i) * k + act_v[i]];) act_v[i] = (act_v[i] + 1) % k;
        const int32_t* act = drop == 1 ? nullptr : act_v.data();
        const float* ga = drop == 2 ? nullptr : g.data();
        const float* gh = drop == 3 ? nullptr : g.data() + rows;
        std::vector<float> la(rows), ent(rows), lse(rows), dz(size_t(rows) * k, 0.5f), dzs(dz), dz_r(dz);
        ref::categorical_forward(la.data(), ent.data(), lse.data(), z.data(), mask, act_v.data(), rows, k, 0, rows);
        const float* h = drop == 3 ? nullptr : ent.data();
        set_simd_override(level);
        categorical_backward(dz.data(), ga, gh, z.data(), lse.data(), mask, h, act, rows, k, r0, r1);
        categorical_backward(dzs.data(), ga, gh, z.data(), lse.data(), mask, h, act, rows, k, r0, r1, Dx::Set);
        clear_simd_override();
        ref::categorical_backward(dz_r.data(), ga, gh, z.data(), lse.data(), mask, h, act, rows, k, r0, r1);
        const std::string tag = std::string(simd_name(level)) + " K=" + std::to_string(k) + " drop=" + std::to_string(drop);
        expect_close(dz, dz_r, 1e-5, tag);
        for (size_t x = 0; x < dz.size(); ++x) {
          const int i = int(x / size_t(k));
          if (i < r0 || i >= r1) {
            ASSERT_EQ(dzs[x], 0.5f) << tag << " outside the rows";
          } else {
            ASSERT_NEAR(dzs[x] + 0.5f, dz[x], 1e-6f) << tag << " Set vs Add";
          }
        }
        EXPECT_GT(*std::max_element(dz.begin(), dz.end()), 0.5f) << tag;  // some gradient arrived
      }
}

// a row range inside a batch: the range's rows as the reference's, every other row untouched (the
// SIMD kernels access a row's last vector whole when a row of the range follows it, never past r1)
TEST(Distributions, RowRangesMatchReferenceAndLeaveOtherRows) {
  const int rows = 29;
  for (int k : {9, 36, 7, 17, 70})
    for (auto [r0, r1] : {std::pair{3, 17}, {0, 5}, {24, 29}, {5, 6}, {4, 12}, {10, 15}}) {
      const auto z = random_vec<float>(size_t(rows) * k, 67, -4, 4);
      const auto g = random_vec<float>(size_t(rows) * (k + 2), 68);
      const auto mask = random_mask(rows, k, 69);
      std::vector<int32_t> act(rows);
      for (int i = 0; i < rows; ++i)
        for (act[i] = (i * 3) % k; !mask[size_t(i) * k + act[i]];) act[i] = (act[i] + 1) % k;
      const DistOut want = run_dists(z, &mask, act, g, rows, k, r0, r1, true);
      const DistOut got = run_dists(z, &mask, act, g, rows, k, r0, r1, false);
      const std::string tag = "K=" + std::to_string(k) + " rows [" + std::to_string(r0) + "," + std::to_string(r1) + ")";
      expect_dists_close(got, want, tag);
      for (size_t x = 0; x < size_t(rows) * k; ++x) {
        const int i = int(x / size_t(k));
        if (i >= r0 && i < r1) continue;
        ASSERT_EQ(got.p[x], 3.f) << tag;
        ASSERT_EQ(got.dzp[x], 0.5f) << tag;
        ASSERT_EQ(got.lp[x], 3.f) << tag;
        ASSERT_EQ(got.dzl[x], 0.5f) << tag;
        ASSERT_EQ(got.dzc[x], 0.5f) << tag;
        ASSERT_EQ(got.dzs[x], 0.5f) << tag;
      }
      for (int i = 0; i < rows; ++i)
        if (i < r0 || i >= r1) {
          ASSERT_EQ(got.lse[i], 3.f) << tag;
        }
    }
}

TEST(Distributions, TwoThreadsBitIdenticalToOne) {
  const int rows = 864, k = 36;
  const auto z = random_vec<float>(size_t(rows) * k, 64, -4, 4);
  const auto g = random_vec<float>(size_t(rows) * (k + 2), 65);
  const auto mask = random_mask(rows, k, 66);
  std::vector<int32_t> act(rows);
  for (int i = 0; i < rows; ++i)
    for (act[i] = i % k; !mask[size_t(i) * k + act[i]];) act[i] = (act[i] + 1) % k;
  const DistOut one = run_dists(z, &mask, act, g, rows, k, 0, rows, false);
  DistOut two = one;
  ThreadPool pool(2);
  std::vector<DistOut> parts(2);
  pool.parallel_for(2, [&](int, int64_t b, int64_t e) {
    for (int64_t w = b; w < e; ++w) parts[w] = run_dists(z, &mask, act, g, rows, k, int(w) * 431, w ? rows : 431, false);
  });
  // stitch each worker's rows
  auto stitch = [&](auto member, int width) {
    std::vector<float> v = one.*member;
    for (int w = 0; w < 2; ++w)
      for (int i = w * 431; i < (w ? rows : 431); ++i)
        for (int c = 0; c < width; ++c) v[size_t(i) * width + c] = (parts[w].*member)[size_t(i) * width + c];
    return v;
  };
  expect_bitwise(one.p, stitch(&DistOut::p, k), "p");
  expect_bitwise(one.dzp, stitch(&DistOut::dzp, k), "softmax dz");
  expect_bitwise(one.lp, stitch(&DistOut::lp, k), "logp");
  expect_bitwise(one.dzl, stitch(&DistOut::dzl, k), "log_softmax dz");
  expect_bitwise(one.la, stitch(&DistOut::la, 1), "logp_a");
  expect_bitwise(one.ent, stitch(&DistOut::ent, 1), "entropy");
  expect_bitwise(one.lse, stitch(&DistOut::lse, 1), "lse");
  expect_bitwise(one.dzc, stitch(&DistOut::dzc, k), "categorical dz");
  expect_bitwise(one.dzs, stitch(&DistOut::dzs, k), "categorical dz (Set)");
}

}  // namespace
}  // namespace matgat::test
