// Dense layers: finite-difference checks of the double reference, float API vs reference,
// thread-split invariance.
#include "kernels/dense.h"

#include <cstring>
#include <string>
#include <utility>

#include "core/cpu.h"
#include "core/error.h"
#include "core/thread_pool.h"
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
std::vector<SimdLevel> linear_levels() { return simd_levels(); }

TEST(Linear, FastMatchesReferenceWithRemainders) {
  for (SimdLevel level : linear_levels())
  for (int M : {1, 2, 16, 27, 300, 513})  // every tile height 1..6 as a remainder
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

// The obs layer's shape (K = 1288 > the stack Wᵀ tile): dW and db alone (dx == nullptr), as the
// model's obs-embedding backward calls it, and with dx.
TEST(Linear, WideInputBackwardMatchesReference) {
  const int M = 300, K = 1288, N = 64;
  const auto x = random_vec<float>(M * K, 15), W = random_vec<float>(K * N, 16), dy = random_vec<float>(M * N, 17);
  for (SimdLevel level : linear_levels())
    for (bool with_dx : {false, true}) {
      std::vector<float> dx(M * K, 0.5f), dW(K * N, 0.25f), db(N, 1.f);
      auto dxr = dx, dWr = dW, dbr = db;
      set_simd_override(level);
      linear_backward(with_dx ? dx.data() : nullptr, dW.data(), db.data(), dy.data(), x.data(), W.data(), M, K, N, 0, M);
      clear_simd_override();
      ref::linear_backward(with_dx ? dxr.data() : nullptr, dWr.data(), dbr.data(), dy.data(), x.data(), W.data(), M, K,
                           N, 0, M);
      expect_close(dx, dxr, 1e-4, "dx");
      expect_close(dW, dWr, 1e-4, "dW");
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

// Products with N <= 16 output columns take AVX-512's transposed 16-row blocks (the forward, and
// dW's rows; dx where K <= 16): each element keeps the tiles' order, so the results equal the AVX2
// row tiles' bit for bit, at row counts with a remainder block and row splits off the 16-row grid.
TEST(Linear, NarrowOutputsEqualTheAvx2TilesBitwise) {
  if (!(int(SimdLevel::Avx512) <= int(active_simd()))) GTEST_SKIP() << "no AVX-512 here";
  for (int N : {1, 5, 9, 16})
    for (int K : {7, 16, 64, 65})
      for (int M : {16, 47, 300}) {
        const std::string tag = "M=" + std::to_string(M) + " K=" + std::to_string(K) + " N=" + std::to_string(N);
        const auto x = random_vec<float>(M * K, 51), W = random_vec<float>(K * N, 52), b = random_vec<float>(N, 53);
        const auto dy = random_vec<float>(M * N, 54);
        std::vector<float> y[2], dx[2], dW[2], db[2];
        int k = 0;
        for (SimdLevel level : {SimdLevel::Avx2, SimdLevel::Avx512}) {
          set_simd_override(level);
          y[k].assign(M * N, 0.f), dx[k].assign(M * K, 0.5f), dW[k].assign(K * N, 0.25f), db[k].assign(N, 1.f);
          linear_forward(y[k].data(), x.data(), W.data(), b.data(), M, K, N, 0, 5);
          linear_forward(y[k].data(), x.data(), W.data(), b.data(), M, K, N, 5, M);
          linear_backward(dx[k].data(), dW[k].data(), db[k].data(), dy.data(), x.data(), W.data(), M, K, N, 0, M);
          ++k;
        }
        clear_simd_override();
        expect_bitwise(y[0], y[1], "y " + tag);
        expect_bitwise(dx[0], dx[1], "dx " + tag);
        expect_bitwise(dW[0], dW[1], "dW " + tag);
        expect_bitwise(db[0], db[1], "db " + tag);
      }
}

// 64-wide layers with K <= 128 take AVX-512's backward by bands (dW rows read and written per
// 6-row band, 1,536-row groups), and narrow ones (16 < N < 64, K <= 64) the same groups with dW
// held transposed (dWᵀ rows of K per band): each dW, db and dx element keeps the tiles' order
// over t, so the results equal the AVX2 tiles' bit for bit, in both dx modes and with dx or dW
// absent, at row counts with a remainder band, more than one group, and a range that starts off
// the band grid; K around the vector widths and past the bands' limits; the narrow path's first
// call of 3 rows keeps the strips (fewer than 48 rows), the second takes the bands.
TEST(Linear, BandBackwardEqualsTheAvx2TilesBitwise) {
  if (!(int(SimdLevel::Avx512) <= int(active_simd()))) GTEST_SKIP() << "no AVX-512 here";
  for (int N : {64, 1, 9, 16, 17, 18, 36, 63})
    for (int K : {1, 7, 16, 33, 64, 65, 128, 129})
      for (int M : {5, 60, 300, 3100})
        for (Dx mode : {Dx::Add, Dx::Set})
          for (int parts : {0, 1, 2}) {  // 0: dx, dW, db; 1: dx only; 2: dW and db only
            const std::string tag = "M=" + std::to_string(M) + " K=" + std::to_string(K) + " N=" + std::to_string(N) +
                                    " set=" + std::to_string(mode == Dx::Set) + " parts=" + std::to_string(parts);
            const auto x = random_vec<float>(M * K, 61), W = random_vec<float>(K * N, 62);
            const auto dy = random_vec<float>(M * N, 64);
            std::vector<float> dx[2], dW[2], db[2];
            int k = 0;
            for (SimdLevel level : {SimdLevel::Avx2, SimdLevel::Avx512}) {
              set_simd_override(level);
              dx[k].assign(M * K, 0.5f), dW[k].assign(K * N, 0.25f), db[k].assign(N, 1.f);
              float* pdx = parts == 2 ? nullptr : dx[k].data();
              float* pdW = parts == 1 ? nullptr : dW[k].data();
              float* pdb = parts == 1 ? nullptr : db[k].data();
              const int split = M > 3 ? 3 : 0;
              linear_backward(pdx, pdW, pdb, dy.data(), x.data(), W.data(), M, K, N, 0, split, mode);
              linear_backward(pdx, pdW, pdb, dy.data(), x.data(), W.data(), M, K, N, split, M, mode);
              ++k;
            }
            clear_simd_override();
            expect_bitwise(dx[0], dx[1], "dx " + tag);
            expect_bitwise(dW[0], dW[1], "dW " + tag);
            expect_bitwise(db[0], db[1], "db " + tag);
            if (parts != 1) {
              EXPECT_NE(dW[1][0], 0.25f) << tag;  // the product ran
            }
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

namespace matgat::test {
namespace {

struct LnGrads {
  std::vector<float> dx, dg, db;
};

// layernorm backward at the active level into gradients that start non-zero (it accumulates);
// a null flag passes nullptr for that gradient
LnGrads ln_backward(const std::vector<float>& dy, const std::vector<float>& x, const std::vector<float>& mean,
                    const std::vector<float>& rstd, const std::vector<float>& g, int M, int C, bool with_dx,
                    bool with_params, bool reference) {
  LnGrads r{std::vector<float>(size_t(M) * C, 0.5f), std::vector<float>(C, 0.25f), std::vector<float>(C, -1.f)};
  float* dx = with_dx ? r.dx.data() : nullptr;
  float* dg = with_params ? r.dg.data() : nullptr;
  float* db = with_params ? r.db.data() : nullptr;
  if (reference)
    ref::layernorm_backward(dx, dg, db, dy.data(), x.data(), mean.data(), rstd.data(), g.data(), M, C, 0, M);
  else
    layernorm_backward(dx, dg, db, dy.data(), x.data(), mean.data(), rstd.data(), g.data(), M, C, 0, M);
  return r;
}

TEST(LayerNorm, SimdMatchesReferenceWithRemainders) {
  // C: the model width, remainders of both vector widths, the 27m_vs_30m obs width and a wide row
  // of whole vectors (C = 1 is degenerate: x̂ = 0, and the float reference's FMA-contracted
  // rounding is all that is left)
  for (SimdLevel level : simd_levels())
    for (int C : {64, 65, 7, 16, 33, 100, 1280, 1288})
      for (int M : C >= 1280 ? std::vector<int>{1, 27, 131} : std::vector<int>{1, 13, 27}) {  // 131: > 1 MB, prefetched
        const std::string tag = std::string(simd_name(level)) + " C=" + std::to_string(C) + " M=" + std::to_string(M);
        const auto x = random_vec<float>(size_t(M) * C, 41, -3, 5), g = random_vec<float>(C, 42, 0.5, 1.5);
        const auto b = random_vec<float>(C, 43), dy = random_vec<float>(size_t(M) * C, 44);
        std::vector<float> y(size_t(M) * C, 9.f), yr(y), mean(M), rstd(M), meanr(M), rstdr(M);
        ref::layernorm_forward(yr.data(), meanr.data(), rstdr.data(), x.data(), g.data(), b.data(), M, C, 0, M,
                               kLayerNormEps);
        set_simd_override(level);
        ASSERT_EQ(active_simd(), level);
        layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M);
        clear_simd_override();
        expect_close(y, yr, 1e-5, tag + " y");
        expect_close(mean, meanr, 1e-5, tag + " mean");
        expect_close(rstd, rstdr, 1e-5, tag + " rstd");
        for (bool with_dx : {true, false})
          for (bool with_params : {true, false}) {
            const LnGrads want = ln_backward(dy, x, meanr, rstdr, g, M, C, with_dx, with_params, true);
            set_simd_override(level);
            const LnGrads got = ln_backward(dy, x, meanr, rstdr, g, M, C, with_dx, with_params, false);
            clear_simd_override();
            const std::string t = tag + (with_dx ? " dx" : " no-dx") + (with_params ? " params" : " no-params");
            expect_close(got.dx, want.dx, 1e-5, t + " dx");
            expect_close(got.dg, want.dg, 1e-5, t + " dgamma");
            expect_close(got.db, want.db, 1e-5, t + " dbeta");
          }
        // without dx the parameter gradients take their own loop (wide rows): the same bits
        set_simd_override(level);
        const LnGrads with_dx = ln_backward(dy, x, meanr, rstdr, g, M, C, true, true, false);
        const LnGrads no_dx = ln_backward(dy, x, meanr, rstdr, g, M, C, false, true, false);
        clear_simd_override();
        EXPECT_EQ(no_dx.dg, with_dx.dg) << tag;
        EXPECT_EQ(no_dx.db, with_dx.db) << tag;
      }
}

// The fast path's layernorm over a sub-range of rows touches only those rows.
TEST(LayerNorm, RowRangeTouchesOnlyItsRows) {
  for (SimdLevel level : simd_levels())
    for (int C : {64, 1288}) {
      const int M = 9, r0 = 3, r1 = 7;
      const auto x = random_vec<float>(size_t(M) * C, 45), g = random_vec<float>(C, 46), b = random_vec<float>(C, 47);
      std::vector<float> y(size_t(M) * C, 7.f), mean(M, 7.f), rstd(M, 7.f), dx(size_t(M) * C, 7.f);
      set_simd_override(level);
      layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, r0, r1);
      layernorm_backward(dx.data(), nullptr, nullptr, x.data(), x.data(), mean.data(), rstd.data(), g.data(), M, C,
                         r0, r1);
      clear_simd_override();
      for (int i = 0; i < M; ++i) {
        const bool inside = i >= r0 && i < r1;
        EXPECT_EQ(mean[i] == 7.f, !inside) << i;
        for (int c = 0; c < C; ++c) {
          ASSERT_EQ(y[size_t(i) * C + c] == 7.f, !inside) << i << "," << c;
          ASSERT_EQ(dx[size_t(i) * C + c] == 7.f, !inside) << i << "," << c;
        }
      }
    }
}

// The forward takes rows in groups (the register path: 4 rows, then single rows): a row's outputs
// have the same bits whichever way it is taken, and a call over [r0, r1) writes only those rows.
TEST(LayerNorm, ForwardRowsSameBitsInAnyGroup) {
  for (SimdLevel level : simd_levels())
    for (int C : {16, 33, 64, 65, 100}) {
      const int M = 31, r0 = 2, r1 = 30;  // 28 rows: 7 groups of 4; one row a call
      const std::string tag = std::string(simd_name(level)) + " C=" + std::to_string(C);
      const auto x = random_vec<float>(size_t(M) * C, 55, -3, 5), g = random_vec<float>(C, 56), b = random_vec<float>(C, 57);
      std::vector<float> y(size_t(M) * C, 7.f), mean(M, 7.f), rstd(M, 7.f), y1(y), mean1(mean), rstd1(rstd);
      set_simd_override(level);
      layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, r0, r1);
      for (int i = r0; i < r1; ++i)
        layernorm_forward(y1.data(), mean1.data(), rstd1.data(), x.data(), g.data(), b.data(), M, C, i, i + 1);
      clear_simd_override();
      expect_bitwise(y, y1, tag + " y");
      expect_bitwise(mean, mean1, tag + " mean");
      expect_bitwise(rstd, rstd1, tag + " rstd");
      for (int i : {0, 1, 30}) {
        EXPECT_EQ(mean[i], 7.f) << tag;
        EXPECT_EQ(y[size_t(i) * C + C - 1], 7.f) << tag;
      }
    }
}

// 2 threads over their own rows (parameter gradients into fixed chunks reduced in chunk order,
// as the model does) give the 1-thread result bit for bit.
TEST(LayerNorm, TwoThreadsBitIdenticalToOne) {
  const int M = 864, C = 64, kChunk = 96, nchunk = M / kChunk;
  const auto x = random_vec<float>(size_t(M) * C, 48), g = random_vec<float>(C, 49), b = random_vec<float>(C, 50);
  const auto dy = random_vec<float>(size_t(M) * C, 51);
  auto run = [&](int workers) {
    ThreadPool pool(workers);
    std::vector<float> y(size_t(M) * C), mean(M), rstd(M), dx(size_t(M) * C), dg(size_t(nchunk) * C), db(dg);
    pool.parallel_for(nchunk, [&](int, int64_t c0, int64_t c1) {
      for (int64_t c = c0; c < c1; ++c)
        layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C,
                          int32_t(c * kChunk), int32_t((c + 1) * kChunk));
    });
    pool.parallel_for(nchunk, [&](int, int64_t c0, int64_t c1) {
      for (int64_t c = c0; c < c1; ++c)
        layernorm_backward(dx.data(), dg.data() + c * C, db.data() + c * C, dy.data(), x.data(), mean.data(),
                           rstd.data(), g.data(), M, C, int32_t(c * kChunk), int32_t((c + 1) * kChunk));
    });
    std::vector<float> dgs(C, 0.f), dbs(C, 0.f);
    for (int c = 0; c < nchunk; ++c)
      for (int k = 0; k < C; ++k) dgs[k] += dg[size_t(c) * C + k], dbs[k] += db[size_t(c) * C + k];
    return std::vector<std::vector<float>>{y, dx, dgs, dbs};
  };
  const auto one = run(1), two = run(2);
  for (size_t k = 0; k < one.size(); ++k) expect_bitwise(one[k], two[k], "output " + std::to_string(k));
}

TEST(LayerNorm, NoAllocation) {
  const int M = 64, C = 1288;
  const auto x = random_vec<float>(size_t(M) * C, 52), g = random_vec<float>(C, 53), b = random_vec<float>(C, 54);
  std::vector<float> y(size_t(M) * C), mean(M), rstd(M), dx(size_t(M) * C), dg(C), db(C);
  AllocationScope scope;
  layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M);
  layernorm_backward(dx.data(), dg.data(), db.data(), y.data(), x.data(), mean.data(), rstd.data(), g.data(), M, C, 0, M);
  EXPECT_EQ(scope.count(), 0);
}

TEST(Gelu, EverySimdLevelMatchesReferenceAtRemainders) {
  for (SimdLevel level : simd_levels())
    for (int n : {1, 7, 16, 17, 64, 65, 1005}) {
      const int off = 3;  // an unaligned start
      const auto x = random_vec<float>(n + off, 35, -6, 6), dy = random_vec<float>(n + off, 36);
      std::vector<float> y(n + off, 9.f), yr(y), dx(n + off, 0.25f), dxr(dx);
      set_simd_override(level);
      gelu_forward(y.data(), x.data(), off, off + n);
      gelu_backward(dx.data(), dy.data(), x.data(), off, off + n);
      clear_simd_override();
      ref::gelu_forward(yr.data(), x.data(), off, off + n);
      ref::gelu_backward(dxr.data(), dy.data(), x.data(), off, off + n);
      // A&S erf: absolute error <= 1.5e-7 on erf, so compare absolutely
      for (int i = 0; i < n + off; ++i) {
        ASSERT_NEAR(y[i], yr[i], 2e-6 * std::max(1.f, std::abs(x[i]))) << simd_name(level) << " n=" << n << " " << i;
        ASSERT_NEAR(dx[i], dxr[i], 4e-6) << simd_name(level) << " n=" << n << " " << i;
      }
    }
}

// The training pair: y and the slope it leaves in x's place, then dx += dy·slope, at every level
// against the reference pair and against the classic forward + backward it replaces; elements
// outside [i0, i1) untouched.
TEST(Gelu, TrainingPairMatchesReferenceAndTheClassicPair) {
  for (SimdLevel level : simd_levels())
    for (int n : {1, 7, 16, 17, 64, 65, 1005}) {
      const int off = 3, pad = 2;  // unaligned start, untouched elements on both sides
      const int len = off + n + pad;
      const auto x = random_vec<float>(len, 37, -6, 6), dy = random_vec<float>(len, 38);
      std::vector<float> y(len, 9.f), yr(y), yc(y), s(x), sr(x), dx(len, 0.25f), dxr(dx), dxc(dx);
      set_simd_override(level);
      gelu_forward_train(y.data(), s.data(), off, off + n);
      gelu_backward_slope(dx.data(), dy.data(), s.data(), off, off + n);
      clear_simd_override();
      ref::gelu_forward_train(yr.data(), sr.data(), off, off + n);
      ref::gelu_backward_slope(dxr.data(), dy.data(), sr.data(), off, off + n);
      ref::gelu_forward(yc.data(), x.data(), off, off + n);
      ref::gelu_backward(dxc.data(), dy.data(), x.data(), off, off + n);
      for (int i = 0; i < len; ++i) {
        const bool in = i >= off && i < off + n;
        const std::string at = std::string(simd_name(level)) + " n=" + std::to_string(n) + " i=" + std::to_string(i);
        ASSERT_NEAR(y[i], yr[i], 2e-6 * std::max(1.f, std::abs(x[i]))) << at;
        ASSERT_NEAR(s[i], sr[i], 4e-6) << at;
        ASSERT_NEAR(dx[i], dxr[i], 4e-6) << at;
        ASSERT_EQ(yr[i], yc[i]) << at;    // the reference pair is the classic pair's arithmetic
        ASSERT_EQ(dxr[i], dxc[i]) << at;
        if (!in) {
          ASSERT_EQ(y[i], 9.f) << at;
          ASSERT_EQ(s[i], x[i]) << at;
          ASSERT_EQ(dx[i], 0.25f) << at;
        } else {
          ASSERT_NE(s[i], x[i]) << at << ": the slope must replace x";
        }
      }
    }
}

// Dx::Set writes exactly what Dx::Add writes onto a zeroed dx (bitwise), at every level including
// the scalar reference and the wide-layer Eigen path, over a row range, touching no row outside it.
std::vector<SimdLevel> all_levels() {
  std::vector<SimdLevel> v = simd_levels();
  v.insert(v.begin(), SimdLevel::Scalar);
  return v;
}

template <typename F>
void expect_set_is_add_onto_zero(const std::string& what, size_t n, size_t i0, size_t i1, F&& run) {
  std::vector<float> add(n, 0.f), set(n, 0.5f);  // set: garbage inside the range, kept outside
  for (size_t i = 0; i < n; ++i)
    if (i < i0 || i >= i1) add[i] = 0.5f;
  run(add.data(), Dx::Add);
  run(set.data(), Dx::Set);
  for (size_t i = 0; i < n; ++i) ASSERT_EQ(add[i], set[i]) << what << " [" << i << "]";
}

TEST(DenseBackward, SetModeIsAddOntoZero) {
  for (SimdLevel level : all_levels()) {
    set_simd_override(level);
    const std::string lv = "level " + std::to_string(int(level));
    for (int K : {7, 64, 65, 200})
      for (int N : {1, 9, 64, 100}) {  // K·N = 20,000 takes the Eigen dx path
        const int M = 29, r0 = 3, r1 = 26;
        const auto x = random_vec<float>(M * K, 21), W = random_vec<float>(K * N, 22), dy = random_vec<float>(M * N, 23);
        std::vector<float> dW(K * N), db(N);
        expect_set_is_add_onto_zero(lv + " linear K=" + std::to_string(K) + " N=" + std::to_string(N), size_t(M) * K,
                                    size_t(r0) * K, size_t(r1) * K, [&](float* dx, Dx mode) {
                                      linear_backward(dx, dW.data(), db.data(), dy.data(), x.data(), W.data(), M, K, N,
                                                      r0, r1, mode);
                                    });
      }
    for (int C : {7, 16, 64, 65, 1288}) {
      const int M = 13, r0 = 1, r1 = 12;
      const auto x = random_vec<float>(M * C, 31, -2, 3), g = random_vec<float>(C, 32, 0.5, 1.5);
      const auto b = random_vec<float>(C, 33), dy = random_vec<float>(M * C, 34);
      std::vector<float> y(M * C), mean(M), rstd(M), dg(C), dbeta(C);
      layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M);
      expect_set_is_add_onto_zero(lv + " layernorm C=" + std::to_string(C), size_t(M) * C, size_t(r0) * C,
                                  size_t(r1) * C, [&](float* dx, Dx mode) {
                                    layernorm_backward(dx, dg.data(), dbeta.data(), dy.data(), x.data(), mean.data(),
                                                       rstd.data(), g.data(), M, C, r0, r1, mode);
                                  });
    }
    for (int n : {1, 15, 16, 17, 64, 1001}) {
      const int off = 3, len = off + n + 2;
      const auto dy = random_vec<float>(len, 41), slope = random_vec<float>(len, 42, -0.2, 1.2);
      expect_set_is_add_onto_zero(lv + " gelu slope n=" + std::to_string(n), size_t(len), off, size_t(off + n),
                                  [&](float* dx, Dx mode) {
                                    gelu_backward_slope(dx, dy.data(), slope.data(), off, off + n, mode);
                                  });
    }
    clear_simd_override();
  }
}

}  // namespace
}  // namespace matgat::test

