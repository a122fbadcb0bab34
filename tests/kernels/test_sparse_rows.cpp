// Sparse rows (kernels/sparse_rows.h): compression against the plain reference, and the folded
// layernorm -> linear forward and its weight-gradient product against LN then linear in double.
#include "kernels/sparse_rows.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "core/cpu.h"
#include "kernels/dense.h"
#include "kernels/ref/dense_ref.h"
#include "kernels/ref/sparse_rows_ref.h"
#include "kernel_test_util.h"

namespace matgat::test {
namespace {

// (n, K) rows with about `density` of their entries nonzero, row r of the first rows emptier:
// row 0 all zeros, row 1 one entry, so empty and single-entry rows are always covered
std::vector<float> sparse_matrix(int n, int K, double density, uint32_t seed) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0), v(-2.0, 2.0);
  std::vector<float> x(size_t(n) * K, 0.0f);
  for (int r = 0; r < n; ++r)
    for (int k = 0; k < K; ++k)
      if (r != 0 && (r == 1 ? k == K / 2 : u(gen) < density)) x[size_t(r) * K + k] = float(v(gen));
  return x;
}

// (n, K) rows whose nonzeros cluster: row r % 5 == 2 only in the first 40 columns, == 3 only in
// the last 40, == 4 in one run of 41-column unit blocks (5 set of each, as MAT's unit features),
// else i.i.d. at `density`; rows 0 and 1 as sparse_matrix's (empty, one entry)
std::vector<float> clustered_matrix(int n, int K, double density, uint32_t seed) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0), v(-2.0, 2.0);
  std::vector<float> x(size_t(n) * K, 0.0f);
  for (int r = 1; r < n; ++r)
    for (int k = 0; k < K; ++k) {
      bool set = r == 1 ? k == K / 2 : u(gen) < density;
      if (r > 1 && r % 5 == 2) set = k < 40 && u(gen) < 0.5;
      if (r > 1 && r % 5 == 3) set = k >= K - 40 && u(gen) < 0.5;
      if (r > 1 && r % 5 == 4) set = k % 41 < 5;
      if (set) x[size_t(r) * K + k] = float(v(gen));
    }
  return x;
}

struct Compressed {
  std::vector<int32_t> row_ptr, col;
  std::vector<float> val;
  int64_t nnz = 0;
  SparseRows view(int n, int K) const { return SparseRows{row_ptr.data(), col.data(), val.data(), n, K}; }
};

// (the outputs get 32 guard entries past the capacity the header states for a known count,
// min(n·K, nnz + kCompressRowsSlack), which compress_rows must not touch)
Compressed compress(const std::vector<float>& x, int n, int K) {
  Compressed c;
  const size_t cap = size_t(std::min<int64_t>(int64_t(n) * K, ref::count_nonzeros(x.data(), n, K, nullptr) + kCompressRowsSlack));
  c.row_ptr.assign(size_t(n) + 1, -1);
  c.col.assign(cap + 32, -1);
  c.val.assign(cap + 32, -7.0f);
  c.nnz = compress_rows(c.row_ptr.data(), c.col.data(), c.val.data(), x.data(), n, K);
  for (size_t j = cap; j < c.col.size(); ++j) EXPECT_TRUE(c.col[j] == -1 && c.val[j] == -7.0f) << j;
  return c;
}

