// Graph attention: finite differences of the whole layer (dh, dW, da_l, da_r) on the double
// reference, SIMD vs reference at remainder sizes, GAT == dense attention on a complete graph,
// 1 vs 2 threads bit-identical, no allocation, scores far apart, env graphs around the AVX-512 H4
// forward's s_r window; the one-pass backward (gat_aggregate_backward) vs the reference and
// bitwise vs the two phases (1e-5 on AVX-512's H = 1 and H = 4 dense blocks), Set = Add onto zero,
// unclosed ranges rejected, the same envs at any row offset bitwise the same.
#include "kernels/gat.h"

#include <gmock/gmock.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "core/cpu.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "graph_util.h"
#include "kernels/attention.h"
#include "kernels/dense.h"
#include "kernels/ref/dense_ref.h"
#include "kernels/ref/gat_ref.h"
#include "kernel_test_util.h"
#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

// The whole layer in double: out = GAT(h; W, a_l, a_r)
struct GatLayerD {
  int N, Cin, H, F;
  bool mean;
  const TestGraph& g;
  std::vector<double> wh, sl, sr, alpha, out;
  GatLayerD(int n, int cin, int heads, int f, bool m, const TestGraph& graph)
      : N(n), Cin(cin), H(heads), F(f), mean(m), g(graph) {}
  int out_w() const { return mean ? F : H * F; }
  void forward(const std::vector<double>& h, const std::vector<double>& W, const std::vector<double>& al,
               const std::vector<double>& ar) {
    wh.assign(size_t(N) * H * F, 0);
    sl.assign(size_t(N) * H, 0);
    sr.assign(size_t(N) * H, 0);
    alpha.assign(std::max<size_t>(size_t(g.row_ptr[N]) * H, 1), 0);
    out.assign(size_t(N) * out_w(), 0);
    ref::linear_forward(wh.data(), h.data(), W.data(), static_cast<const double*>(nullptr), N, Cin, H * F, 0, N);
    ref::gat_scores(sl.data(), sr.data(), wh.data(), al.data(), ar.data(), H, F, 0, N);
    ref::gat_aggregate_forward(out.data(), alpha.data(), wh.data(), sl.data(), sr.data(), g.view(), H, F, mean, 0, N,
                               0.2);
  }
};

void check_gat_gradients(bool mean, int H, int F) {
  const int N = 7, Cin = 5;
  const TestGraph g = random_graph(N, {3, 1, 0, 2, 7, 4, 1}, 91);  // row 2 empty
  auto h = random_vec<double>(N * Cin, 92), W = random_vec<double>(Cin * H * F, 93);
  auto al = random_vec<double>(H * F, 94), ar = random_vec<double>(H * F, 95);
  GatLayerD L(N, Cin, H, F, mean, g);
  const auto w = random_vec<double>(size_t(N) * L.out_w(), 96);
  auto loss = [&] {
    L.forward(h, W, al, ar);
    return weighted_sum(L.out, w);
  };
  loss();
  std::vector<double> dpre(L.alpha.size()), dsl(N * H), dwh(L.wh.size(), 3.0), dal(H * F), dar(H * F),
      dh(h.size()), dW(W.size());
  // the composed phases as the one-pass backward's oracle has them (dwh written: Set)
  ref::gat_aggregate_backward(dwh.data(), dal.data(), dar.data(), dpre.data(), dsl.data(), w.data(), L.alpha.data(),
                              L.wh.data(), L.sl.data(), L.sr.data(), al.data(), ar.data(), g.view(), g.tview(), H, F,
                              mean, 0, N, /*set=*/true, 0.2);
  ref::linear_backward(dh.data(), dW.data(), static_cast<double*>(nullptr), dwh.data(), h.data(), W.data(), N, Cin,
                       H * F, 0, N);
  fd_check(h, dh, loss, "dh");
  fd_check(W, dW, loss, "dW");
  fd_check(al, dal, loss, "da_l");
  fd_check(ar, dar, loss, "da_r");
  for (int c = 0; c < L.out_w(); ++c) EXPECT_EQ(L.out[2 * L.out_w() + c], 0.0);  // empty row
}

TEST(Gat, FiniteDifferenceConcatOneHead) { check_gat_gradients(false, 1, 4); }
TEST(Gat, FiniteDifferenceConcatTwoHeads) { check_gat_gradients(false, 2, 3); }
TEST(Gat, FiniteDifferenceMeanThreeHeads) { check_gat_gradients(true, 3, 4); }

// Float buffers of one GAT aggregation problem
struct GatCase {
  const TestGraph& g;
  int H, F;
  bool mean;
  std::vector<float> wh, sl, sr, dout;
  GatCase(const TestGraph& graph, int heads, int f, bool m, uint32_t seed) : g(graph), H(heads), F(f), mean(m) {
    wh = random_vec<float>(size_t(g.n) * H * F, seed);
    sl = random_vec<float>(size_t(g.n) * H, seed + 1, -2, 2);
    sr = random_vec<float>(size_t(g.n) * H, seed + 2, -2, 2);
    dout = random_vec<float>(size_t(g.n) * (mean ? F : H * F), seed + 3);
  }
  size_t nnz() const { return std::max<size_t>(g.row_ptr[g.n], 1); }
  size_t out_size() const { return size_t(g.n) * (mean ? F : H * F); }
  GatHeads heads() const { return mean ? GatHeads::Mean : GatHeads::Concat; }
};