// ---- bf16 linear (AVX512-BF16 only) -------------------------------------------------------
namespace matgat::test {
namespace {

// Products of bf16-rounded inputs (8 significant bits, u = 2^-8) summed in fp32: each output is
// within (2u + u²)·Σ|a·b| of the exact sum, plus fp32's summation error (K·2^-24·Σ|a·b|)
constexpr double kBf16ProductBound = 8.0e-3;

// c (rows, cols) = Σ_t a(r, t)·b(t, c) in double, and bound (rows, cols) = its Σ|a·b|
void product_ref(std::vector<double>& c, std::vector<double>& bound, const std::vector<float>& a, int64_t lda_r,
                 int64_t lda_t, const std::vector<float>& b, int rows, int T, int cols) {
  c.assign(size_t(rows) * cols, 0.0), bound.assign(size_t(rows) * cols, 0.0);
  for (int r = 0; r < rows; ++r)
    for (int t = 0; t < T; ++t) {
      const double av = a[r * lda_r + t * lda_t];
      for (int n = 0; n < cols; ++n) {
        c[size_t(r) * cols + n] += av * b[size_t(t) * cols + n];
        bound[size_t(r) * cols + n] += std::abs(av * b[size_t(t) * cols + n]);
      }
    }
}

// |got - (start + ref)| <= kBf16ProductBound·bound + fp32 rounding of the start and the result
void expect_within_bf16(const std::vector<float>& got, const std::vector<double>& ref, const std::vector<double>& bound,
                        float start, const std::string& name) {
  ASSERT_EQ(got.size(), ref.size()) << name;
  for (size_t k = 0; k < got.size(); ++k) {
    const double want = start + ref[k];
    ASSERT_LE(std::abs(got[k] - want), kBf16ProductBound * bound[k] + 1e-6 * (std::abs(want) + std::abs(start)) + 1e-30)
        << name << "[" << k << "]: " << got[k] << " vs " << want << " (Σ|a·b| " << bound[k] << ")";
  }
}

float bf16_round(float v) {  // round to nearest even to 8 significant bits (finite values)
  uint32_t u;
  std::memcpy(&u, &v, 4);
  u = (u + 0x7FFFu + ((u >> 16) & 1u)) & 0xFFFF0000u;
  std::memcpy(&v, &u, 4);
  return v;
}
float bf16_word(uint32_t w, int half) {
  const uint32_t u = (half ? w >> 16 : w & 0xFFFFu) << 16;
  float v;
  std::memcpy(&v, &u, 4);
  return v;
}

TEST(LinearBf16, PackedWeightsAreTheRoundedPairs) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  for (int K : {1, 7, 64, 65})
    for (int N : {1, 7, 36, 64, 65, 128}) {
      const std::string tag = "K=" + std::to_string(K) + " N=" + std::to_string(N);
      const auto W = random_vec<float>(K * N, 71);
      const int ldp = (N + 15) / 16 * 16, ldt = (K + 15) / 16 * 16;
      ASSERT_EQ(linear_bf16_packed_words(K, N), int64_t((K + 1) / 2) * ldp) << tag;
      ASSERT_EQ(linear_bf16_packed_t_words(K, N), int64_t((N + 1) / 2) * ldt) << tag;
      std::vector<uint32_t> Wp(linear_bf16_packed_words(K, N), 0xDEADBEEFu), Wtp(linear_bf16_packed_t_words(K, N), 7u);
      linear_bf16_pack(Wp.data(), W.data(), K, N);
      linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
      const auto w = [&](int k, int n) { return k < K && n < N ? bf16_round(W[k * N + n]) : 0.f; };
      for (int p = 0; p < (K + 1) / 2; ++p)
        for (int n = 0; n < ldp; ++n) {
          ASSERT_EQ(bf16_word(Wp[p * ldp + n], 0), w(2 * p, n)) << tag << " Wp " << p << "," << n;
          ASSERT_EQ(bf16_word(Wp[p * ldp + n], 1), w(2 * p + 1, n)) << tag << " Wp " << p << "," << n;
        }
      for (int p = 0; p < (N + 1) / 2; ++p)
        for (int k = 0; k < ldt; ++k) {
          ASSERT_EQ(bf16_word(Wtp[p * ldt + k], 0), w(k, 2 * p)) << tag << " Wtp " << p << "," << k;
          ASSERT_EQ(bf16_word(Wtp[p * ldt + k], 1), w(k, 2 * p + 1)) << tag << " Wtp " << p << "," << k;
        }
    }
}

// Forward and backward against double products (the reference whose gradients
// Linear.FiniteDifferenceGradients checks) within the bf16 bound, at remainders in M (tile
// heights, odd rows of the dW pairs, more than one 128-row pair chunk), K and N (odd, masked
// vectors, more than one 64-column strip); both dx modes, dx / dW / db absent, a range off row 0.
TEST(LinearBf16, MatchesDoubleProductsWithinTheBf16Bound) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  for (int M : {1, 2, 5, 27, 243, 300})
    for (int K : {1, 7, 64, 65, 128})
      for (int N : {1, 7, 36, 64, 65, 128}) {
        const std::string tag = "M=" + std::to_string(M) + " K=" + std::to_string(K) + " N=" + std::to_string(N);
        const auto x = random_vec<float>(M * K, 81), W = random_vec<float>(K * N, 82, -0.3, 0.3);
        const auto b = random_vec<float>(N, 83), dy = random_vec<float>(M * N, 84, -0.01, 0.01);
        std::vector<uint32_t> Wp(linear_bf16_packed_words(K, N)), Wtp(linear_bf16_packed_t_words(K, N));
        linear_bf16_pack(Wp.data(), W.data(), K, N);
        linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
        const int r0 = M > 2 ? 1 : 0, r1 = M;  // rows [r0, r1)
        std::vector<double> ry, by, rdx, bdx, rdw, bdw;
        product_ref(ry, by, x, K, 1, W, M, K, N);
        std::vector<float> Wt(size_t(N) * K);
        for (int k = 0; k < K; ++k)
          for (int n = 0; n < N; ++n) Wt[size_t(n) * K + k] = W[size_t(k) * N + n];
        product_ref(rdx, bdx, dy, N, 1, Wt, M, N, K);
        // dW over rows [r0, r1): a(k, t) = x[r0 + t, k]
        const std::vector<float> xs(x.begin() + r0 * K, x.end()), dys(dy.begin() + r0 * N, dy.end());
        product_ref(rdw, bdw, xs, 1, K, dys, K, r1 - r0, N);
        for (int m = 0; m < M; ++m)
          for (int n = 0; n < N; ++n) ry[size_t(m) * N + n] += b[n];
        std::vector<float> y(size_t(M) * N, 0.f);
        linear_forward_bf16(y.data(), x.data(), Wp.data(), b.data(), M, K, N, 0, M);
        expect_within_bf16(y, ry, by, 0.f, "y " + tag);
        std::vector<float> y_nb(size_t(M) * N, 0.f);
        linear_forward_bf16(y_nb.data(), x.data(), Wp.data(), nullptr, M, K, N, 0, M);
        for (int m = 0; m < M; ++m)
          for (int n = 0; n < N; ++n) ry[size_t(m) * N + n] -= b[n];
        expect_within_bf16(y_nb, ry, by, 0.f, "y (no bias) " + tag);
        for (Dx mode : {Dx::Add, Dx::Set}) {
          const float start = mode == Dx::Add ? 0.5f : 0.f;
          std::vector<float> dx(size_t(M) * K, mode == Dx::Add ? 0.5f : -7.f), dW(size_t(K) * N, 0.25f), db(N, 1.f);
          linear_backward_bf16(dx.data(), dW.data(), db.data(), dy.data(), x.data(), Wtp.data(), M, K, N, r0, r1, mode);
          for (int i = 0; i < r0 * K; ++i) ASSERT_EQ(dx[i], mode == Dx::Add ? 0.5f : -7.f) << "dx outside " << tag;
          const std::vector<float> dx_rows(dx.begin() + r0 * K, dx.end());
          const std::vector<double> rdx_rows(rdx.begin() + r0 * K, rdx.end()), bdx_rows(bdx.begin() + r0 * K, bdx.end());
          expect_within_bf16(dx_rows, rdx_rows, bdx_rows, start, "dx " + tag);
          expect_within_bf16(dW, rdw, bdw, 0.25f, "dW " + tag);
          for (int n = 0; n < N; ++n) {  // db in fp32
            double s = 1.0, a = 1.0;
            for (int m = r0; m < r1; ++m) s += dy[size_t(m) * N + n], a += std::abs(dy[size_t(m) * N + n]);
            ASSERT_NEAR(db[n], s, 1e-6 * a) << "db " << tag;
          }
          // each gradient alone: the same bits as with the others
          std::vector<float> dx1(size_t(M) * K, mode == Dx::Add ? 0.5f : -7.f), dW1(size_t(K) * N, 0.25f), db1(N, 1.f);
          linear_backward_bf16(dx1.data(), nullptr, nullptr, dy.data(), x.data(), Wtp.data(), M, K, N, r0, r1, mode);
          linear_backward_bf16(nullptr, dW1.data(), nullptr, dy.data(), x.data(), nullptr, M, K, N, r0, r1);
          linear_backward_bf16(nullptr, nullptr, db1.data(), dy.data(), x.data(), nullptr, M, K, N, r0, r1);
          for (size_t i = r0 * K; i < dx.size(); ++i) ASSERT_EQ(dx1[i], dx[i]) << "dx alone " << tag;
          expect_bitwise(dW1, dW, "dW alone " + tag);
          expect_bitwise(db1, db, "db alone " + tag);
        }
      }
}