TEST(SparseRows, CompressMatchesReferenceWithRemainders) {
  for (SimdLevel level : simd_levels())
    for (int K : {1, 7, 8, 15, 16, 17, 63, 64, 65, 127, 128, 129, 370, 1288})
      for (double density : {0.0, 0.08, 0.5, 1.0, -1.0}) {
        const int n = 9;  // density -1: clustered_matrix's rows (whole 64-column steps of zeros)
        auto x = density < 0 ? clustered_matrix(n, K, 0.08, 3 + K) : sparse_matrix(n, K, density, 3 + K);
        x[size_t(2) * K] = -0.0f;  // negative zero is a zero
        if (K > 3) x[size_t(3) * K + 3] = std::numeric_limits<float>::quiet_NaN();  // NaN is kept
        set_simd_override(level);
        const Compressed c = compress(x, n, K);
        clear_simd_override();
        std::vector<int32_t> rp(n + 1), col(size_t(n) * K);
        std::vector<float> val(size_t(n) * K);
        const int64_t nnz = ref::compress_rows(rp.data(), col.data(), val.data(), x.data(), n, K);
        const std::string at = "K=" + std::to_string(K) + " density=" + std::to_string(density);
        ASSERT_EQ(c.nnz, nnz) << at;
        for (int r = 0; r <= n; ++r) ASSERT_EQ(c.row_ptr[r], rp[r]) << at << " row_ptr[" << r << "]";
        for (int64_t j = 0; j < nnz; ++j) {
          ASSERT_EQ(c.col[j], col[j]) << at << " col[" << j << "]";
          if (std::isnan(val[j]))
            ASSERT_TRUE(std::isnan(c.val[j])) << at;
          else
            ASSERT_EQ(c.val[j], val[j]) << at << " val[" << j << "]";
        }
        EXPECT_EQ(c.row_ptr[1], 0) << at;  // row 0 is empty
        int32_t widest = -1, widest_ref = -2;
        set_simd_override(level);
        const int64_t counted = count_nonzeros(x.data(), n, K, &widest);
        clear_simd_override();
        EXPECT_EQ(counted, ref::count_nonzeros(x.data(), n, K, &widest_ref)) << at;
        EXPECT_EQ(counted, nnz) << at;
        EXPECT_EQ(widest, widest_ref) << at;
        // the caps: at the totals the rows hold, the full result; one below either, -1
        set_simd_override(level);
        Compressed capped = c;
        const auto again = [&](int64_t max_nnz, int32_t max_row) {
          return compress_rows(capped.row_ptr.data(), capped.col.data(), capped.val.data(), x.data(), n, K, max_nnz,
                               max_row);
        };
        EXPECT_EQ(again(nnz, widest), nnz) << at;
        if (nnz > 0) {
          EXPECT_EQ(again(nnz - 1, widest), -1) << at;
          EXPECT_EQ(again(nnz, widest - 1), -1) << at;
        }
        clear_simd_override();
        if (nnz > 0) {
          EXPECT_EQ(ref::compress_rows(rp.data(), col.data(), val.data(), x.data(), n, K, nnz - 1), -1) << at;
          EXPECT_EQ(ref::compress_rows(rp.data(), col.data(), val.data(), x.data(), n, K, nnz, widest - 1), -1) << at;
        }
      }
}

// LN then linear in double: the oracle of the folded forward
void ln_linear_double(std::vector<double>& z, std::vector<double>& mean, std::vector<double>& rstd,
                      const std::vector<float>& x, const std::vector<float>& gamma, const std::vector<float>& beta,
                      const std::vector<float>& W, const std::vector<float>& b, int n, int K, int N) {
  std::vector<double> xd(x.begin(), x.end()), y(size_t(n) * K);
  const std::vector<double> gd(gamma.begin(), gamma.end()), bd(beta.begin(), beta.end());
  const std::vector<double> Wd(W.begin(), W.end()), bb(b.begin(), b.end());
  mean.resize(n), rstd.resize(n), z.resize(size_t(n) * N);
  ref::layernorm_forward(y.data(), mean.data(), rstd.data(), xd.data(), gd.data(), bd.data(), n, K, 0, n,
                         double(kLayerNormEps));
  ref::linear_forward(z.data(), y.data(), Wd.data(), bb.data(), n, K, N, 0, n);
}

// the folded vectors g = gamma^T W, c = beta^T W + b (in double, rounded)
void fold(std::vector<float>& g, std::vector<float>& c, const std::vector<float>& gamma, const std::vector<float>& beta,
          const std::vector<float>& W, const std::vector<float>& b, int K, int N) {
  g.resize(N), c.resize(N);
  for (int o = 0; o < N; ++o) {
    double sg = 0, sc = b[o];
    for (int k = 0; k < K; ++k) sg += double(gamma[k]) * W[size_t(k) * N + o], sc += double(beta[k]) * W[size_t(k) * N + o];
    g[o] = float(sg), c[o] = float(sc);
  }
}