struct GatResult {
  std::vector<float> out, alpha, dpre, dsl, dwh, dal, dar;
};

GatResult run_fast(const GatCase& c, int32_t r0, int32_t r1, const std::vector<float>& al, const std::vector<float>& ar) {
  GatResult r{std::vector<float>(c.out_size()), std::vector<float>(c.nnz() * c.H), std::vector<float>(c.nnz() * c.H),
              std::vector<float>(size_t(c.g.n) * c.H), std::vector<float>(c.wh.size(), 0.5f),
              std::vector<float>(c.H * c.F), std::vector<float>(c.H * c.F)};
  gat_aggregate_forward(r.out.data(), r.alpha.data(), c.wh.data(), c.sl.data(), c.sr.data(), c.g.view(), c.H, c.F,
                        c.heads(), r0, r1);
  gat_aggregate_backward_rows(r.dpre.data(), r.dsl.data(), c.dout.data(), r.alpha.data(), c.wh.data(), c.sl.data(),
                              c.sr.data(), c.g.view(), c.H, c.F, c.heads(), r0, r1);
  gat_aggregate_backward_cols(r.dwh.data(), r.dal.data(), r.dar.data(), c.dout.data(), r.alpha.data(), r.dpre.data(),
                              r.dsl.data(), c.wh.data(), al.data(), ar.data(), c.g.tview(), c.H, c.F, c.heads(), r0, r1);
  return r;
}

// The reference in T (float, or double as the exact oracle), its outputs rounded to float
template <typename T = float>
GatResult run_ref(const GatCase& c, const std::vector<float>& al_f, const std::vector<float>& ar_f) {
  const int n = c.g.n;
  const auto in = [](const std::vector<float>& v) { return std::vector<T>(v.begin(), v.end()); };
  const std::vector<T> wh = in(c.wh), sl = in(c.sl), sr = in(c.sr), dout = in(c.dout), al = in(al_f), ar = in(ar_f);
  std::vector<T> out(c.out_size()), alpha(c.nnz() * c.H), dpre(c.nnz() * c.H), dsl(size_t(n) * c.H),
      dwh(c.wh.size(), T(0.5)), dal(c.H * c.F), dar(c.H * c.F);
  ref::gat_aggregate_forward(out.data(), alpha.data(), wh.data(), sl.data(), sr.data(), c.g.view(), c.H, c.F, c.mean, 0,
                             n, T(kGatNegativeSlope));
  ref::gat_aggregate_backward_rows(dpre.data(), dsl.data(), dout.data(), alpha.data(), wh.data(), sl.data(), sr.data(),
                                   c.g.view(), c.H, c.F, c.mean, 0, n, T(kGatNegativeSlope));
  ref::gat_aggregate_backward_cols(dwh.data(), dal.data(), dar.data(), dout.data(), alpha.data(), dpre.data(),
                                   dsl.data(), wh.data(), al.data(), ar.data(), c.g.tview(), c.H, c.F, c.mean, 0, n);
  const auto f = [](const std::vector<T>& v) { return std::vector<float>(v.begin(), v.end()); };
  return GatResult{f(out), f(alpha), f(dpre), f(dsl), f(dwh), f(dal), f(dar)};
}

// every buffer of got within 1e-5 of want
void expect_gat_close(const GatResult& got, const GatResult& want, const std::string& tag) {
  using Buf = std::vector<float> GatResult::*;
  const std::pair<Buf, const char*> parts[] = {{&GatResult::out, " out"},  {&GatResult::alpha, " alpha"},
                                               {&GatResult::dpre, " dpre"}, {&GatResult::dsl, " ds_l"},
                                               {&GatResult::dwh, " dwh"},   {&GatResult::dal, " da_l"},
                                               {&GatResult::dar, " da_r"}};
  for (const auto& [buf, name] : parts) expect_close(got.*buf, want.*buf, 1e-5, tag + name);
}

// run_fast at level against run_ref (expect_gat_close); the fast result
GatResult fast_matches_reference(const GatCase& c, SimdLevel level, const std::vector<float>& al,
                                 const std::vector<float>& ar, const std::string& tag, bool double_ref = false) {
  const GatResult want = double_ref ? run_ref<double>(c, al, ar) : run_ref(c, al, ar);
  set_simd_override(level);
  EXPECT_EQ(active_simd(), level);
  const GatResult got = run_fast(c, 0, c.g.n, al, ar);
  clear_simd_override();
  expect_gat_close(got, want, tag);
  return got;
}