// Set gives the bits of Add onto zeros; forward and dx rows do not depend on the row split, dW and
// db on the split only through r0 (rows paired from r0 in 128-row chunks): a split on that grid
// gives the bits of one call, so the model's fixed chunks give the same bits at any thread count.
TEST(LinearBf16, SplitsAndSetModeAreBitIdentical) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  for (int N : {36, 64}) {
    const int M = 864, K = 64;
    const auto x = random_vec<float>(M * K, 91), W = random_vec<float>(K * N, 92), b = random_vec<float>(N, 93);
    const auto dy = random_vec<float>(M * N, 94);
    std::vector<uint32_t> Wp(linear_bf16_packed_words(K, N)), Wtp(linear_bf16_packed_t_words(K, N));
    linear_bf16_pack(Wp.data(), W.data(), K, N);
    linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
    std::vector<float> y1(M * N), y2(M * N), dx1(M * K, 0.f), dx2(M * K, 3.f), dW1(K * N), dW2(K * N), db1(N), db2(N);
    linear_forward_bf16(y1.data(), x.data(), Wp.data(), b.data(), M, K, N, 0, M);
    linear_forward_bf16(y2.data(), x.data(), Wp.data(), b.data(), M, K, N, 0, 431);
    linear_forward_bf16(y2.data(), x.data(), Wp.data(), b.data(), M, K, N, 431, M);
    expect_bitwise(y1, y2, "y");
    linear_backward_bf16(dx1.data(), dW1.data(), db1.data(), dy.data(), x.data(), Wtp.data(), M, K, N, 0, M);
    linear_backward_bf16(dx2.data(), dW2.data(), db2.data(), dy.data(), x.data(), Wtp.data(), M, K, N, 0, 256, Dx::Set);
    linear_backward_bf16(dx2.data(), dW2.data(), db2.data(), dy.data(), x.data(), Wtp.data(), M, K, N, 256, M, Dx::Set);
    expect_bitwise(dx1, dx2, "dx");
    expect_bitwise(dW1, dW2, "dW");
    std::vector<float> dx3(M * K, 0.f);
    linear_backward_bf16(dx3.data(), nullptr, nullptr, dy.data(), x.data(), Wtp.data(), M, K, N, 0, 431);
    linear_backward_bf16(dx3.data(), nullptr, nullptr, dy.data(), x.data(), Wtp.data(), M, K, N, 431, M);
    expect_bitwise(dx1, dx3, "dx split off the grid");
    AllocationScope scope;
    linear_forward_bf16(y1.data(), x.data(), Wp.data(), b.data(), M, K, N, 0, M);
    linear_backward_bf16(dx1.data(), dW1.data(), db1.data(), dy.data(), x.data(), Wtp.data(), M, K, N, 0, M);
    EXPECT_EQ(scope.count(), 0);
  }
}

