// GAE, ValueNorm, advantage normalisation and the PPO loss (forward, and backward against
// finite differences).
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "core/rng.h"
#include "train/ppo.h"

namespace matgat {
namespace {

// Two envs, one agent, four steps. Env 0 terminates after step 1; env 1 is truncated after step 2.
struct GaeCase {
  static constexpr int T = 4, E = 2, A = 1;
  std::vector<float> value = {0.5f, 1.0f, 0.2f, 0.3f, 0.4f, 0.1f, 0.6f, 0.7f, 0.8f, 0.9f};  // (T+1, E, A)
  std::vector<float> reward = {1, 0, 2, 1, 0, 3, 1, 1};                                      // (T, E)
  std::vector<uint8_t> term = {0, 0, 1, 0, 0, 0, 0, 0};
  std::vector<uint8_t> trunc = {0, 0, 0, 0, 0, 1, 0, 0};
};

// The same recursion written out by hand for each (t, e), gamma 0.9, lambda 0.8.
TEST(Gae, MatchesHandComputedExampleWithTerminationAndTruncation) {
  GaeCase c;
  GaeParams p{0.9f, 0.8f, false};
  std::vector<float> ret(8), adv(8);
  compute_gae(c.T, c.E, c.A, p, c.value.data(), c.reward.data(), c.term.data(), c.trunc.data(), ret.data(), adv.data());
  const double g = 0.9, gl = 0.9 * 0.8;
  // value[t][e]: t0 (0.5, 1.0) t1 (0.2, 0.3) t2 (0.4, 0.1) t3 (0.6, 0.7) t4 (0.8, 0.9)
  // env 0: t3 -> t4 continues; t2 -> t3 continues; t1 terminated (mask 0); t0 continues
  const double d03 = 1 + g * 0.8 - 0.6, a03 = d03;
  const double d02 = 0 + g * 0.6 - 0.4, a02 = d02 + gl * a03;
  const double d01 = 2 + 0 - 0.2, a01 = d01;
  const double d00 = 1 + g * 0.2 - 0.5, a00 = d00 + gl * a01;
  // env 1: t2 truncated (mask 0, MAT treats it as terminal)
  const double d13 = 1 + g * 0.9 - 0.7, a13 = d13;
  const double d12 = 3 + 0 - 0.1, a12 = d12;
  const double d11 = 1 + g * 0.1 - 0.3, a11 = d11 + gl * a12;
  const double d10 = 0 + g * 0.3 - 1.0, a10 = d10 + gl * a11;
  const double want[8] = {a00, a10, a01, a11, a02, a12, a03, a13};
  for (int i = 0; i < 8; ++i) {
    EXPECT_NEAR(adv[i], want[i], 1e-5) << i;
    EXPECT_NEAR(ret[i], want[i] + c.value[i], 1e-5) << i;
  }
  // bootstrapping through the truncation: step 2 of env 1 adds gamma * V(s_2) (0.1), the chain is still cut
  p.bootstrap_on_timeout = true;
  compute_gae(c.T, c.E, c.A, p, c.value.data(), c.reward.data(), c.term.data(), c.trunc.data(), ret.data(), adv.data());
  const double b12 = 3 + g * 0.1 - 0.1, b11 = d11 + gl * b12, b10 = d10 + gl * b11;
  EXPECT_NEAR(adv[5], b12, 1e-5);
  EXPECT_NEAR(adv[3], b11, 1e-5);
  EXPECT_NEAR(adv[1], b10, 1e-5);
  EXPECT_NEAR(adv[2], a01, 1e-5);  // a real termination is never bootstrapped
  EXPECT_NEAR(adv[7], a13, 1e-5);
}

TEST(Gae, PerAgentValuesGiveDifferentAdvantages) {
  const int T = 2, E = 1, A = 2;
  std::vector<float> value = {0.f, 1.f, 0.f, 1.f, 0.f, 1.f};
  std::vector<float> reward = {1, 1};
  std::vector<uint8_t> z(2, 0);
  std::vector<float> ret(4), adv(4);
  compute_gae(T, E, A, GaeParams{}, value.data(), reward.data(), z.data(), z.data(), ret.data(), adv.data());
  EXPECT_NEAR(adv[2], 1.0, 1e-6);          // agent 0, last step: 1 + 0.99*0 - 0
  EXPECT_NEAR(adv[3], 1 + 0.99 - 1, 1e-6);  // agent 1
  EXPECT_NE(adv[0], adv[1]);
}

TEST(ValueNorm, DebiasedStatisticsFollowMatsRecursion) {
  ValueNorm vn;
  std::vector<float> x1 = {1, 2, 3, 4}, x2 = {10, 10};
  vn.update(x1.data(), x1.size());
  // after one update the debiased mean is exactly the batch mean
  EXPECT_NEAR(vn.mean(), 2.5, 1e-9);
  EXPECT_NEAR(vn.var(), 7.5 - 6.25, 1e-6);
  vn.update(x2.data(), x2.size());
  const double b = 0.99999, w1 = (1 - b) * b, w2 = 1 - b, deb = w1 + w2;
  const double m = (2.5 * w1 + 10 * w2) / deb, msq = (7.5 * w1 + 100 * w2) / deb;
  EXPECT_NEAR(vn.mean(), m, 1e-6);
  EXPECT_NEAR(vn.var(), msq - m * m, 1e-5);
  // normalise and denormalise are inverses
  std::vector<float> y = {3.f, -1.f}, z(2), back(2);
  vn.normalize(y.data(), 2, z.data());
  vn.denormalize(z.data(), 2, back.data());
  EXPECT_NEAR(back[0], 3.f, 1e-4);
  EXPECT_NEAR(back[1], -1.f, 1e-4);
  EXPECT_NEAR(z[0], (3 - m) / std::sqrt(msq - m * m), 1e-4);
}

TEST(ValueNorm, VarianceFloorAndEmptyState) {
  ValueNorm vn;
  EXPECT_EQ(vn.mean(), 0.0);         // debias clamped at eps: no division by zero
  EXPECT_DOUBLE_EQ(vn.var(), 1e-2);  // floor
  std::vector<float> c = {5, 5, 5};
  vn.update(c.data(), 3);
  EXPECT_NEAR(vn.mean(), 5.0, 1e-9);
  EXPECT_DOUBLE_EQ(vn.var(), 1e-2);
}

TEST(Advantages, NormalisedOverActiveEntriesOnly) {
  std::vector<float> adv = {1, 2, 3, 100};
  std::vector<uint8_t> act = {1, 1, 1, 0};
  ASSERT_TRUE(normalize_advantages(adv.data(), act.data(), 4));
  const double sd = std::sqrt(2.0 / 3.0) + 1e-5;
  EXPECT_NEAR(adv[0], -1 / sd, 1e-5);
  EXPECT_NEAR(adv[1], 0, 1e-6);
  EXPECT_NEAR(adv[2], 1 / sd, 1e-5);
  EXPECT_NEAR(adv[3], 98 / sd, 1e-3);  // inactive entries are normalised with the same stats
  std::vector<uint8_t> none = {0, 0, 0, 0};
  EXPECT_FALSE(normalize_advantages(adv.data(), none.data(), 4));
}

TEST(Huber, QuadraticInsideLinearOutside) {
  EXPECT_DOUBLE_EQ(huber(3, 10), 4.5);
  EXPECT_DOUBLE_EQ(huber(-12, 10), 10 * (12 - 5));
}

struct LossCase {
  size_t n;
  int kd;
  std::vector<float> logp, old_logp, ent, value, old_value, target, adv;
  std::vector<uint8_t> active;
  PpoLossIn in() const {
    return {n, kd, logp.data(), old_logp.data(), ent.data(), value.data(), old_value.data(), target.data(), adv.data(),
            active.data()};
  }
};

LossCase random_case(size_t n, int kd, uint64_t seed) {
  Rng r(seed, rng_stream(RngDomain::Test, 7));
  LossCase c{n, kd, {}, {}, {}, {}, {}, {}, {}, {}};
  for (size_t i = 0; i < n * static_cast<size_t>(kd); ++i) {
    c.old_logp.push_back(r.uniform(-3.f, -0.1f));
    // ratios inside and outside the clip, kept 0.005 away from the kinks at 1 +- 0.05 and 1 +- 0.2
    float d = 0;
    do d = r.uniform(-0.15f, 0.15f);
    while (std::abs(std::exp(d) - 1.05f) < 5e-3f || std::abs(std::exp(d) - 0.95f) < 5e-3f ||
           std::abs(std::exp(d) - 1.2f) < 5e-3f || std::abs(std::exp(d) - 0.8f) < 5e-3f);
    c.logp.push_back(c.old_logp.back() + d);
    c.ent.push_back(r.uniform(0.f, 2.f));
  }
  for (size_t j = 0; j < n; ++j) {
    c.old_value.push_back(r.uniform(-2.f, 2.f));
    float dv = 0;  // value changes away from the value clip's kinks too
    do dv = r.uniform(-0.3f, 0.3f);
    while (std::abs(std::abs(dv) - 0.05f) < 5e-3f || std::abs(std::abs(dv) - 0.2f) < 5e-3f);
    c.value.push_back(c.old_value.back() + dv);
    c.target.push_back(r.uniform(-15.f, 15.f));  // some errors past the Huber delta
    c.adv.push_back(r.uniform(-2.f, 2.f));
    c.active.push_back(r.below(4) != 0);
  }
  return c;
}

// Central differences of the loss in every input the model produces.
void check_gradients(const LossCase& base, const PpoLossParams& p) {
  const size_t n = base.n, m = n * static_cast<size_t>(base.kd);
  std::vector<float> dl(m), de(m), dv(n);
  ppo_loss(base.in(), p, dl.data(), de.data(), dv.data());
  const auto fd = [&](std::vector<float> LossCase::*field, size_t i) {
    LossCase c = base;
    const float h = 1e-3f, x = (c.*field)[i];
    (c.*field)[i] = x + h;
    const double up = ppo_loss(c.in(), p, nullptr, nullptr, nullptr).loss;
    (c.*field)[i] = x - h;
    const double dn = ppo_loss(c.in(), p, nullptr, nullptr, nullptr).loss;
    return (up - dn) / (static_cast<double>(x + h) - static_cast<double>(x - h));
  };
  double nz = 0;
  for (size_t i = 0; i < m; ++i) {
    EXPECT_NEAR(dl[i], fd(&LossCase::logp, i), 2e-4) << "dlogp " << i;
    EXPECT_NEAR(de[i], fd(&LossCase::ent, i), 2e-4) << "dentropy " << i;
    nz += std::abs(dl[i]) + std::abs(de[i]);
  }
  for (size_t j = 0; j < n; ++j) {
    EXPECT_NEAR(dv[j], fd(&LossCase::value, j), 2e-4) << "dvalue " << j;
    nz += std::abs(dv[j]);
  }
  EXPECT_GT(nz, 0.0);
}

TEST(PpoLoss, GradientMatchesFiniteDifferencesSmacSettings) {
  PpoLossParams p;  // clip 0.05, Huber 10, policy masks on, value masks off
  check_gradients(random_case(24, 1, 1), p);
}

TEST(PpoLoss, GradientMatchesFiniteDifferencesCheetahSettings) {
  PpoLossParams p;
  p.entropy_coef = 0.001f;
  p.policy_active_masks = false;
  p.value_active_masks = false;
  check_gradients(random_case(12, 3, 2), p);
}

TEST(PpoLoss, GradientMatchesFiniteDifferencesAllMasksNoHuber) {
  PpoLossParams p;
  p.value_active_masks = true;
  p.use_huber = false;
  p.clip = 0.2f;
  check_gradients(random_case(16, 1, 3), p);
}

TEST(PpoLoss, ValuesMatchMatsFormulas) {
  // one active agent, one dead agent
  LossCase c{2, 1, {std::log(0.6f), std::log(0.3f)}, {std::log(0.5f), std::log(0.3f)}, {1.0f, 5.0f},
             {0.5f, 0.0f}, {0.4f, 0.0f}, {0.3f, 20.f}, {2.0f, 1.0f}, {1, 0}};
  PpoLossParams p;
  const PpoLossOut o = ppo_loss(c.in(), p, nullptr, nullptr, nullptr);
  // policy: r = 1.2 clipped to 1.05, min(2.4, 2.1) = 2.1, masked mean over one active agent
  EXPECT_NEAR(o.policy_loss, -2.1, 1e-5);
  EXPECT_NEAR(o.entropy, 1.0, 1e-6);
  // value (unmasked): agent 0: v_clip = 0.45, errors -0.2 / -0.15 -> max(0.02, 0.01125) = 0.02;
  // agent 1: error 20 > delta: 10 * (20 - 5) = 150; mean = 75.01
  EXPECT_NEAR(o.value_loss, (0.02 + 150.0) / 2, 1e-4);
  EXPECT_NEAR(o.loss, o.policy_loss - 0.01 * 1.0 + o.value_loss, 1e-6);
  EXPECT_NEAR(o.clipfrac, 1.0, 1e-9);
}

}  // namespace
}  // namespace matgat