TEST(Gat, SimdMatchesReferenceWithRemainders) {
  // rows of 0, 1, 2 and 27 neighbours; feature widths with remainders
  const TestGraph g = random_graph(40, {0, 1, 2, 27, 5}, 101);
  const std::vector<SimdLevel> levels = simd_levels();
  if (levels.empty()) GTEST_SKIP() << "no SIMD level to test (no AVX2 on this CPU, or MATGAT_SIMD=scalar)";
  for (SimdLevel level : levels)
    for (int H : {1, 2, 4})
      for (int F : {64, 65, 7, 16, 32})  // 16, 32, 64: concatenated heads as one wide vector
        for (bool mean : {false, true}) {
          const GatCase c(g, H, F, mean, 200 + F);
          const auto al = random_vec<float>(H * F, 7), ar = random_vec<float>(H * F, 8);
          const std::string tag = std::string(simd_name(level)) + " H=" + std::to_string(H) + " F=" +
                                  std::to_string(F) + (mean ? " mean" : " concat");
          const GatResult got = fast_matches_reference(c, level, al, ar, tag);
          for (int k = 0; k < (mean ? F : H * F); ++k) ASSERT_EQ(got.out[k], 0.f) << "empty row 0";
        }
}

// One node's s_r far above the rest (40, 150): rows with that neighbour have exps down to e^-40 /
// underflowing to 0 beside it, the others ordinary ones; within 1e-5 of the reference, forward
// and backward, at every level (the AVX-512 forward sums the exps in its edge loop, session 13).
TEST(Gat, ScoresFarApart) {
  const TestGraph g = random_graph(40, {0, 1, 2, 27, 14, 5}, 151);
  const std::vector<SimdLevel> levels = simd_levels();
  if (levels.empty()) GTEST_SKIP() << "no SIMD level to test (no AVX2 on this CPU, or MATGAT_SIMD=scalar)";
  for (float high : {40.f, 150.f})
    for (SimdLevel level : levels)
      for (int H : {1, 4}) {
        GatCase c(g, H, 64 / H, false, 500 + H);
        for (int h = 0; h < H; ++h) c.sr[size_t(5) * H + h] = high;  // node 5
        const auto al = random_vec<float>(64, 15), ar = random_vec<float>(64, 16);
        fast_matches_reference(c, level, al, ar,
                               std::string(simd_name(level)) + " H=" + std::to_string(H) + " s_r " +
                                   std::to_string(int(high)));
      }
}

// Env graphs around the AVX-512 H4 forward's s_r window (32 nodes, rows of 5 to 32 edges, 16 per
// permute): complete envs of 5, 16, 17, 31, 32 and 33 nodes (33: over the window, the loads' path)
// and 40-node envs at density 0.7 (rows spanning more or fewer than 32 nodes); the last env's
// window runs past the array. SIMD == reference at H = 4, F = 16, every level (H = 1 here would
// test ds_l's cancellation in complete rows, not the window: 5.6e-7 vs 4.6e-7 allowed). The
// reference runs in double: at A = 33 the float reference's own ds_l rounding differed by 1.1e-5
// relative between the Release and the sanitizer build (CI, session 16), the SIMD paths agreeing.
TEST(Gat, EnvWindowEdges) {
  const std::vector<SimdLevel> levels = simd_levels();
  if (levels.empty()) GTEST_SKIP() << "no SIMD level to test (no AVX2 on this CPU, or MATGAT_SIMD=scalar)";
  for (const auto& [A, density] : {std::pair{5, 1.0}, std::pair{16, 1.0}, std::pair{17, 1.0}, std::pair{31, 1.0},
                                   std::pair{32, 1.0}, std::pair{33, 1.0}, std::pair{40, 0.7}}) {
    const TestGraph g = block_graph(3, A, density, 160 + A);
    const GatCase c(g, 4, 16, false, 800 + A);
    const auto al = random_vec<float>(64, 19), ar = random_vec<float>(64, 20);
    for (SimdLevel level : levels)
      fast_matches_reference(c, level, al, ar, std::string(simd_name(level)) + " A=" + std::to_string(A) + " H=4",
                             /*double_ref=*/true);
  }
}