// dW by bands (x pairs or dy pairs in registers, dW or dWᵀ rows in L1) gives the strips' bits. The same
// backward with x and dy swapped (K' = N, N' = K) computes dW' = dyᵀ·x = dWᵀ with each element's
// dot2 terms in the same order from the same value: for N = 64 < K it takes the strips (N' > 64), for
// the narrow layers (K = 64, N < 64: dWᵀ bands) the 64-wide bands. Row counts with odd rows, more than
// one pair chunk, more than one group (prefetched), a range off row 0 and a split on the chunk grid.
TEST(LinearBf16, DwBandsEqualTheStripsBitwise) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  const std::pair<int, int> shapes[] = {{64, 1}, {64, 7}, {64, 17}, {64, 36}, {64, 63}, {65, 64}, {100, 64}, {128, 64}};
  for (int M : {1, 2, 5, 27, 243, 300, 3101})
    for (const auto& [K, N] : shapes) {
      const std::string tag = "M=" + std::to_string(M) + " K=" + std::to_string(K) + " N=" + std::to_string(N);
      const auto x = random_vec<float>(M * K, 95), W = random_vec<float>(K * N, 96);
      const auto dy = random_vec<float>(M * N, 97, -0.01, 0.01), w0 = random_vec<float>(K * N, 98);
      const int r0 = M > 2 ? 1 : 0;
      std::vector<float> dW(w0), dWt(size_t(N) * K), db(N, 0.5f), db1(N, 0.5f);
      for (int k = 0; k < K; ++k)
        for (int n = 0; n < N; ++n) dWt[size_t(n) * K + k] = w0[size_t(k) * N + n];
      std::vector<uint32_t> Wtp(linear_bf16_packed_t_words(K, N));
      linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
      std::vector<float> dx(size_t(M) * K, 0.f);
      linear_backward_bf16(dx.data(), dW.data(), db.data(), dy.data(), x.data(), Wtp.data(), M, K, N, r0, M);
      linear_backward_bf16(nullptr, dWt.data(), nullptr, x.data(), dy.data(), nullptr, M, N, K, r0, M);
      for (int k = 0; k < K; ++k)
        for (int n = 0; n < N; ++n)
          ASSERT_EQ(dW[size_t(k) * N + n], dWt[size_t(n) * K + k]) << "dW " << tag << " at " << k << "," << n;
      // a split on the 128-row chunk grid from r0, and dW alone, give the same bits
      std::vector<float> dW1(w0);
      const int mid = std::min(M, r0 + 256);
      linear_backward_bf16(nullptr, dW1.data(), db1.data(), dy.data(), x.data(), nullptr, M, K, N, r0, mid);
      linear_backward_bf16(nullptr, dW1.data(), db1.data(), dy.data(), x.data(), nullptr, M, K, N, mid, M);
      expect_bitwise(dW1, dW, "dW split " + tag);
      expect_bitwise(db1, db, "db split " + tag);
    }
}