TEST(SparseRows, FoldedLayerNormLinearMatchesLayerNormThenLinear) {
  for (SimdLevel level : simd_levels())
    for (int K : {5, 17, 370, 1288})
      for (int N : {7, 16, 64, 65, 130}) {
        const int n = 27;
        const auto x = sparse_matrix(n, K, 0.1, 11 + K);
        auto gamma = random_vec<float>(K, 12, 0.7, 1.3), beta = random_vec<float>(K, 13, -0.3, 0.3);
        const auto W = random_vec<float>(size_t(K) * N, 14), b = random_vec<float>(N, 15);
        std::vector<float> g, c;
        fold(g, c, gamma, beta, W, b, K, N);
        set_simd_override(level);
        const Compressed cx = compress(x, n, K);
        std::vector<float> mean(n), rstd(n), z(size_t(n) * N);
        sparse_rows_ln_stats(mean.data(), rstd.data(), cx.view(n, K));
        sparse_rows_ln_linear_forward(z.data(), cx.view(n, K), mean.data(), rstd.data(), gamma.data(), W.data(),
                                      g.data(), c.data(), N);
        clear_simd_override();
        std::vector<double> zd, md, rd;
        ln_linear_double(zd, md, rd, x, gamma, beta, W, b, n, K, N);
        const std::string at = "K=" + std::to_string(K) + " N=" + std::to_string(N);
        expect_close(mean, to<float>(md), 1e-5, "mean " + at);
        // row 0 is all zeros: rstd = 1/sqrt(eps), exact in both
        expect_close(rstd, to<float>(rd), 1e-5, "rstd " + at);
        expect_close(z, to<float>(zd), 2e-5, "z " + at);
      }
}

TEST(SparseRows, TransposedProductAccumulatesAsReference) {
  for (SimdLevel level : simd_levels())
    for (int K : {5, 370})
      for (int N : {7, 64, 65, 130}) {
        const int n = 40;
        const auto x = sparse_matrix(n, K, 0.2, 21 + N);
        const auto dy = random_vec<float>(size_t(n) * N, 22), s = random_vec<float>(n, 23, 0.5, 2.0);
        for (bool scaled : {false, true}) {
          std::vector<float> dW(size_t(K) * N, 0.25f);  // accumulates
          set_simd_override(level);
          const Compressed cx = compress(x, n, K);
          sparse_rows_tmatmul_acc(dW.data(), cx.view(n, K), scaled ? s.data() : nullptr, dy.data(), N);
          clear_simd_override();
          // dense double: 0.25 + sum_r x_rk s_r dy_rn
          std::vector<float> ref(size_t(K) * N);
          for (int k = 0; k < K; ++k)
            for (int o = 0; o < N; ++o) {
              double a = 0.25;
              for (int r = 0; r < n; ++r)
                a += double(x[size_t(r) * K + k]) * (scaled ? s[r] : 1.0) * dy[size_t(r) * N + o];
              ref[size_t(k) * N + o] = float(a);
            }
          expect_close(dW, ref, 1e-5, "dW K=" + std::to_string(K) + " N=" + std::to_string(N));
        }
      }
}

