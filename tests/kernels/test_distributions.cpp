// Softmax / log-softmax / categorical / Gaussian: finite differences on the double reference,
// mask semantics, known values.
#include "kernels/distributions.h"

#include "kernels/ref/distributions_ref.h"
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
    std::vector<double> la(M), ent(M), p(M * K);
    ref::categorical_forward(la.data(), ent.data(), p.data(), z.data(), kMask.data(), act.data(), M, K, 0, M);
    return weighted_sum(la, wa) + weighted_sum(ent, wh);
  };
  std::vector<double> la(M), ent(M), p(M * K), dz(M * K);
  ref::categorical_forward(la.data(), ent.data(), p.data(), z.data(), kMask.data(), act.data(), M, K, 0, M);
  ref::categorical_backward(dz.data(), wa.data(), wh.data(), p.data(), ent.data(), act.data(), M, K, 0, M);
  fd_check(z, dz, loss, "dz");
  EXPECT_NEAR(ent[2], 0.0, 1e-12);  // one available action: no entropy
  for (int k = 0; k < M * K; ++k)
    if (!kMask[k]) {
      EXPECT_EQ(dz[k], 0.0);
    }
}

TEST(Categorical, UniformEntropyIsLogK) {
  const std::vector<float> z(K, 0.3f);
  const int32_t a = 1;
  float la, ent, p[K];
  categorical_forward(&la, &ent, p, z.data(), nullptr, &a, 1, K, 0, 1);
  EXPECT_NEAR(ent, std::log(float(K)), 1e-6);
  EXPECT_NEAR(la, -std::log(float(K)), 1e-6);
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