// The forward of widths with a short tail (N = 16·FV + 1-4, FV 1-2: the 8-row bands, the tail in 4 x 4
// lanes) gives the strips' bits: calls of fewer than 8 rows take the strips, so the rows one call at a
// time must equal one call over all of them; with and without bias, K with remainders.
TEST(LinearBf16, TailedForwardEqualsTheStripsBitwise) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  const int M = 43;
  for (int K : {1, 7, 64, 65, 128})
    for (int N : {17, 18, 20, 33, 36}) {
      const std::string tag = "K=" + std::to_string(K) + " N=" + std::to_string(N);
      const auto x = random_vec<float>(M * K, 99), W = random_vec<float>(K * N, 100), b = random_vec<float>(N, 101);
      std::vector<uint32_t> Wp(linear_bf16_packed_words(K, N));
      linear_bf16_pack(Wp.data(), W.data(), K, N);
      for (const float* bias : {b.data(), static_cast<const float*>(nullptr)}) {
        std::vector<float> y1(size_t(M) * N, -1.f), y2(size_t(M) * N, -2.f);
        linear_forward_bf16(y1.data(), x.data(), Wp.data(), bias, M, K, N, 0, M);
        for (int r = 0; r < M; ++r) linear_forward_bf16(y2.data(), x.data(), Wp.data(), bias, M, K, N, r, r + 1);
        expect_bitwise(y1, y2, std::string(bias ? "y " : "y (no bias) ") + tag);
      }
    }
}