// Rows longer than the AVX2 row tile (H1: 256 edges, H4: 64) beside short and empty ones, at the
// model's shapes: SIMD == reference, and doing the later half of the rows before the earlier
// half gives the whole-range result bitwise (a row's tail vector may be stored whole only over
// later rows of the same call, never over another range's rows).
TEST(Gat, LongRowsAndRangeOrder) {
  const TestGraph g = random_graph(300, {0, 1, 300, 14, 70, 2, 27}, 131);
  const std::vector<SimdLevel> levels = simd_levels();
  if (levels.empty()) GTEST_SKIP() << "no SIMD level to test (no AVX2 on this CPU, or MATGAT_SIMD=scalar)";
  for (SimdLevel level : levels)
    for (int H : {1, 4}) {
      const GatCase c(g, H, 64 / H, false, 600 + H);
      const auto al = random_vec<float>(64, 13), ar = random_vec<float>(64, 14);
      const GatResult want = run_ref(c, al, ar);
      set_simd_override(level);
      const GatResult whole = run_fast(c, 0, g.n, al, ar);
      GatResult split = whole;
      std::fill(split.out.begin(), split.out.end(), 7.f), std::fill(split.alpha.begin(), split.alpha.end(), 7.f);
      std::fill(split.dpre.begin(), split.dpre.end(), 7.f), std::fill(split.dsl.begin(), split.dsl.end(), 7.f);
      std::fill(split.dwh.begin(), split.dwh.end(), 0.5f);
      const int32_t cut = 151;  // row 150 (14 neighbours) ends the first range; rows 149 (300), 151 (70) are long
      const int32_t ranges[2][2] = {{cut, g.n}, {0, cut}};
      for (const auto& r : ranges)
        gat_aggregate_forward(split.out.data(), split.alpha.data(), c.wh.data(), c.sl.data(), c.sr.data(), g.view(),
                              H, c.F, c.heads(), r[0], r[1]);
      for (const auto& r : ranges)
        gat_aggregate_backward_rows(split.dpre.data(), split.dsl.data(), c.dout.data(), split.alpha.data(),
                                    c.wh.data(), c.sl.data(), c.sr.data(), g.view(), H, c.F, c.heads(), r[0], r[1]);
      for (const auto& r : ranges)
        gat_aggregate_backward_cols(split.dwh.data(), nullptr, nullptr, c.dout.data(), split.alpha.data(),
                                    split.dpre.data(), split.dsl.data(), c.wh.data(), al.data(), ar.data(), g.tview(),
                                    H, c.F, c.heads(), r[0], r[1]);
      clear_simd_override();
      const std::string tag = std::string(simd_name(level)) + " H=" + std::to_string(H);
      expect_gat_close(whole, want, tag);
      expect_bitwise(split.out, whole.out, tag + " out, ranges reversed");
      expect_bitwise(split.alpha, whole.alpha, tag + " alpha, ranges reversed");
      expect_bitwise(split.dpre, whole.dpre, tag + " dpre, ranges reversed");
      expect_bitwise(split.dsl, whole.dsl, tag + " ds_l, ranges reversed");
      expect_bitwise(split.dwh, whole.dwh, tag + " dwh, ranges reversed");
    }
}

TEST(Gat, TwoThreadsBitIdenticalToOne) {
  const TestGraph g = block_graph(32, 27, 0.5, 111);
  for (int H : {1, 4}) {
    const GatCase c(g, H, 64 / H, false, 300);
    const auto al = random_vec<float>(64, 9), ar = random_vec<float>(64, 10);
    const GatResult one = run_fast(c, 0, g.n, al, ar);
    // two workers, each its own rows; attention-vector grads per worker reduced in a fixed order
    ThreadPool pool(2);
    GatResult two{std::vector<float>(c.out_size()), std::vector<float>(c.nnz() * H), std::vector<float>(c.nnz() * H),
                  std::vector<float>(size_t(g.n) * H), std::vector<float>(c.wh.size(), 0.5f),
                  std::vector<float>(64), std::vector<float>(64)};
    pool.parallel_for(g.n, [&](int, int64_t r0, int64_t r1) {
      gat_aggregate_forward(two.out.data(), two.alpha.data(), c.wh.data(), c.sl.data(), c.sr.data(), g.view(), H,
                            c.F, c.heads(), int32_t(r0), int32_t(r1));
    });
    pool.parallel_for(g.n, [&](int, int64_t r0, int64_t r1) {
      gat_aggregate_backward_rows(two.dpre.data(), two.dsl.data(), c.dout.data(), two.alpha.data(), c.wh.data(),
                                  c.sl.data(), c.sr.data(), g.view(), H, c.F, c.heads(), int32_t(r0), int32_t(r1));
    });
    pool.parallel_for(g.n, [&](int, int64_t r0, int64_t r1) {
      gat_aggregate_backward_cols(two.dwh.data(), nullptr, nullptr, c.dout.data(), two.alpha.data(), two.dpre.data(),
                                  two.dsl.data(), c.wh.data(), al.data(), ar.data(), g.tview(), H, c.F, c.heads(),
                                  int32_t(r0), int32_t(r1));
    });
    expect_bitwise(one.out, two.out, "out");
    expect_bitwise(one.alpha, two.alpha, "alpha");
    expect_bitwise(one.dpre, two.dpre, "dpre");
    expect_bitwise(one.dwh, two.dwh, "dwh");
  }
}

TEST(Gat, NoAllocation) {
  const TestGraph g = block_graph(8, 27, 0.5, 121);
  const GatCase c(g, 4, 16, false, 400);
  const auto al = random_vec<float>(64, 11), ar = random_vec<float>(64, 12);
  GatResult r = run_fast(c, 0, g.n, al, ar);
  // warm: the reference level's one-pass backward keeps per-thread scratch, allocated on first use
  gat_aggregate_backward(r.dwh.data(), r.dal.data(), r.dar.data(), c.dout.data(), r.alpha.data(), c.wh.data(),
                         c.sl.data(), c.sr.data(), al.data(), ar.data(), g.view(), g.tview(), 4, 16, c.heads(), 0, g.n,
                         Dx::Set);
  AllocationScope scope;
  gat_aggregate_forward(r.out.data(), r.alpha.data(), c.wh.data(), c.sl.data(), c.sr.data(), g.view(), 4, 16,
                        c.heads(), 0, g.n);
  gat_aggregate_backward_rows(r.dpre.data(), r.dsl.data(), c.dout.data(), r.alpha.data(), c.wh.data(), c.sl.data(),
                              c.sr.data(), g.view(), 4, 16, c.heads(), 0, g.n);
  gat_aggregate_backward_cols(r.dwh.data(), r.dal.data(), r.dar.data(), c.dout.data(), r.alpha.data(), r.dpre.data(),
                              r.dsl.data(), c.wh.data(), al.data(), ar.data(), g.tview(), 4, 16, c.heads(), 0, g.n);
  gat_aggregate_backward(r.dwh.data(), r.dal.data(), r.dar.data(), c.dout.data(), r.alpha.data(), c.wh.data(),
                         c.sl.data(), c.sr.data(), al.data(), ar.data(), g.view(), g.tview(), 4, 16, c.heads(), 0, g.n,
                         Dx::Set);
  EXPECT_EQ(scope.count(), 0);
}