// The blocked products (K over the kernels' column block, rows over their row tile: K = 769 just
// past one block, 1288 and 1700 two and three; n = 300 over a 256-row tile) against the double
// oracles, and each row's result independent of how the rows are split into calls (bitwise: the
// model calls per chunk of rows and per thread shard).
TEST(SparseRows, BlockedProductsMatchOraclesAndAnyRowSplit) {
  for (SimdLevel level : simd_levels())
    for (int K : {769, 1288, 1700})
      for (int N : {7, 64, 130}) {
        const int n = 300;
        const auto x = clustered_matrix(n, K, 0.08, 41 + K);
        auto gamma = random_vec<float>(K, 42, 0.7, 1.3), beta = random_vec<float>(K, 43, -0.3, 0.3);
        const auto W = random_vec<float>(size_t(K) * N, 44), b = random_vec<float>(N, 45);
        const auto dy = random_vec<float>(size_t(n) * N, 46), s = random_vec<float>(n, 47, 0.5, 2.0);
        std::vector<float> g, c;
        fold(g, c, gamma, beta, W, b, K, N);
        const std::string at = "K=" + std::to_string(K) + " N=" + std::to_string(N);
        set_simd_override(level);
        const Compressed cx = compress(x, n, K);
        std::vector<float> mean(n), rstd(n), z(size_t(n) * N), dW(size_t(K) * N, 0.25f);
        sparse_rows_ln_stats(mean.data(), rstd.data(), cx.view(n, K));
        sparse_rows_ln_linear_forward(z.data(), cx.view(n, K), mean.data(), rstd.data(), gamma.data(), W.data(),
                                      g.data(), c.data(), N);
        sparse_rows_tmatmul_acc(dW.data(), cx.view(n, K), s.data(), dy.data(), N);
        // the same rows in calls of 17, 256, 27 rows
        std::vector<float> z2(size_t(n) * N), dW2(size_t(K) * N, 0.25f);
        const int calls[3] = {17, 256, 27};
        for (int r0 = 0, i = 0; r0 < n; ++i) {
          const int m = std::min(n - r0, calls[i % 3]);
          const SparseRows part{cx.row_ptr.data() + r0, cx.col.data(), cx.val.data(), m, K};
          sparse_rows_ln_linear_forward(z2.data() + size_t(r0) * N, part, mean.data() + r0, rstd.data() + r0,
                                        gamma.data(), W.data(), g.data(), c.data(), N);
          sparse_rows_tmatmul_acc(dW2.data(), part, s.data() + r0, dy.data() + size_t(r0) * N, N);
          r0 += m;
        }
        clear_simd_override();
        std::vector<double> zd, md, rd;
        ln_linear_double(zd, md, rd, x, gamma, beta, W, b, n, K, N);
        expect_close(z, to<float>(zd), 2e-5, "z " + at);
        std::vector<float> ref(size_t(K) * N);
        for (int k = 0; k < K; ++k)
          for (int o = 0; o < N; ++o) {
            double a = 0.25;
            for (int r = 0; r < n; ++r) a += double(x[size_t(r) * K + k]) * s[r] * dy[size_t(r) * N + o];
            ref[size_t(k) * N + o] = float(a);
          }
        expect_close(dW, ref, 1e-5, "dW " + at);
        for (size_t i = 0; i < z.size(); ++i) ASSERT_EQ(z[i], z2[i]) << "z split " << at << " at " << i;
        for (size_t i = 0; i < dW.size(); ++i) ASSERT_EQ(dW[i], dW2[i]) << "dW split " << at << " at " << i;
      }
}

// The product's gradient through the folded form: with g and c held, d sum(w * z) / dW =
// diag(gamma)·Σ_r x_rᵀ(rstd_r·w_r), the transposed product scaled by gamma (as the model folds
// it); the double references against finite differences.
TEST(SparseRows, FiniteDifferenceWeightGradient) {
  const int n = 6, K = 9, N = 5;
  const auto xf = sparse_matrix(n, K, 0.3, 31);
  std::vector<int32_t> rp(n + 1), col(size_t(n) * K);
  std::vector<double> val(size_t(n) * K), mean(n), rstd(n);
  const std::vector<double> x(xf.begin(), xf.end());
  ref::compress_rows(rp.data(), col.data(), val.data(), x.data(), n, K);
  ref::sparse_rows_ln_stats(mean.data(), rstd.data(), rp.data(), val.data(), n, K, 1e-5);
  auto W = random_vec<double>(size_t(K) * N, 32);
  const auto gamma = random_vec<double>(K, 36, 0.5, 1.5);
  const auto g = random_vec<double>(N, 33), c = random_vec<double>(N, 34), w = random_vec<double>(size_t(n) * N, 35);
  auto loss = [&] {
    std::vector<double> z(size_t(n) * N);
    ref::sparse_rows_ln_linear_forward(z.data(), rp.data(), col.data(), val.data(), n, mean.data(), rstd.data(),
                                       gamma.data(), W.data(), g.data(), c.data(), N);
    return weighted_sum(z, w);
  };
  std::vector<double> dW(size_t(K) * N, 0.0);
  ref::sparse_rows_tmatmul_acc(dW.data(), rp.data(), col.data(), val.data(), n, rstd.data(), w.data(), N);
  for (int k = 0; k < K; ++k)
    for (int o = 0; o < N; ++o) dW[size_t(k) * N + o] *= gamma[k];
  fd_check(W, dW, loss, "dW");
}

}  // namespace
}  // namespace matgat::test