// The 64-wide output's tile (compile-time strides: the forward at N = 64, dx at K = 64) gives the
// strips' bits: the first 64 columns of a 128-wide output (two tile<R, 4> strips) from the same x and
// the same first 64 columns of W (forward), or the same first 64 rows of W (dx, both modes).
TEST(LinearBf16, Tile64EqualsTheStripsBitwise) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  const int M = 43;
  for (int T : {1, 7, 36, 64, 65, 128}) {
    const std::string tag = "T=" + std::to_string(T);
    // forward: x (M, T), W (T, 128) and its first 64 columns
    const auto x = random_vec<float>(M * T, 102), W = random_vec<float>(T * 128, 103), b = random_vec<float>(128, 104);
    std::vector<float> W64(size_t(T) * 64);
    for (int k = 0; k < T; ++k)
      for (int n = 0; n < 64; ++n) W64[size_t(k) * 64 + n] = W[size_t(k) * 128 + n];
    std::vector<uint32_t> Wp(linear_bf16_packed_words(T, 128)), Wp64(linear_bf16_packed_words(T, 64));
    linear_bf16_pack(Wp.data(), W.data(), T, 128);
    linear_bf16_pack(Wp64.data(), W64.data(), T, 64);
    std::vector<float> y(size_t(M) * 128), y64(size_t(M) * 64);
    linear_forward_bf16(y.data(), x.data(), Wp.data(), b.data(), M, T, 128, 0, M);
    linear_forward_bf16(y64.data(), x.data(), Wp64.data(), b.data(), M, T, 64, 0, M);
    for (int m = 0; m < M; ++m)
      for (int n = 0; n < 64; ++n) ASSERT_EQ(y64[size_t(m) * 64 + n], y[size_t(m) * 128 + n]) << "y " << tag;
    // dx: dy (M, T), W (128, T) and its first 64 rows
    std::vector<uint32_t> Wtp(linear_bf16_packed_t_words(128, T)), Wtp64(linear_bf16_packed_t_words(64, T));
    linear_bf16_pack_t(Wtp.data(), W.data(), 128, T);
    linear_bf16_pack_t(Wtp64.data(), W.data(), 64, T);
    for (Dx mode : {Dx::Add, Dx::Set}) {
      std::vector<float> dx(size_t(M) * 128, 0.5f), dx64(size_t(M) * 64, 0.5f);
      linear_backward_bf16(dx.data(), nullptr, nullptr, x.data(), nullptr, Wtp.data(), M, 128, T, 0, M, mode);
      linear_backward_bf16(dx64.data(), nullptr, nullptr, x.data(), nullptr, Wtp64.data(), M, 64, T, 0, M, mode);
      for (int m = 0; m < M; ++m)
        for (int k = 0; k < 64; ++k) ASSERT_EQ(dx64[size_t(m) * 64 + k], dx[size_t(m) * 128 + k]) << "dx " << tag;
    }
  }
}