// On a complete graph with all pre-activations positive (LeakyReLU = identity), GAT's additive
// score s_l[i] + s_r[j] is the dot product of q_i = √F·(s_l[i], 1, 0..) and k_j = (1, s_r[j], 0..),
// so GAT equals dense (non-causal) attention with v = Wh. (With negative scores the two forms
// differ by the LeakyReLU, which dot-product attention has no counterpart for.)
TEST(Gat, CompleteGraphEqualsDenseAttention) {
  const int E = 3, A = 27, F = 64, N = E * A;
  const TestGraph g = block_graph(E, A, 1.0, 131);
  ASSERT_EQ(g.row_ptr[N], E * A * A);
  const auto wh = random_vec<float>(size_t(N) * F, 132);
  const auto sl = random_vec<float>(N, 133, 0.1, 1.0), sr = random_vec<float>(N, 134, 0.1, 1.0);
  std::vector<float> out(size_t(N) * F), alpha(g.row_ptr[N]);
  gat_aggregate_forward(out.data(), alpha.data(), wh.data(), sl.data(), sr.data(), g.view(), 1, F, GatHeads::Concat, 0, N);
  std::vector<float> q(size_t(N) * F, 0.f), k(size_t(N) * F, 0.f), att(size_t(E) * A * A), dense(size_t(N) * F);
  for (int i = 0; i < N; ++i) {
    q[size_t(i) * F] = std::sqrt(float(F)) * sl[i], q[size_t(i) * F + 1] = std::sqrt(float(F));
    k[size_t(i) * F] = 1.f, k[size_t(i) * F + 1] = sr[i];
  }
  attention_forward(dense.data(), att.data(), q.data(), k.data(), wh.data(), E, A, 1, F, false, 0, E);
  expect_close(out, dense, 1e-5, "gat vs attention");
  for (int i = 0; i < N; ++i)
    for (int p = g.row_ptr[i]; p < g.row_ptr[i + 1]; ++p)
      ASSERT_NEAR(alpha[p], att[size_t(i) * A + g.col[p] % A], 1e-6);
}

// ---- the one-pass backward ----------------------------------------------------------------

// the graph of n nodes with edges rows[k] -> cols[k], and its transpose
TestGraph graph_of_edges(int32_t n, const std::vector<int32_t>& rows, const std::vector<int32_t>& cols) {
  TestGraph g;
  g.n = n;
  g.row_ptr.resize(g.n + 1);
  g.col.resize(std::max<size_t>(rows.size(), 1));
  CsrOut out{g.n, int32_t(g.col.size()), g.row_ptr.data(), g.col.data()};
  csr_from_edges(out, rows.data(), cols.data(), int32_t(rows.size()), g.n, g.n);
  g.t_row_ptr.resize(g.n + 1), g.t_col.resize(g.col.size()), g.perm.resize(g.col.size());
  CsrOut t{g.n, int32_t(g.t_col.size()), g.t_row_ptr.data(), g.t_col.data()};
  csr_transpose(t, g.perm.data(), g.view(), g.n);
  return g;
}

// E envs of A nodes; row i of an env gets degree[i % size] distinct random neighbours inside its
// env (0: an empty row); block-diagonal like the model's batches
TestGraph env_graph(int32_t E, int32_t A, const std::vector<int32_t>& degree, uint32_t seed) {
  std::mt19937 gen(seed);
  std::vector<int32_t> rows, cols;
  for (int32_t e = 0; e < E; ++e)
    for (int32_t i = 0; i < A; ++i) {
      std::vector<int32_t> all(A);
      for (int32_t j = 0; j < A; ++j) all[j] = e * A + j;
      std::shuffle(all.begin(), all.end(), gen);
      const int32_t d = std::min<int32_t>(degree[(e * A + i) % degree.size()], A);
      for (int32_t k = 0; k < d; ++k) rows.push_back(e * A + i), cols.push_back(all[k]);
    }
  return graph_of_edges(E * A, rows, cols);
}

// dwh (filled with `fill` first), da_l, da_r of the one-pass backward over the ranges in order
struct OnePass {
  std::vector<float> dwh, dal, dar;
};
OnePass run_one_pass(const GatCase& c, const std::vector<float>& alpha, const std::vector<float>& al,
                     const std::vector<float>& ar, Dx dx, float fill,
                     const std::vector<std::pair<int32_t, int32_t>>& ranges) {
  OnePass r{std::vector<float>(c.wh.size(), fill), std::vector<float>(al.size()), std::vector<float>(ar.size())};
  for (const auto& [r0, r1] : ranges)
    gat_aggregate_backward(r.dwh.data(), r.dal.data(), r.dar.data(), c.dout.data(), alpha.data(), c.wh.data(),
                           c.sl.data(), c.sr.data(), al.data(), ar.data(), c.g.view(), c.g.tview(), c.H, c.F,
                           c.heads(), r0, r1, dx);
  return r;
}

