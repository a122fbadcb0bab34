// Shared helpers for the kernel tests: seeded random buffers, a finite-difference gradient
// checker over double-precision reference kernels, and float comparisons.
#pragma once

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/cpu.h"

namespace matgat::test {

// The SIMD levels to test a fast path at: AVX2 and AVX-512 as far as this CPU runs them, capped
// by MATGAT_SIMD (the reference level excluded).
inline std::vector<SimdLevel> simd_levels() {
  std::vector<SimdLevel> v;
  for (SimdLevel s : {SimdLevel::Avx2, SimdLevel::Avx512})
    if (int(s) <= int(active_simd())) v.push_back(s);
  return v;
}

template <typename T>
std::vector<T> random_vec(size_t n, uint32_t seed, double lo = -1.0, double hi = 1.0) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<double> u(lo, hi);
  std::vector<T> v(n);
  for (auto& x : v) x = T(u(gen));
  return v;
}

template <typename T>
std::vector<T> to(const std::vector<double>& v) {
  return std::vector<T>(v.begin(), v.end());
}

// Central differences of loss() w.r.t. every element of x, compared with `analytic`.
// |a - n| <= tol * max(1, |a|, |n|) element-wise; the analytic gradient must not be all zero.
inline void fd_check(std::vector<double>& x, const std::vector<double>& analytic, const std::function<double()>& loss,
                     const std::string& name, double eps = 1e-6, double tol = 1e-6) {
  ASSERT_EQ(x.size(), analytic.size()) << name;
  double max_abs = 0;
  for (size_t k = 0; k < x.size(); ++k) {
    const double keep = x[k];
    x[k] = keep + eps;
    const double lp = loss();
    x[k] = keep - eps;
    const double lm = loss();
    x[k] = keep;
    const double num = (lp - lm) / (2 * eps);
    const double a = analytic[k];
    max_abs = std::max(max_abs, std::abs(a));
    ASSERT_LE(std::abs(a - num), tol * std::max({1.0, std::abs(a), std::abs(num)}))
        << name << "[" << k << "]: analytic " << a << " numeric " << num;
  }
  EXPECT_GT(max_abs, 1e-8) << name << ": gradient is all zero";
}

// sum(w * y): the scalar loss whose gradient w.r.t. y is w
template <typename T>
double weighted_sum(const std::vector<T>& y, const std::vector<double>& w) {
  double s = 0;
  for (size_t k = 0; k < y.size(); ++k) s += double(y[k]) * w[k];
  return s;
}

// float results within rel of a reference, element-wise relative to max(|ref_k|, 0.1 * max|ref|)
// (the floor keeps float cancellation in near-zero entries from counting as relative error)
inline void expect_close(const std::vector<float>& a, const std::vector<float>& b, double rel, const std::string& name) {
  ASSERT_EQ(a.size(), b.size()) << name;
  double scale = 0;
  for (float v : b) scale = std::max(scale, double(std::abs(v)));
  scale = std::max(scale, 1e-30);
  for (size_t k = 0; k < a.size(); ++k)
    ASSERT_LE(std::abs(double(a[k]) - double(b[k])), rel * std::max(double(std::abs(b[k])), scale * 1e-1) + 1e-30)
        << name << "[" << k << "]: " << a[k] << " vs " << b[k];
}

inline void expect_bitwise(const std::vector<float>& a, const std::vector<float>& b, const std::string& name) {
  ASSERT_EQ(a.size(), b.size()) << name;
  for (size_t k = 0; k < a.size(); ++k) ASSERT_EQ(a[k], b[k]) << name << "[" << k << "]";
}

}  // namespace matgat::test