// The in-cache backward at K = 64 with dx and dW (calls of one group: dy's pairs and db's chunk sums
// from dx's bands, by sub-groups of 384 rows; N = 64: dW by the strips, N < 64 from 48 rows: the
// dWᵀ bands) gives the bits of its parts alone (dx alone: the bands; dW or db alone: the pair chunks
// or the dWᵀ bands converting dy themselves), both dx modes. Row counts over chunk and sub-group
// ends, odd, up to one whole group; ranges off row 0.
TEST(LinearBf16, FusedBackwardEqualsItsPartsBitwise) {
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 here";
  const int K = 64, M = 1540;
  for (int N : {64, 63, 36, 33, 18, 17, 5}) {
    const auto x = random_vec<float>(M * K, 105), W = random_vec<float>(K * N, 106);
    const auto dy = random_vec<float>(M * N, 107, -0.01, 0.01), w0 = random_vec<float>(K * N, 108);
    std::vector<uint32_t> Wtp(linear_bf16_packed_t_words(K, N));
    linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
    for (int r0 : {0, 1, 3})
      for (int rows : {1, 2, 5, 6, 127, 128, 129, 131, 255, 256, 300, 383, 384, 385, 864, 1201, 1536}) {
        const int r1 = r0 + rows;
        const std::string tag =
            "N=" + std::to_string(N) + " r0=" + std::to_string(r0) + " rows=" + std::to_string(rows);
        for (Dx mode : {Dx::Add, Dx::Set}) {
          std::vector<float> dx(size_t(M) * K, 0.5f), dW(w0), db(N, 0.25f);
          std::vector<float> dx1(dx), dW1(w0), db1(db);
          linear_backward_bf16(dx.data(), dW.data(), db.data(), dy.data(), x.data(), Wtp.data(), M, K, N, r0, r1, mode);
          linear_backward_bf16(dx1.data(), nullptr, nullptr, dy.data(), x.data(), Wtp.data(), M, K, N, r0, r1, mode);
          linear_backward_bf16(nullptr, dW1.data(), nullptr, dy.data(), x.data(), nullptr, M, K, N, r0, r1);
          linear_backward_bf16(nullptr, nullptr, db1.data(), dy.data(), x.data(), nullptr, M, K, N, r0, r1);
          expect_bitwise(dx1, dx, "dx " + tag);
          expect_bitwise(dW1, dW, "dW " + tag);
          expect_bitwise(db1, db, "db " + tag);
        }
        std::vector<float> dx(size_t(M) * K), dW(w0), dW1(w0);  // without db
        linear_backward_bf16(dx.data(), dW.data(), nullptr, dy.data(), x.data(), Wtp.data(), M, K, N, r0, r1);
        linear_backward_bf16(nullptr, dW1.data(), nullptr, dy.data(), x.data(), nullptr, M, K, N, r0, r1);
        expect_bitwise(dW1, dW, "dW (no db) " + tag);
      }
  }
}

