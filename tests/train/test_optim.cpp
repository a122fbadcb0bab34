// Gradient clipping, Adam against torch's formula, the finite guard and minibatch permutations.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include "core/rng.h"
#include "core/thread_pool.h"
#include "kernels/sparse_rows.h"
#include "train/optim.h"
#include "train/rollout_buffer.h"

namespace matgat {
namespace {

TEST(GradClip, ScalesOnlyAboveTheLimit) {
  std::vector<float> g = {3, 4};
  EXPECT_NEAR(clip_grad_norm(g, 10.0), 5.0, 1e-9);
  EXPECT_EQ(g[0], 3.f);
  EXPECT_NEAR(clip_grad_norm(g, 1.0), 5.0, 1e-9);
  EXPECT_NEAR(g[0], 3.0 / (5 + 1e-6), 1e-6);
  EXPECT_NEAR(global_grad_norm(g), 1.0, 1e-5);
}

TEST(Adam, MatchesTorchFormulaOverSteps) {
  Adam opt;
  opt.lr = 0.1f;
  opt.init(2);
  std::vector<float> p = {1.f, -2.f};
  double m[2] = {0, 0}, v[2] = {0, 0}, q[2] = {1, -2};
  const float grads[3][2] = {{0.5f, -1.f}, {0.2f, 0.3f}, {-0.4f, 0.f}};
  for (int s = 0; s < 3; ++s) {
    std::vector<float> g(grads[s], grads[s] + 2);
    opt.step(p, g);
    for (int i = 0; i < 2; ++i) {
      m[i] = 0.9 * m[i] + 0.1 * g[i];
      v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
      const double bc1 = 1 - std::pow(0.9, s + 1), bc2 = 1 - std::pow(0.999, s + 1);
      q[i] -= 0.1 / bc1 * m[i] / (std::sqrt(v[i]) / std::sqrt(bc2) + 1e-5);
      EXPECT_NEAR(p[i], q[i], 1e-5) << "step " << s << " i " << i;
    }
  }
  EXPECT_EQ(opt.steps(), 3);
  // a zero gradient on a fresh coordinate leaves it unchanged (untrained tensors)
  Adam z;
  z.init(1);
  std::vector<float> pz = {0.7f}, gz = {0.f};
  z.step(pz, gz);
  EXPECT_EQ(pz[0], 0.7f);
}

TEST(FiniteGuard, NamesTheTensorAndIndex) {
  std::vector<ParamTensor> t = {{"encoder.w", 0, 3, {3}, true}, {"decoder.head.b", 3, 2, {2}, true}};
  std::vector<float> x = {1, 2, 3, 4, 5};
  EXPECT_EQ(non_finite_tensor(x, t), "");
  x[4] = std::nanf("");
  EXPECT_EQ(non_finite_tensor(x, t).rfind("decoder.head.b[1]", 0), 0u);
  x[1] = INFINITY;
  EXPECT_EQ(non_finite_tensor(x, t).rfind("encoder.w[1]", 0), 0u);
  EXPECT_EQ(first_non_finite(x), 1);
}

TEST(Minibatch, PermutationIsAPermutationAndDeterministic) {
  std::vector<int32_t> a(100), b(100), c(100);
  minibatch_permutation(7, 3, 0, a.data(), 100);
  minibatch_permutation(7, 3, 0, b.data(), 100);
  minibatch_permutation(7, 4, 0, c.data(), 100);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  std::vector<int32_t> s = a;
  std::sort(s.begin(), s.end());
  for (int i = 0; i < 100; ++i) EXPECT_EQ(s[i], i);
}

TEST(RolloutBuffer, SlotsAndGatherRemapGraph) {
  RolloutShape sh{2, 3, 2, 4, 5, true, true};
  RolloutBuffer buf(sh);
  // the env writes slot t+1 through step_out(t)
  for (int t = 0; t <= 2; ++t) {
    StepOut o = t == 0 ? buf.reset_out() : buf.step_out(t - 1);
    ASSERT_EQ(o.obs, buf.obs(t));
    for (int n = 0; n < 6; ++n) {
      for (int k = 0; k < 4; ++k) o.obs[n * 4 + k] = static_cast<float>(100 * t + 10 * n + k);
      for (int k = 0; k < 5; ++k) o.avail[n * 5 + k] = static_cast<uint8_t>((n + k + t) % 2);
    }
    // graph: each env's two agents see each other at even t, only themselves at odd t
    int32_t nnz = 0;
    o.graph.row_ptr[0] = 0;
    for (int n = 0; n < 6; ++n) {
      const int e = n / 2;
      if (t % 2 == 0) o.graph.col_idx[nnz++] = e * 2, o.graph.col_idx[nnz++] = e * 2 + 1;
      else o.graph.col_idx[nnz++] = n;
      o.graph.row_ptr[n + 1] = nnz;
    }
  }
  for (int t = 0; t < 2; ++t) {
    ActOut a = buf.act_out(t);
    for (int n = 0; n < 6; ++n) a.actions[n] = t * 6 + n, a.logp[n] = -0.1f * n, a.value[n] = 0.5f * n;
  }
  Minibatch mb(sh, 4);
  const int32_t idx[2] = {5, 0};  // (t=1, e=2) then (t=0, e=0)
  mb.gather(buf, idx, 2);
  EXPECT_EQ(mb.obs[0], 100 + 10 * 4);  // t 1, node 4
  EXPECT_EQ(mb.actions[1], 6 + 5);
  EXPECT_EQ(mb.actions[2], 0);
  const EvalIn in = mb.eval_in();
  ASSERT_EQ(in.graph.n_rows, 4);
  // sample 0 (odd t: self loops), sample 1 (even t: pair)
  EXPECT_EQ(in.graph.nnz, 2 + 4);
  EXPECT_EQ(in.graph.col_idx[0], 0);
  EXPECT_EQ(in.graph.col_idx[1], 1);
  EXPECT_EQ(in.graph.col_idx[2], 2);
  EXPECT_EQ(in.graph.col_idx[3], 3);
  EXPECT_EQ(in.graph.row_ptr[4], 6);
  // carry: slot T becomes slot 0
  buf.carry_last_slot();
  EXPECT_EQ(buf.obs(0)[0], 200.f);
  EXPECT_EQ(buf.graph(0).nnz, 12);
}

// The dense rows (B*A, O) of a minibatch's nonzeros (EvalIn::obs_rows).
std::vector<float> expand_minibatch_rows(const EvalIn& in, int32_t O) {
  const SparseRows& r = in.obs_rows;
  std::vector<float> d(static_cast<size_t>(r.n) * O, 0.0f);
  for (int32_t i = 0; i < r.n; ++i)
    for (int32_t k = r.row_ptr[i]; k < r.row_ptr[i + 1]; ++k) d[static_cast<size_t>(i) * O + r.col[k]] = r.val[k];
  return d;
}

// A buffer whose slots keep the env's nonzeros form (StepOut::obs_rows) gives the same dense rows
// as one that keeps them dense: dense_obs(t), minibatch gathers (which keep the nonzeros: the
// same entries, columns ascending, on the pool as serially) and the carried slot.
TEST(RolloutBuffer, ObsRowsSlotsGiveTheDenseRows) {
  RolloutShape dense_sh{3, 4, 3, 37, 5, true, false};
  RolloutShape rows_sh = dense_sh;
  rows_sh.obs_cap = (3 * 37 + 15) / 16 * 16;  // obs_env_cap of rows that may be full
  RolloutBuffer dense(dense_sh), rows(rows_sh);
  Rng rng(5, 6);
  const int EA = dense_sh.E * dense_sh.A, A = dense_sh.A, O = dense_sh.O;
  std::vector<float> x(static_cast<size_t>(EA) * O);
  for (int t = 0; t <= dense_sh.T; ++t) {
    // ~20% nonzeros, env 1's rows all zero at t = 1, env 2's agent 0 a full row
    for (size_t i = 0; i < x.size(); ++i) x[i] = rng.below(5) == 0 ? rng.uniform(-1.0f, 1.0f) : 0.0f;
    if (t == 1) std::fill(x.begin() + A * O, x.begin() + 2 * A * O, 0.0f);
    for (int k = 0; k < O; ++k) x[static_cast<size_t>(2 * A * O + k)] = 1.0f + k;
    StepOut d = t == 0 ? dense.reset_out() : dense.step_out(t - 1);
    StepOut r = t == 0 ? rows.reset_out() : rows.step_out(t - 1);
    ASSERT_EQ(r.obs, nullptr);
    ASSERT_NE(r.obs_rows.row_ptr, nullptr);
    std::copy(x.begin(), x.end(), d.obs);
    for (int e = 0; e < dense_sh.E; ++e)
      compress_rows(r.obs_rows.row_ptr + e * (A + 1), r.obs_rows.col + e * rows_sh.obs_cap, r.obs_rows.val + e * rows_sh.obs_cap,
                    x.data() + static_cast<size_t>(e) * A * O, A, O);
  }
  for (int t = 0; t <= dense_sh.T; ++t)
    EXPECT_TRUE(std::equal(dense.obs(t), dense.obs(t) + EA * O, rows.dense_obs(t))) << "slot " << t;
  EXPECT_DEATH(rows.obs(0), "nonzeros form");
  const int32_t idx[4] = {11, 1, 4, 6};  // (t, e) = (2, 3), (0, 1), (1, 0), (1, 2)
  Minibatch md(dense_sh, 4), mr(rows_sh, 4), mp(rows_sh, 4);
  md.gather(dense, idx, 4);
  mr.gather(rows, idx, 4);
  ThreadPool pool(2);
  mp.gather(rows, idx, 4, &pool);
  const EvalIn ed = md.eval_in(), er = mr.eval_in(), ep = mp.eval_in();
  ASSERT_NE(ed.obs, nullptr);
  ASSERT_EQ(ed.obs_rows.row_ptr, nullptr);
  ASSERT_EQ(er.obs, nullptr);
  ASSERT_EQ(er.obs_rows.n, 4 * A);
  ASSERT_EQ(er.obs_rows.K, O);
  EXPECT_EQ(er.obs_rows.row_ptr[0], 0);
  const std::vector<float> x_rows = expand_minibatch_rows(er, O);
  EXPECT_TRUE(std::equal(md.obs.data(), md.obs.data() + md.obs.size(), x_rows.data()));
  // exactly compress_rows of the dense minibatch, and the same on the pool
  std::vector<int32_t> rp(4 * A + 1), col(md.obs.size());
  std::vector<float> val(md.obs.size());
  const int64_t nnz = compress_rows(rp.data(), col.data(), val.data(), md.obs.data(), 4 * A, O);
  ASSERT_EQ(er.obs_rows.row_ptr[4 * A], nnz);
  EXPECT_TRUE(std::equal(rp.begin(), rp.end(), er.obs_rows.row_ptr));
  EXPECT_TRUE(std::equal(col.begin(), col.begin() + nnz, er.obs_rows.col));
  EXPECT_EQ(std::memcmp(val.data(), er.obs_rows.val, static_cast<size_t>(nnz) * sizeof(float)), 0);
  EXPECT_TRUE(std::equal(rp.begin(), rp.end(), ep.obs_rows.row_ptr));
  EXPECT_TRUE(std::equal(col.begin(), col.begin() + nnz, ep.obs_rows.col));
  EXPECT_EQ(std::memcmp(val.data(), ep.obs_rows.val, static_cast<size_t>(nnz) * sizeof(float)), 0);
  dense.carry_last_slot();
  rows.carry_last_slot();
  EXPECT_TRUE(std::equal(dense.obs(0), dense.obs(0) + EA * O, rows.dense_obs(0)));
}

TEST(RolloutBuffer, GatherOnThePoolEqualsTheSerialGather) {
  // random contents and random per-env graphs; 2 workers split the samples, 1 copies them all
  RolloutShape sh{5, 7, 3, 9, 6, true, true};
  RolloutBuffer buf(sh);
  Rng rng(3, 4);
  const int EA = sh.E * sh.A;
  for (int t = 0; t <= sh.T; ++t) {
    StepOut o = t == 0 ? buf.reset_out() : buf.step_out(t - 1);
    for (int i = 0; i < EA * sh.O; ++i) o.obs[i] = rng.uniform(-1.0f, 1.0f);
    for (int i = 0; i < EA * sh.K; ++i) o.avail[i] = static_cast<uint8_t>(rng.below(2));
    for (int i = 0; i < EA; ++i) o.active[i] = static_cast<uint8_t>(rng.below(2));
    int32_t nnz = 0;
    o.graph.row_ptr[0] = 0;
    for (int n = 0; n < EA; ++n) {
      const int base = n / sh.A * sh.A;
      for (int j = 0; j < sh.A; ++j)
        if (j == n - base || rng.below(2)) o.graph.col_idx[nnz++] = base + j;
      o.graph.row_ptr[n + 1] = nnz;
    }
    if (t == sh.T) break;
    ActOut a = buf.act_out(t);
    for (int n = 0; n < EA; ++n)
      a.actions[n] = static_cast<int32_t>(rng.below(6)), a.logp[n] = rng.uniform(-3.0f, 0.0f), a.value[n] = rng.uniform(-1.0f, 1.0f);
  }
  for (int i = 0; i < sh.T * EA; ++i) buf.returns_[i] = rng.uniform(-1.0f, 1.0f), buf.adv_[i] = rng.uniform(-1.0f, 1.0f);
  std::vector<int32_t> perm(static_cast<size_t>(sh.T * sh.E));
  minibatch_permutation(11, 0, 0, perm.data(), static_cast<int32_t>(perm.size()));
  const int32_t B = 23;
  Minibatch serial(sh, B), pooled(sh, B);
  ThreadPool pool(2);
  serial.gather(buf, perm.data(), B);
  pooled.gather(buf, perm.data(), B, &pool);
  auto same = [](const auto& x, const auto& y) {
    return x.size() == y.size() && std::equal(x.data(), x.data() + x.size(), y.data());
  };
  EXPECT_TRUE(same(serial.obs, pooled.obs));
  EXPECT_TRUE(same(serial.avail, pooled.avail));
  EXPECT_TRUE(same(serial.actions, pooled.actions));
  EXPECT_TRUE(same(serial.old_logp, pooled.old_logp));
  EXPECT_TRUE(same(serial.old_value, pooled.old_value));
  EXPECT_TRUE(same(serial.returns, pooled.returns));
  EXPECT_TRUE(same(serial.adv, pooled.adv));
  EXPECT_TRUE(same(serial.active, pooled.active));
  const EvalIn a = serial.eval_in(), b = pooled.eval_in();
  ASSERT_EQ(a.graph.nnz, b.graph.nnz);
  EXPECT_GT(a.graph.nnz, B * sh.A);  // more than the self-loops
  EXPECT_TRUE(std::equal(a.graph.row_ptr, a.graph.row_ptr + B * sh.A + 1, b.graph.row_ptr));
  EXPECT_TRUE(std::equal(a.graph.col_idx, a.graph.col_idx + a.graph.nnz, b.graph.col_idx));
  EXPECT_EQ(a.graph.row_ptr[B * sh.A], a.graph.nnz);
}

}  // namespace
}  // namespace matgat