// At every level (the reference too), every shape: = the composed reference within 1e-5, and
// bitwise the level's two phases (rows then cols; dwh from 0.5), Set bitwise = Add onto zero
// (Set's dwh starts as NaN: it must not be read). AVX-512's H = 1, F = 64 and H = 4, F = 16 blocks
// of <= 32 nodes run on dense tiles, whose sums go in another order: there within 1e-5 of the two
// phases
TEST(GatOnePass, MatchesReferenceAndTheTwoPhases) {
  // 27-node envs (a block each), 3-node envs (joined into blocks of 24 rows, 3m's shape), and
  // 32- / 33-node envs (the largest dense block, the smallest that is not)
  for (const auto& [A, g] : {std::pair{27, env_graph(5, 27, {0, 1, 2, 27, 5, 14, 3}, 141)},
                             std::pair{3, env_graph(19, 3, {0, 1, 2, 3}, 142)},
                             std::pair{32, env_graph(3, 32, {0, 1, 2, 31, 5, 14, 3, 20}, 143)},
                             std::pair{33, env_graph(3, 33, {0, 1, 2, 32, 5, 14, 3, 20}, 144)}}) {
    std::vector<SimdLevel> levels = simd_levels();
    levels.insert(levels.begin(), SimdLevel::Scalar);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (SimdLevel level : levels)
      for (int H : {1, 2, 4})
        for (int F : {64, 65, 7, 16, 32})
          for (bool mean : {false, true}) {
            const GatCase c(g, H, F, mean, 700 + F);
            const auto al = random_vec<float>(H * F, 17), ar = random_vec<float>(H * F, 18);
            const GatResult want = run_ref(c, al, ar);
            set_simd_override(level);
            const GatResult two = run_fast(c, 0, g.n, al, ar);  // dwh from 0.5
            const OnePass add = run_one_pass(c, two.alpha, al, ar, Dx::Add, 0.5f, {{0, g.n}});
            const OnePass zero = run_one_pass(c, two.alpha, al, ar, Dx::Add, 0.f, {{0, g.n}});
            const OnePass set = run_one_pass(c, two.alpha, al, ar, Dx::Set, nan, {{0, g.n}});
            clear_simd_override();
            const std::string tag = std::string(simd_name(level)) + " H=" + std::to_string(H) + " F=" +
                                    std::to_string(F) + (mean ? " mean" : " concat");
            expect_close(add.dwh, want.dwh, 1e-5, tag + " dwh");
            expect_close(add.dal, want.dal, 1e-5, tag + " da_l");
            expect_close(add.dar, want.dar, 1e-5, tag + " da_r");
            const bool dense4 = H == 4 && F == 16 && A <= 32;  // blocks of <= 32 nodes
            if (level == SimdLevel::Avx512 && ((H == 1 && F == 64) || dense4) && !mean) {
              expect_close(add.dwh, two.dwh, 1e-5, tag + " dwh ~ two phases");
              expect_close(add.dal, two.dal, 1e-5, tag + " da_l ~ two phases");
              expect_close(add.dar, two.dar, 1e-5, tag + " da_r ~ two phases");
            } else {
              expect_bitwise(add.dwh, two.dwh, tag + " dwh = two phases");
              expect_bitwise(add.dal, two.dal, tag + " da_l = two phases");
              expect_bitwise(add.dar, two.dar, tag + " da_r = two phases");
            }
            expect_bitwise(set.dwh, zero.dwh, tag + " Set = Add onto zero");
            expect_bitwise(set.dal, zero.dal, tag + " Set da_l");
          }
  }
}

