// The observations as their nonzeros (StepOut::obs_rows): on every map and both layouts the
// rows form is exactly compress_rows of the dense rows an identically seeded env writes (bits),
// at 1 and 2 threads, streamed or not, AVX-512 and AVX2; obs_row_nnz bounds every row of random
// play and is reached in a constructed situation; a StepOut needs exactly one form.
#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <cstring>
#include <string>

#include "combat_test_util.h"
#include "core/cpu.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "kernels/sparse_rows.h"
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat::combat {
namespace {

std::unique_ptr<VecEnv> make_env(const std::string& map, const char* obs, const char* stream, ThreadPool* pool, int E,
                                 const char* writer = "auto") {
  EnvOptions o;
  o.id = "smac:" + map;
  o.num_envs = E;
  o.kv = {{"obs", obs}, {"stream", stream}, {"rows_writer", writer}};
  return make_combat_env(o, pool);
}

// Env e of `rows` against compress_rows of env e of `dense`: the same offsets, columns and value
// bits; returns the widest row.
int expect_env_equal(const test::Outputs& dense, const test::Outputs& rows, int e, int t) {
  const int A = dense.A, O = dense.O;
  std::vector<int32_t> rp(A + 1), col(static_cast<size_t>(A) * O);
  std::vector<float> val(static_cast<size_t>(A) * O);
  compress_rows(rp.data(), col.data(), val.data(), dense.obs_of(e, 0), A, O);
  const int32_t* grp = &rows.obs_rp[static_cast<size_t>(e) * (A + 1)];
  const int32_t* gcol = &rows.obs_col[static_cast<size_t>(e) * rows.cap];
  const float* gval = &rows.obs_val[static_cast<size_t>(e) * rows.cap];
  int widest = 0;
  for (int i = 0; i <= A; ++i) EXPECT_EQ(rp[i], grp[i]) << "step " << t << " env " << e << " row " << i;
  for (int i = 0; i < A; ++i) widest = std::max(widest, grp[i + 1] - grp[i]);
  const int nz = rp[A];
  EXPECT_LE(grp[A], rows.cap);
  if (grp[A] != nz) return widest;
  for (int k = 0; k < nz; ++k) {
    EXPECT_EQ(col[k], gcol[k]) << "step " << t << " env " << e << " entry " << k;
    EXPECT_EQ(std::bit_cast<uint32_t>(val[k]), std::bit_cast<uint32_t>(gval[k])) << "step " << t << " env " << e << " col " << col[k];
    if (testing::Test::HasFailure()) return widest;
  }
  return widest;
}

struct RowsCase {
  bool avx2;  // build both envs under set_simd_override(Avx2)
  int threads;
  const char* writer = "auto";  // the rows env's rows_writer: auto, units (the pairs from runs of units) or compress (the dense row compressed)
};

// `steps` random-action steps of 37 envs (blocks of 16, 16, 5) with auto reset: the rows form
// equals the compressed dense form after reset and after every step, and so do the other outputs.
void check_map(const std::string& map, const char* obs, const char* stream, const RowsCase& c, int steps) {
  SCOPED_TRACE(testing::Message() << map << " obs " << obs << " stream " << stream << " threads " << c.threads << (c.avx2 ? " avx2" : "")
                                  << " writer " << c.writer);
  const int E = 37;
  ThreadPool pool(c.threads);
  if (c.avx2) set_simd_override(SimdLevel::Avx2);
  auto de = make_env(map, obs, stream, &pool, E), re = make_env(map, obs, stream, &pool, E, c.writer);
  if (c.avx2) clear_simd_override();
  const EnvSpec& spec = re->spec();
  ASSERT_GT(spec.obs_row_nnz, 0);
  ASSERT_LE(spec.obs_row_nnz, spec.obs_dim);
  test::Outputs dense(spec, E), rows(spec, E, true, true);
  ASSERT_EQ(rows.out.obs, nullptr);
  de->reset(4, dense.out);
  re->reset(4, rows.out);
  const int A = spec.n_agents, K = spec.action_dim;
  Rng pick(21, rng_stream(RngDomain::Test, 9));
  std::vector<int32_t> actions(static_cast<size_t>(E) * A);
  int widest = 0, finished = 0;
  for (int t = 0; t <= steps; ++t) {
    for (int e = 0; e < E; ++e) widest = std::max(widest, expect_env_equal(dense, rows, e, t));
    ASSERT_FALSE(testing::Test::HasFailure());
    ASSERT_EQ(dense.state, rows.state) << "step " << t;
    ASSERT_EQ(dense.avail, rows.avail) << "step " << t;
    ASSERT_EQ(dense.active, rows.active) << "step " << t;
    ASSERT_EQ(dense.reward, rows.reward) << "step " << t;
    ASSERT_EQ(dense.row_ptr, rows.row_ptr) << "step " << t;
    if (t == steps) break;
    for (int e = 0; e < E; ++e) test::random_actions(pick, dense.avail_of(e, 0), A, K, &actions[static_cast<size_t>(e) * A]);
    ActionsIn in;
    in.discrete = actions.data();
    de->step(in, dense.out);
    re->step(in, rows.out);
    for (int e = 0; e < E; ++e) finished += dense.info[e].finished;
  }
  EXPECT_LE(widest, spec.obs_row_nnz);  // the bound holds in random play (the writer also checks it)
  EXPECT_GT(finished, 0);               // episodes ended (dead agents, resets) in the run
}

TEST(RowsForm, EqualsCompressedDenseRowsOnEveryMap) {
  for (const std::string& map : map_names())
    for (const char* obs : {"mat", "smac"})
      for (int threads : {1, 2}) check_map(map, obs, threads == 1 ? "off" : "on", RowsCase{false, threads}, 160);
}

TEST(RowsForm, EqualsCompressedDenseRowsOnTheAvx2Path) {
  for (const std::string map : {"27m_vs_30m", "8m", "2c_vs_64zg", "MMM2", "3s5z_vs_3s6z", "3m"})
    for (const char* obs : {"mat", "smac"})
      for (int threads : {1, 2}) check_map(map, obs, threads == 1 ? "on" : "off", RowsCase{true, threads}, 120);
}

TEST(RowsForm, BothWritersEqualCompressedDenseRows) {
  for (const std::string& map : map_names())
    for (const char* obs : {"mat", "smac"}) check_map(map, obs, "on", RowsCase{false, 2, "units"}, 80);
  for (const std::string map : {"27m_vs_30m", "MMM2", "3s5z_vs_3s6z", "2c_vs_64zg", "3m"})
    for (const char* obs : {"mat", "smac"})
      for (bool avx2 : {false, true}) check_map(map, obs, "on", RowsCase{avx2, 2, "compress"}, 80);
}

TEST(RowsForm, OneAndTwoThreadsWriteTheSameRows) {
  for (const std::string map : {"27m_vs_30m", "MMM2", "3m"}) {
    std::vector<std::vector<int32_t>> rp, col;
    std::vector<std::vector<float>> val;
    for (int threads : {1, 2}) {
      ThreadPool pool(threads);
      auto env = make_env(map, "mat", "on", &pool, 37);
      test::Outputs out(env->spec(), 37, true, true);
      env->reset(9, out.out);
      Rng pick(5, rng_stream(RngDomain::Test, 10));
      std::vector<int32_t> actions(static_cast<size_t>(37) * out.A);
      for (int t = 0; t < 80; ++t) {
        for (int e = 0; e < 37; ++e) test::random_actions(pick, out.avail_of(e, 0), out.A, out.K, &actions[static_cast<size_t>(e) * out.A]);
        ActionsIn in;
        in.discrete = actions.data();
        env->step(in, out.out);
      }
      rp.emplace_back(out.obs_rp.begin(), out.obs_rp.end());
      col.emplace_back(out.obs_col.begin(), out.obs_col.end());
      val.emplace_back(out.obs_val.begin(), out.obs_val.end());
    }
    EXPECT_EQ(rp[0], rp[1]) << map;
    EXPECT_EQ(col[0], col[1]) << map;  // the padding of each block's last line too
    EXPECT_EQ(0, std::memcmp(val[0].data(), val[1].data(), val[0].size() * sizeof(float))) << map;
  }
}

// Every unit alive, at full shields, within attack range of agent 0 (none on its axes), every
// last action set: agent 0's row holds exactly obs_row_nnz nonzeros; then a dead agent's row is
// its id alone (MAT) or empty (SMAC).
TEST(RowsForm, BoundIsReachedWithEverythingInRange) {
  for (const std::string map : {"3m", "8m", "27m_vs_30m", "1c3s5z", "3s5z_vs_3s6z", "2c_vs_64zg"})
    for (const char* obs : {"mat", "smac"})
      for (SimdLevel level : {SimdLevel::Avx2, active_simd()}) {
        SCOPED_TRACE(testing::Message() << map << " obs " << obs << " simd " << static_cast<int>(level));
        set_simd_override(level);
        auto env = make_env(map, obs, "auto", nullptr, 2);
        clear_simd_override();
        const EnvSpec& spec = env->spec();
        test::Outputs out(spec, 2, true, true);
        env->reset(1, out.out);
        std::vector<int32_t> stop(static_cast<size_t>(2) * spec.n_agents, 1);
        ActionsIn in;
        in.discrete = stop.data();
        env->step(in, out.out);  // every last action is now "stop"
        CombatSim& sim = *combat_sim_of(env.get());
        const int U = sim.map().n_units;
        for (int u = 0; u < U; ++u) {
          const float r = u == 0 ? 0.0f : 1.0f + 3.0f * static_cast<float>(u) / U, a = 0.3f + 0.7f * static_cast<float>(u);
          // full hp and shields: the values of a fresh env's units (env 1 still at spawn)
          sim.set_unit(0, u, 16.0f + r * std::cos(a), 16.0f + r * std::sin(a), sim.unit_hp()[U + u] > 0 ? sim.unit_hp()[U + u] : 1.0f,
                       sim.unit_shield()[U + u]);
        }
        sim.refresh(out.out);
        ASSERT_EQ(out.obs_rp[1] - out.obs_rp[0], spec.obs_row_nnz);
        sim.set_unit(0, 1, 16.5f, 16.5f, 0, 0, false);
        sim.refresh(out.out);
        const int n1 = out.obs_rp[2] - out.obs_rp[1];
        if (std::string(obs) == "mat") {
          ASSERT_EQ(n1, 1);
          EXPECT_EQ(out.obs_col[out.obs_rp[1]], spec.obs_dim - spec.n_agents + 1);
          EXPECT_EQ(out.obs_val[out.obs_rp[1]], 1.0f);
        } else {
          EXPECT_EQ(n1, 0);
        }
      }
}

TEST(RowsForm, AStepOutNeedsExactlyOneObservationForm) {
  auto env = make_env("3m", "mat", "auto", nullptr, 2);
  test::Outputs dense(env->spec(), 2), rows(env->spec(), 2, true, true);
  StepOut neither = dense.out;
  neither.obs = nullptr;
  StepOut both = rows.out;
  both.obs = dense.out.obs;
  for (const StepOut* o : {&neither, &both}) {
    try {
      env->reset(1, *o);
      FAIL() << "no error";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("exactly one form"), std::string::npos) << e.what();
    }
  }
  env->reset(1, rows.out);  // one form: no error
  EXPECT_GT(rows.obs_rp[3], 0);
}

}  // namespace
}  // namespace matgat::combat
