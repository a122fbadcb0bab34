#include <gtest/gtest.h>

#include <cmath>
#include <set>
#include <vector>

#include "core/rng.h"

namespace matgat {
namespace {

TEST(Rng, SameSeedStreamGivesSameSequence) {
  Rng a(42, 7), b(42, 7);
  for (int i = 0; i < 1000; ++i) ASSERT_EQ(a.next_u32(), b.next_u32()) << i;
}

TEST(Rng, KnownAnswerPhilox) {
  // Random123's published known-answer vector for Philox4x32-10 with zero key and counter.
  const auto r = philox_block(0, 0, 0);
  EXPECT_EQ(r[0], 0x6627e8d5u);
  EXPECT_EQ(r[1], 0xe169c58du);
  EXPECT_EQ(r[2], 0xbc57ac4cu);
  EXPECT_EQ(r[3], 0x9b00dbd8u);
}

TEST(Rng, DrawIsAFunctionOfCounterNotHistory) {
  // Block k of a stream equals a fresh generator positioned at k: no hidden state.
  Rng seq(9, 3);
  for (int k = 0; k < 50; ++k) {
    Rng at(9, 3, static_cast<uint64_t>(k));
    for (int w = 0; w < 4; ++w) ASSERT_EQ(seq.next_u32(), at.next_u32());
  }
}

TEST(Rng, StateRoundTripContinuesExactly) {
  Rng a(1, 2);
  for (int i = 0; i < 7; ++i) a.next_u32();  // mid-block
  const RngState s = a.state();
  Rng b(s);
  for (int i = 0; i < 100; ++i) ASSERT_EQ(a.next_u32(), b.next_u32());
}

TEST(Rng, DifferentSeedsAndStreamsDiffer) {
  Rng a(1, 0), b(2, 0), c(1, 1);
  int same_ab = 0, same_ac = 0;
  for (int i = 0; i < 1000; ++i) {
    const uint32_t x = a.next_u32();
    same_ab += x == b.next_u32();
    same_ac += x == c.next_u32();
  }
  EXPECT_LT(same_ab, 3);
  EXPECT_LT(same_ac, 3);
}

TEST(Rng, UniformMomentsAndRange) {
  Rng r(123, 0);
  const int n = 200000;
  double sum = 0, sq = 0;
  for (int i = 0; i < n; ++i) {
    const double u = r.uniform();
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    sum += u, sq += u * u;
  }
  const double mean = sum / n, var = sq / n - mean * mean;
  EXPECT_NEAR(mean, 0.5, 0.005);
  EXPECT_NEAR(var, 1.0 / 12, 0.002);
}

TEST(Rng, NormalMoments) {
  Rng r(5, 5);
  const int n = 200000;
  double sum = 0, sq = 0;
  for (int i = 0; i < n; ++i) {
    const double x = r.normal();
    ASSERT_TRUE(std::isfinite(x));
    sum += x, sq += x * x;
  }
  EXPECT_NEAR(sum / n, 0.0, 0.01);
  EXPECT_NEAR(sq / n, 1.0, 0.015);
}

// Adjacent streams must look independent: the correlation of paired uniforms is ~0 and a
// chi-square test of the joint 16x16 histogram passes.
TEST(Rng, AdjacentStreamsAreIndependent) {
  const int n = 256000, bins = 16;
  std::vector<int> hist(bins * bins, 0);
  double sxy = 0, sx = 0, sy = 0, sxx = 0, syy = 0;
  for (uint64_t s = 0; s < 64; ++s) {
    Rng a(77, s), b(77, s + 1);
    for (int i = 0; i < n / 64; ++i) {
      const double x = a.uniform(), y = b.uniform();
      sxy += x * y, sx += x, sy += y, sxx += x * x, syy += y * y;
      ++hist[static_cast<int>(x * bins) * bins + static_cast<int>(y * bins)];
    }
  }
  const double cov = sxy / n - (sx / n) * (sy / n);
  const double corr = cov / std::sqrt((sxx / n - (sx / n) * (sx / n)) * (syy / n - (sy / n) * (sy / n)));
  EXPECT_LT(std::abs(corr), 0.01);
  const double expected = static_cast<double>(n) / (bins * bins);
  double chi2 = 0;
  for (int c : hist) chi2 += (c - expected) * (c - expected) / expected;
  // 255 degrees of freedom: mean 255, sd ~22.6; 360 is beyond the 99.99th percentile.
  EXPECT_LT(chi2, 360.0);
  EXPECT_GT(chi2, 160.0);
}

TEST(Rng, BelowIsInRangeAndCoversAll) {
  Rng r(3, 3);
  std::set<uint32_t> seen;
  for (int i = 0; i < 10000; ++i) {
    const uint32_t v = r.below(7);
    ASSERT_LT(v, 7u);
    seen.insert(v);
  }
  EXPECT_EQ(seen.size(), 7u);
}

}  // namespace
}  // namespace matgat