// Env-aligned ranges in reverse order and two threads give the whole range's dwh bitwise (27-node
// envs, a block each, and 3-node envs, joined into blocks the ranges cut; 20- and 11-node envs,
// whose joins would pass the AVX-512 dense tiles' 32 nodes, so a range's last env alone would run
// dense and the joined ones sparse, unless joins stop at 32); a block over the stack
// tile (one 300-node block of rows up to 300 edges) goes through the per-thread buffer and still
// matches the reference
TEST(GatOnePass, RangesThreadsAndBigBlocks) {
  for (const auto& [E, A] : {std::pair{32, 27}, std::pair{40, 3}, std::pair{24, 20}, std::pair{30, 11}}) {
    const TestGraph g = block_graph(E, A, A == 3 ? 0.7 : 0.5, 151);
    for (int H : {1, 4}) {
      const std::string tag = "A=" + std::to_string(A) + " H=" + std::to_string(H);
      const GatCase c(g, H, 64 / H, false, 800 + H);
      const auto al = random_vec<float>(64, 19), ar = random_vec<float>(64, 20);
      const GatResult two = run_fast(c, 0, g.n, al, ar);
      const OnePass whole = run_one_pass(c, two.alpha, al, ar, Dx::Set, 0.f, {{0, g.n}});
      const OnePass split =
          run_one_pass(c, two.alpha, al, ar, Dx::Set, 0.f, {{13 * A, g.n}, {5 * A, 13 * A}, {0, 5 * A}});
      expect_bitwise(split.dwh, whole.dwh, tag + " ranges reversed");
      std::vector<float> dwh2(c.wh.size(), 0.f);
      ThreadPool pool(2);
      pool.parallel_for(E, [&](int, int64_t s0, int64_t s1) {
        gat_aggregate_backward(dwh2.data(), nullptr, nullptr, c.dout.data(), two.alpha.data(), c.wh.data(),
                               c.sl.data(), c.sr.data(), al.data(), ar.data(), g.view(), g.tview(), H, c.F,
                               c.heads(), int32_t(s0 * A), int32_t(s1 * A), Dx::Set);
      });
      expect_bitwise(dwh2, whole.dwh, tag + " two threads");
    }
  }
  const TestGraph big = random_graph(300, {0, 1, 300, 14, 70, 2, 27}, 161);
  for (SimdLevel level : simd_levels())
    for (int H : {1, 4}) {
      ASSERT_GT(int64_t(big.row_ptr[big.n]) * H, kGatBlockTile);
      const GatCase c(big, H, 64 / H, false, 900 + H);
      const auto al = random_vec<float>(64, 21), ar = random_vec<float>(64, 22);
      const GatResult want = run_ref(c, al, ar);
      set_simd_override(level);
      const GatResult two = run_fast(c, 0, big.n, al, ar);
      const OnePass one = run_one_pass(c, two.alpha, al, ar, Dx::Add, 0.5f, {{0, big.n}});
      clear_simd_override();
      const std::string tag = std::string(simd_name(level)) + " big block H=" + std::to_string(H);
      expect_close(one.dwh, want.dwh, 1e-5, tag + " dwh");
      expect_bitwise(one.dwh, two.dwh, tag + " dwh = two phases");
      expect_bitwise(one.dal, two.dal, tag + " da_l = two phases");
    }
}

