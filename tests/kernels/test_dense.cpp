// Dense layers: finite-difference checks of the double reference, float API vs reference,
// thread-split invariance.
#include "kernels/dense.h"

#include "core/cpu.h"
#include "kernels/ref/dense_ref.h"
#include "kernel_test_util.h"
#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

TEST(Linear, FiniteDifferenceGradients) {
  const int M = 5, K = 7, N = 3;
  auto x = random_vec<double>(M * K, 1), W = random_vec<double>(K * N, 2), b = random_vec<double>(N, 3);
  const auto wy = random_vec<double>(M * N, 4);
  auto loss = [&] {
    std::vector<double> y(M * N);
    ref::linear_forward(y.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
    return weighted_sum(y, wy);
  };
  std::vector<double> dx(M * K), dW(K * N), db(N);
  ref::linear_backward(dx.data(), dW.data(), db.data(), wy.data(), x.data(), W.data(), M, K, N, 0, M);
  fd_check(x, dx, loss, "dx");
  fd_check(W, dW, loss, "dW");
  fd_check(b, db, loss, "db");
}

// Every linear path the CPU can take: Eigen (AVX2 level) and the AVX-512 micro-kernel.
std::vector<SimdLevel> linear_levels() {
  std::vector<SimdLevel> v = {SimdLevel::Avx2};
  if (detected_simd() == SimdLevel::Avx512) v.push_back(SimdLevel::Avx512);
  return v;
}

TEST(Linear, FastMatchesReferenceWithRemainders) {
  for (SimdLevel level : linear_levels())
  for (int M : {1, 27, 300, 513})
    for (int K : {7, 64, 65})
      for (int N : {7, 64, 65}) {
        const auto x = random_vec<float>(M * K, 5), W = random_vec<float>(K * N, 6), b = random_vec<float>(N, 7);
        const auto dy = random_vec<float>(M * N, 8);
        std::vector<float> y(M * N), yr(M * N);
        set_simd_override(level);
        linear_forward(y.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
        ref::linear_forward(yr.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
        expect_close(y, yr, 1e-5, "y");
        std::vector<float> dx(M * K, 0.5f), dW(K * N, 0.25f), db(N, 1.f);
        auto dxr = dx, dWr = dW, dbr = db;
        linear_backward(dx.data(), dW.data(), db.data(), dy.data(), x.data(), W.data(), M, K, N, 0, M);
        clear_simd_override();
        ref::linear_backward(dxr.data(), dWr.data(), dbr.data(), dy.data(), x.data(), W.data(), M, K, N, 0, M);
        expect_close(dx, dxr, 1e-5, "dx");
        expect_close(dW, dWr, 1e-4, "dW");  // sums over up to 513 rows
        expect_close(db, dbr, 1e-4, "db");
      }
}

TEST(Linear, RowSplitIsBitIdentical) {
  for (SimdLevel level : linear_levels()) {
  set_simd_override(level);
  const int M = 864, K = 64, N = 64;
  const auto x = random_vec<float>(M * K, 9), W = random_vec<float>(K * N, 10), b = random_vec<float>(N, 11);
  const auto dy = random_vec<float>(M * N, 12);
  std::vector<float> y1(M * N), y2(M * N), dx1(M * K), dx2(M * K);
  linear_forward(y1.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
  linear_forward(y2.data(), x.data(), W.data(), b.data(), M, K, N, 0, 431);
  linear_forward(y2.data(), x.data(), W.data(), b.data(), M, K, N, 431, M);
  expect_bitwise(y1, y2, "y");
  linear_backward(dx1.data(), nullptr, nullptr, dy.data(), x.data(), W.data(), M, K, N, 0, M);
  linear_backward(dx2.data(), nullptr, nullptr, dy.data(), x.data(), W.data(), M, K, N, 0, 431);
  linear_backward(dx2.data(), nullptr, nullptr, dy.data(), x.data(), W.data(), M, K, N, 431, M);
  expect_bitwise(dx1, dx2, "dx");
  clear_simd_override();
  }
}

TEST(Linear, NoAllocationAfterWarmUp) {
  const int M = 864, K = 64, N = 64;
  const auto x = random_vec<float>(M * K, 9), W = random_vec<float>(K * N, 10), b = random_vec<float>(N, 11);
  std::vector<float> y(M * N), dx(M * K), dW(K * N), db(N);
  linear_forward(y.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
  linear_backward(dx.data(), dW.data(), db.data(), y.data(), x.data(), W.data(), M, K, N, 0, M);
  AllocationScope scope;
  linear_forward(y.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
  linear_backward(dx.data(), dW.data(), db.data(), y.data(), x.data(), W.data(), M, K, N, 0, M);
  EXPECT_EQ(scope.count(), 0);
}

TEST(LayerNorm, FiniteDifferenceGradients) {
  const int M = 4, C = 9;
  auto x = random_vec<double>(M * C, 21, -2, 2), g = random_vec<double>(C, 22, 0.5, 1.5), be = random_vec<double>(C, 23);
  const auto wy = random_vec<double>(M * C, 24);
  std::vector<double> mean(M), rstd(M);
  auto loss = [&] {
    std::vector<double> y(M * C);
    ref::layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), be.data(), M, C, 0, M, 1e-5);
    return weighted_sum(y, wy);
  };
  loss();
  std::vector<double> dx(M * C), dg(C), db(C);
  ref::layernorm_backward(dx.data(), dg.data(), db.data(), wy.data(), x.data(), mean.data(), rstd.data(), g.data(), M,
                          C, 0, M);
  fd_check(x, dx, loss, "dx", 1e-6, 1e-6);
  fd_check(g, dg, loss, "dgamma");
  fd_check(be, db, loss, "dbeta");
}

TEST(LayerNorm, NormalisesRows) {
  const int M = 3, C = 64;
  const auto x = random_vec<float>(M * C, 25, -3, 5);
  const std::vector<float> g(C, 1.f), b(C, 0.f);
  std::vector<float> y(M * C), mean(M), rstd(M);
  layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M);
  for (int i = 0; i < M; ++i) {
    double s = 0, s2 = 0;
    for (int c = 0; c < C; ++c) s += y[i * C + c], s2 += double(y[i * C + c]) * y[i * C + c];
    EXPECT_NEAR(s / C, 0.0, 1e-5);
    EXPECT_NEAR(s2 / C, 1.0, 1e-3);
  }
}

TEST(Gelu, FiniteDifferenceAndKnownValues) {
  const int n = 17;
  auto x = random_vec<double>(n, 31, -4, 4);
  const auto wy = random_vec<double>(n, 32);
  auto loss = [&] {
    std::vector<double> y(n);
    ref::gelu_forward(y.data(), x.data(), 0, n);
    return weighted_sum(y, wy);
  };
  std::vector<double> dx(n);
  ref::gelu_backward(dx.data(), wy.data(), x.data(), 0, n);
  fd_check(x, dx, loss, "dx");
  // PyTorch: torch.nn.GELU()(torch.tensor([1.0, -0.5])) = [0.8413447, -0.1542687]
  const float xs[2] = {1.f, -0.5f};
  float ys[2];
  gelu_forward(ys, xs, 0, 2);
  EXPECT_NEAR(ys[0], 0.8413447f, 1e-6);
  EXPECT_NEAR(ys[1], -0.1542687f, 1e-6);
}

}  // namespace
}  // namespace matgat::test

namespace matgat::test {
namespace {

TEST(Gelu, SimdMatchesReference) {
  const int n = 1000 + 5;  // a remainder after the 8-wide loop
  const auto x = random_vec<float>(n, 33, -6, 6), dy = random_vec<float>(n, 34);
  std::vector<float> y(n), yr(n), dx(n, 0.25f), dxr(n, 0.25f);
  gelu_forward(y.data(), x.data(), 0, n);
  gelu_backward(dx.data(), dy.data(), x.data(), 0, n);
  ref::gelu_forward(yr.data(), x.data(), 0, n);
  ref::gelu_backward(dxr.data(), dy.data(), x.data(), 0, n);
  // A&S erf: absolute error <= 1.5e-7 on erf, so compare absolutely
  for (int i = 0; i < n; ++i) {
    ASSERT_NEAR(y[i], yr[i], 2e-6 * std::max(1.f, std::abs(x[i]))) << x[i];
    ASSERT_NEAR(dx[i], dxr[i], 4e-6) << x[i];
  }
}

}  // namespace
}  // namespace matgat::test