// Without AVX512-BF16 (or under MATGAT_SIMD=avx2), and for K or N over kLinearBf16MaxDim, every
// entry point throws an Error that says why; nothing of the AVX-512 file runs.
TEST(LinearBf16, UnavailableOrTooWideSaysSo) {
  std::vector<float> x(64), W(64), y(64);
  std::vector<uint32_t> Wp(1024);
  const auto expect_message = [](const auto& call, const std::string& want) {
    try {
      call();
      ADD_FAILURE() << "no error, expected '" << want << "'";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(want), std::string::npos) << e.what();
    }
  };
  set_simd_override(SimdLevel::Avx2);
  EXPECT_FALSE(avx512_bf16_available());
  expect_message([&] { linear_bf16_pack(Wp.data(), W.data(), 8, 8); }, "linear_bf16_pack: AVX512-BF16 is not available");
  expect_message([&] { linear_forward_bf16(y.data(), x.data(), Wp.data(), nullptr, 8, 8, 8, 0, 8); },
                 "linear_forward_bf16: AVX512-BF16 is not available");
  expect_message([&] { linear_backward_bf16(y.data(), nullptr, nullptr, y.data(), x.data(), Wp.data(), 8, 8, 8, 0, 8); },
                 "linear_backward_bf16: AVX512-BF16 is not available");
  clear_simd_override();
  if (!avx512_bf16_available()) return;
  expect_message([&] { linear_forward_bf16(y.data(), x.data(), Wp.data(), nullptr, 1, 129, 8, 0, 1); },
                 "K and N must be in [1, 128]");
  expect_message([&] { linear_bf16_pack_t(Wp.data(), W.data(), 8, 129); }, "K and N must be in [1, 128]");
}

}  // namespace
}  // namespace matgat::test