std::string one_pass_error(const TestGraph& g, int32_t r0, int32_t r1) {
  const GatCase c(g, 1, 64, false, 950);
  const auto al = random_vec<float>(64, 23), ar = random_vec<float>(64, 24);
  std::vector<float> alpha(c.nnz(), 0.1f), dwh(c.wh.size());
  try {
    gat_aggregate_backward(dwh.data(), nullptr, nullptr, c.dout.data(), alpha.data(), c.wh.data(), c.sl.data(),
                           c.sr.data(), al.data(), ar.data(), g.view(), g.tview(), 1, 64, c.heads(), r0, r1, Dx::Set);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

// A range cutting an env (or any range of a graph that is not block-diagonal there) is an error
// naming the row, at every level; env-aligned ranges are accepted
TEST(GatOnePass, RejectsRangesThatCutAnEnv) {
  const TestGraph g = block_graph(4, 27, 0.5, 171);
  std::vector<SimdLevel> levels = simd_levels();
  levels.insert(levels.begin(), SimdLevel::Scalar);
  for (SimdLevel level : levels) {
    set_simd_override(level);
    EXPECT_EQ(one_pass_error(g, 27, 81), "");
    EXPECT_THAT(one_pass_error(g, 0, 40), ::testing::HasSubstr("are not a union of env blocks: row "));
    EXPECT_THAT(one_pass_error(g, 30, 54), ::testing::HasSubstr("rows [30, 54)"));
    clear_simd_override();
  }
  // row 3 -> node 9 crosses the cut at 5; node 1 has an in-edge from row 6
  TestGraph x = env_graph(1, 10, {1}, 181);
  const std::vector<int32_t> rows = {0, 1, 3, 6}, cols = {0, 1, 9, 1};
  x.row_ptr.assign(11, 0), x.col.assign(4, 0);
  CsrOut out{10, 4, x.row_ptr.data(), x.col.data()};
  csr_from_edges(out, rows.data(), cols.data(), 4, 10, 10);
  x.t_row_ptr.assign(11, 0), x.t_col.assign(4, 0), x.perm.assign(4, 0);
  CsrOut t{10, 4, x.t_row_ptr.data(), x.t_col.data()};
  csr_transpose(t, x.perm.data(), x.view(), 10);
  EXPECT_THAT(one_pass_error(x, 2, 5), ::testing::HasSubstr("row 3 has neighbour 9 outside [2, 5)"));
  EXPECT_THAT(one_pass_error(x, 0, 5), ::testing::HasSubstr("row 1 has an in-edge from 6 outside [0, 5)"));
  EXPECT_EQ(one_pass_error(x, 0, 10), "");
}


// g behind k one-node envs (a self-loop each): its rows and edge ids shifted by k
TestGraph shifted_graph(const TestGraph& g, int32_t k) {
  std::vector<int32_t> rows, cols;
  for (int32_t i = 0; i < k; ++i) rows.push_back(i), cols.push_back(i);
  for (int32_t i = 0; i < g.n; ++i)
    for (int32_t p = g.row_ptr[i]; p < g.row_ptr[i + 1]; ++p) rows.push_back(k + i), cols.push_back(k + g.col[p]);
  return graph_of_edges(g.n + k, rows, cols);
}

// What one GAT layer's kernels give for the envs of [k, n): out, alpha (the envs' edges), dwh
// (Set) and da_l / da_r of the one pass over the whole range, and dwh, da_l, da_r of one call per
// env (envs of A rows from k: per_env[e])
struct EnvRun {
  std::vector<float> out, alpha, dwh, dal, dar;
  std::vector<OnePass> per_env;
};
EnvRun run_envs(const GatCase& c, int32_t k, int32_t A, const std::vector<float>& al, const std::vector<float>& ar) {
  const int32_t n = c.g.n, e0 = c.g.row_ptr[k];
  const size_t rowf = size_t(c.H) * c.F, outf = c.out_size() / size_t(n);
  std::vector<float> out(c.out_size()), alpha(c.nnz() * c.H);
  gat_aggregate_forward(out.data(), alpha.data(), c.wh.data(), c.sl.data(), c.sr.data(), c.g.view(), c.H, c.F,
                        c.heads(), k, n);
  const OnePass all = run_one_pass(c, alpha, al, ar, Dx::Set, 0.f, {{k, n}});
  EnvRun r{{out.begin() + k * outf, out.end()},
           {alpha.begin() + size_t(e0) * c.H, alpha.begin() + size_t(c.g.row_ptr[n]) * c.H},
           {all.dwh.begin() + k * rowf, all.dwh.end()},
           all.dal,
           all.dar,
           {}};
  for (int32_t b = k; b < n; b += A) {
    OnePass one = run_one_pass(c, alpha, al, ar, Dx::Set, 0.f, {{b, b + A}});
    one.dwh = std::vector<float>(one.dwh.begin() + b * rowf, one.dwh.begin() + (b + A) * rowf);
    r.per_env.push_back(std::move(one));
  }
  return r;
}

// The same envs at another row offset (behind 1 to 31 one-node envs: the model's fused pass runs
// each chunk on rows shifted to its shard's first chunk) give the same bits, at every level, H = 1
// and 4 (the AVX-512 dense tiles: a source's lane is its node index mod 32; and two shapes off the
// tiles), sight and complete graphs, envs of 3 and 6 (joined into blocks), 27, 32 (one dense
// block) and 40 nodes (sparse): out, alpha, dwh, da_l and da_r of the whole range and per env
TEST(GatOnePass, EnvsAtAnyRowOffsetGiveTheSameBits) {
  std::vector<SimdLevel> levels = simd_levels();
  levels.insert(levels.begin(), SimdLevel::Scalar);
  struct Shape {
    int H, F;
    bool mean;
  };
  for (const auto& [E, A] : {std::pair{19, 3}, std::pair{11, 6}, std::pair{3, 27}, std::pair{3, 32}, std::pair{2, 40}})
    for (double density : {0.5, 1.0}) {
      const TestGraph g = block_graph(E, A, density, 191 + A);
      for (const auto [H, F, mean] : {Shape{1, 64, false}, Shape{4, 16, false}, Shape{2, 32, false}, Shape{4, 16, true}}) {
        const GatCase c0(g, H, F, mean, 960 + A);
        const auto al = random_vec<float>(H * F, 25), ar = random_vec<float>(H * F, 26);
        for (SimdLevel level : levels) {
          set_simd_override(level);
          const EnvRun want = run_envs(c0, 0, A, al, ar);
          for (int32_t k : {1, 5, 13, 16, 17, 31}) {
            const TestGraph gk = shifted_graph(g, k);
            GatCase ck(gk, H, F, mean, 970 + k);  // rows [0, k) random, the envs' rows c0's
            std::copy(c0.wh.begin(), c0.wh.end(), ck.wh.begin() + size_t(k) * H * F);
            std::copy(c0.dout.begin(), c0.dout.end(), ck.dout.begin() + size_t(k) * (mean ? F : H * F));
            std::copy(c0.sl.begin(), c0.sl.end(), ck.sl.begin() + size_t(k) * H);
            std::copy(c0.sr.begin(), c0.sr.end(), ck.sr.begin() + size_t(k) * H);
            const EnvRun got = run_envs(ck, k, A, al, ar);
            const std::string tag = std::string(simd_name(level)) + " A=" + std::to_string(A) + " density " +
                                    std::to_string(density) + " H=" + std::to_string(H) + " F=" + std::to_string(F) +
                                    (mean ? " mean" : "") + " at row " + std::to_string(k);
            expect_bitwise(got.out, want.out, tag + " out");
            expect_bitwise(got.alpha, want.alpha, tag + " alpha");
            expect_bitwise(got.dwh, want.dwh, tag + " dwh");
            expect_bitwise(got.dal, want.dal, tag + " da_l");
            expect_bitwise(got.dar, want.dar, tag + " da_r");
            for (int32_t e = 0; e < E; ++e) {
              const std::string at = tag + " env " + std::to_string(e);
              expect_bitwise(got.per_env[e].dwh, want.per_env[e].dwh, at + " dwh");
              expect_bitwise(got.per_env[e].dal, want.per_env[e].dal, at + " da_l");
              expect_bitwise(got.per_env[e].dar, want.per_env[e].dar, at + " da_r");
            }
          }
          clear_simd_override();
        }
      }
    }
}

}  // namespace
}  // namespace matgat::test
