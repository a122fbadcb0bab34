// Obs / state / avail widths for all 12 maps (spec §4.3), hand-checked vectors for a
// constructed 3m situation in both layouts, dead units zeroed, strict sight < 9, attack <= 6,
// option errors, and determinism at 1 and 2 threads.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>

#include "combat_test_util.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "tests/support/alloc_counter.h"
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat::combat {
namespace {

TEST(CombatLayout, DimsMatchTheSpecTable) {
  struct Row {
    const char* map;
    int K, smac_obs, state, mat_obs, agents, limit;
  };
  // spec §4.3 (and §2 for agents / limits)
  const Row rows[] = {{"3m", 9, 30, 48, 64, 3, 60},           {"8m", 14, 80, 168, 204, 8, 120},
                      {"1c3s5z", 15, 162, 270, 310, 9, 180},  {"MMM", 16, 160, 290, 334, 10, 150},
                      {"2c_vs_64zg", 70, 332, 342, 478, 2, 400}, {"5m_vs_6m", 12, 55, 98, 124, 5, 70},
                      {"8m_vs_9m", 15, 85, 179, 217, 8, 120}, {"10m_vs_11m", 17, 105, 243, 289, 10, 150},
                      {"27m_vs_30m", 36, 285, 1170, 1288, 27, 180}, {"6h_vs_8z", 14, 78, 140, 172, 6, 150},
                      {"MMM2", 18, 176, 322, 370, 10, 180},   {"3s5z_vs_3s6z", 15, 136, 230, 268, 8, 170}};
  ASSERT_EQ(combat_map_names().size(), 12u);
  for (const Row& r : rows) {
    for (const char* layout : {"smac", "mat"}) {
      EnvOptions o;
      o.id = std::string("smac:") + r.map;
      o.kv = {{"obs", layout}};
      auto env = make_combat_env(o, nullptr);
      const EnvSpec& s = env->spec();
      EXPECT_EQ(s.action_dim, r.K) << r.map;
      EXPECT_EQ(s.n_agents, r.agents) << r.map;
      EXPECT_EQ(s.state_dim, r.state) << r.map;
      EXPECT_EQ(s.episode_limit, r.limit) << r.map;
      EXPECT_EQ(s.obs_dim, std::string(layout) == "smac" ? r.smac_obs : r.mat_obs) << r.map << " " << layout;
    }
  }
}

TEST(CombatLayout, BadNamesAndOptionsAreOneLineErrors) {
  EnvOptions o;
  o.id = "smac:3M";
  try {
    make_combat_env(o, nullptr);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("did you mean '3m'"), std::string::npos) << e.what();
  }
  o.id = "smac:3m";
  o.kv = {{"grahp", "los"}};
  try {
    make_combat_env(o, nullptr);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("did you mean 'graph'"), std::string::npos) << e.what();
  }
  o.kv = {{"graph", "sometimes"}};
  EXPECT_THROW(make_combat_env(o, nullptr), Error);
}

struct Built {
  std::unique_ptr<CombatSim> sim;
  std::unique_ptr<test::Outputs> out;
};

Built constructed_3m(ObsLayout layout) {
  SimOptions so;
  so.obs = layout;
  Built b;
  b.sim = std::make_unique<CombatSim>(*find_map("3m"), 1, 0, so, nullptr);
  EnvSpec s;
  s.n_agents = 3;
  s.obs_dim = b.sim->obs_dim();
  s.state_dim = 48;
  s.action_dim = 9;
  b.out = std::make_unique<test::Outputs>(s, 1);
  b.sim->reset(1, b.out->out);
  b.sim->set_unit(0, 0, 10, 16, 40, 0);   // agent 0, hp 40
  b.sim->set_unit(0, 1, 12, 16, 45, 0);   // ally at distance 2
  b.sim->set_unit(0, 2, 19, 16, 45, 0);   // ally at distance exactly 9: not visible
  b.sim->set_unit(0, 3, 16, 16, 45, 0);   // enemy at 6: attackable (<= 6), visible
  b.sim->set_unit(0, 4, 14, 19, 30, 0);   // enemy at 5, hp 30
  b.sim->set_unit(0, 5, 16.01f, 16, 45, 0, false);  // dead enemy
  b.sim->refresh(b.out->out);
  return b;
}

TEST(CombatLayout, HandCheckedSmacObservation) {
  Built b = constructed_3m(kObsSmac);
  const float* o = b.out->obs_of(0, 0);
  const float expect[30] = {
      1, 1, 1, 1,                                  // move N S E W
      1, 6 / 9.f, 6 / 9.f, 0, 1,                   // enemy 0
      1, 5 / 9.f, 4 / 9.f, 3 / 9.f, 30 / 45.f,     // enemy 1
      0, 0, 0, 0, 0,                               // enemy 2 dead
      1, 2 / 9.f, 2 / 9.f, 0, 1,                   // ally 1
      0, 0, 0, 0, 0,                               // ally 2 at distance 9: not visible (strict <)
      40 / 45.f};                                  // own health
  for (int k = 0; k < 30; ++k) EXPECT_FLOAT_EQ(o[k], expect[k]) << "feature " << k;
  const uint8_t avail[9] = {0, 1, 1, 1, 1, 1, 1, 1, 0};
  EXPECT_EQ(0, std::memcmp(avail, b.out->avail_of(0, 0), 9));
  // agent 2 sees nobody within 9 except enemy 0 at distance 3
  const float* o2 = b.out->obs_of(0, 2);
  EXPECT_FLOAT_EQ(o2[5], 3 / 9.f);
  EXPECT_EQ(o2[4], 1) << "enemy 0 at distance 3 is attackable by agent 2";
  // state: agent 0 row, enemy 1 row, last actions (none yet)
  const float* st = b.out->state.data();
  EXPECT_FLOAT_EQ(st[0], 40 / 45.f);
  EXPECT_FLOAT_EQ(st[1], 0);
  EXPECT_FLOAT_EQ(st[2], (10 - 16) / 32.f);
  EXPECT_FLOAT_EQ(st[3], 0);
  EXPECT_FLOAT_EQ(st[12 + 3 * 1 + 0], 30 / 45.f);
  EXPECT_FLOAT_EQ(st[12 + 3 * 1 + 1], (14 - 16) / 32.f);
  EXPECT_FLOAT_EQ(st[12 + 3 * 1 + 2], (19 - 16) / 32.f);
  for (int k = 12 + 6; k < 48; ++k) EXPECT_EQ(st[k], 0) << "dead enemy row and empty last actions, " << k;
  // sight graph: agent 0 - agent 1 (distance 2), agent 2 alone (distance 7 and 9)
  const auto& rp = b.out->row_ptr;
  const auto& ci = b.out->col_idx;
  EXPECT_EQ(std::vector<int>(ci.begin() + rp[0], ci.begin() + rp[1]), (std::vector<int>{0, 1}));
  EXPECT_EQ(std::vector<int>(ci.begin() + rp[2], ci.begin() + rp[3]), (std::vector<int>{1, 2}));
  // a dead agent's SMAC observation is zero throughout (§4.1; no agent id in this layout)
  b.sim->set_unit(0, 2, 12, 16, 0, 0, false);
  b.sim->refresh(b.out->out);
  for (int k = 0; k < 30; ++k) EXPECT_EQ(b.out->obs_of(0, 2)[k], 0) << k;
}

TEST(CombatLayout, HandCheckedMatObservationAndDeadAgentsKeepOnlyTheirId) {
  Built b = constructed_3m(kObsMat);
  // one step of stop so that last actions exist, then re-place the units
  std::vector<int32_t> act = {1, 4, 1};
  b.sim->step(act.data(), b.out->out);
  const float* o = b.out->obs_of(0, 0);
  // ally block: 2 x (5 + 9); ally 1 row: visible, dist, dx, dy, hp, last action one-hot (4 = east)
  EXPECT_EQ(o[0], 1);
  EXPECT_EQ(o[5 + 4], 1) << "ally 1's last action (move east)";
  for (int k = 14; k < 28; ++k) EXPECT_EQ(o[k], 0) << "ally 2 is out of sight";
  // enemy block at 28, move block at 43, own block at 47, agent id at 61
  EXPECT_EQ(o[28], 1);
  for (int m = 0; m < 4; ++m) EXPECT_EQ(o[43 + m], 1);
  EXPECT_EQ(o[47], 1);
  EXPECT_EQ(o[48], 0);
  EXPECT_FLOAT_EQ(o[51], 40 / 45.f);
  EXPECT_EQ(o[52 + 1], 1) << "own last action (stop)";
  EXPECT_EQ(o[61], 1);
  EXPECT_EQ(o[62], 0);
  EXPECT_EQ(o[63], 0);
  // a dead agent: all-zero observation but its agent id (MAT's get_obs_agent appends the id
  // outside its alive block), only no-op available, inactive, self-loop only
  b.sim->set_unit(0, 1, 12, 16, 0, 0, false);
  b.sim->refresh(b.out->out);
  for (int k = 0; k < 64; ++k) EXPECT_EQ(b.out->obs_of(0, 1)[k], k == 61 + 1 ? 1 : 0) << k;
  const uint8_t dead[9] = {1, 0, 0, 0, 0, 0, 0, 0, 0};
  EXPECT_EQ(0, std::memcmp(dead, b.out->avail_of(0, 1), 9));
  EXPECT_EQ(b.out->active[1], 0);
  EXPECT_EQ(b.out->row_ptr[2] - b.out->row_ptr[1], 1);
  EXPECT_EQ(b.out->col_idx[b.out->row_ptr[1]], 1);
  for (int k = 0; k < 14; ++k) EXPECT_EQ(b.out->obs_of(0, 0)[k], 0) << "the dead ally's row is zero";
}

// validate_actions tests 8 actions per vector, then names the first bad one: a bad action in
// the vectors or in the tail, out of range or masked out, is found and named.
TEST(CombatLayout, UnavailableActionAnywhereIsNamed) {
  EnvOptions o;
  o.id = "smac:3m";
  o.num_envs = 9;  // 27 actions: three 8-action vectors and a tail of 3
  auto env = make_combat_env(o, nullptr);
  const int K = env->spec().action_dim;
  test::Outputs out(env->spec(), 9);
  for (int f : {0, 7, 13, 23, 24, 26})
    for (int bad : {-1, K, 0}) {  // below the range, above it, no-op for a living agent
      env->reset(3, out.out);
      std::vector<int32_t> act(27, 1);  // stop: available to every living agent
      act[f] = bad;
      ActionsIn in;
      in.discrete = act.data();
      try {
        env->step(in, out.out);
        ADD_FAILURE() << "action " << bad << " at " << f << " was accepted";
      } catch (const Error& e) {
        const std::string m = e.what();
        EXPECT_NE(m.find(cat("env ", f / 3, " agent ", f % 3, " chose action ", bad)), std::string::npos) << m;
      }
    }
}

// With a pool the workers check the actions, each the envs of its static chunk of blocks: a bad
// action in either worker's chunk is named, and nothing is stepped (the next valid step gives
// the same outputs as on a batch that never saw the bad one).
TEST(CombatLayout, UnavailableActionIsNamedWhenTheWorkersCheck) {
  ThreadPool pool(2);
  EnvOptions o;
  o.id = "smac:3m";
  o.num_envs = 40;  // 3 blocks: worker 0 checks envs 0..31, worker 1 envs 32..39
  auto env = make_combat_env(o, &pool), fresh = make_combat_env(o, &pool);
  const int E = 40, A = 3;
  test::Outputs out(env->spec(), E), ref(env->spec(), E);
  std::vector<int32_t> stop(E * A, 1);
  ActionsIn in_stop;
  in_stop.discrete = stop.data();
  for (int f : {4, 95, 96, 3 * 35 + 2, E * A - 1}) {
    env->reset(3, out.out);
    std::vector<int32_t> act(stop);
    act[f] = -1;
    ActionsIn in;
    in.discrete = act.data();
    try {
      env->step(in, out.out);
      ADD_FAILURE() << "action -1 at " << f << " was accepted";
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(cat("env ", f / A, " agent ", f % A, " chose action -1")), std::string::npos) << m;
    }
    env->step(in_stop, out.out);
    fresh->reset(3, ref.out);
    fresh->step(in_stop, ref.out);
    EXPECT_EQ(0, std::memcmp(out.obs.data(), ref.obs.data(), out.obs.size() * sizeof(float))) << "bad action at " << f;
    EXPECT_EQ(0, std::memcmp(out.state.data(), ref.state.data(), out.state.size() * sizeof(float))) << "bad action at " << f;
  }
}

TEST(CombatLayout, UnavailableActionIsAnErrorOrStop) {
  EnvOptions o;
  o.id = "smac:3m";
  o.num_envs = 2;
  auto env = make_combat_env(o, nullptr);
  test::Outputs out(env->spec(), 2);
  env->reset(3, out.out);
  std::vector<int32_t> act = {1, 1, 1, 1, 0, 1};  // no-op for a living agent
  ActionsIn in;
  in.discrete = act.data();
  try {
    env->step(in, out.out);
    FAIL();
  } catch (const Error& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("env 1 agent 1 chose action 0"), std::string::npos) << m;
  }
  o.kv = {{"invalid_action", "stop"}};
  auto lax = make_combat_env(o, nullptr);
  lax->reset(3, out.out);
  int bad = 0, finished = 0;
  for (int t = 0; t < 60 && !finished; ++t) {
    for (int k = 0; k < 6; ++k) act[k] = out.active[k] ? 1 : 0;
    if (out.active[4]) {
      act[4] = 0;  // env 1 agent 1: no-op while alive, replaced by stop and counted
      ++bad;
    }
    lax->step(in, out.out);
    finished = out.info[1].finished;
  }
  ASSERT_EQ(finished, 1);
  EXPECT_EQ(out.info[1].invalid_actions, bad);
  EXPECT_GT(bad, 0);
}

// Runs `steps` random-action steps and returns a checksum-free copy of every output. on_worker1:
// each step is called from worker 1 of the pool, where it runs inline (one worker steps every
// block, those of worker 0's static chunk too, and writes all of the graph's rows).
std::vector<float> trajectory(const char* map, int threads, uint64_t seed, int steps, const char* graph = "sight",
                              bool on_worker1 = false) {
  ThreadPool pool(threads);
  EnvOptions o;
  o.id = map;
  o.num_envs = 37;
  o.kv = {{"graph", graph}};
  auto env = make_combat_env(o, &pool);
  test::Outputs out(env->spec(), o.num_envs);
  env->reset(seed, out.out);
  Rng pick(99, rng_stream(RngDomain::Test, 2));
  std::vector<int32_t> act(static_cast<size_t>(o.num_envs) * env->spec().n_agents);
  std::vector<float> all;
  for (int t = 0; t < steps; ++t) {
    for (int e = 0; e < o.num_envs; ++e)
      test::random_actions(pick, out.avail_of(e, 0), env->spec().n_agents, env->spec().action_dim,
                           &act[static_cast<size_t>(e) * env->spec().n_agents]);
    ActionsIn in;
    in.discrete = act.data();
    if (on_worker1) {
      auto body = [&](int w) {
        if (w == 1) env->step(in, out.out);
      };
      pool.run(FunctionRef<void(int)>(body));
    } else {
      env->step(in, out.out);
    }
    all.insert(all.end(), out.obs.begin(), out.obs.end());
    all.insert(all.end(), out.state.begin(), out.state.end());
    all.insert(all.end(), out.reward.begin(), out.reward.end());
    for (int r = 0; r <= out.E * out.A; ++r) all.push_back(static_cast<float>(out.row_ptr[r]));
    for (int k = 0; k < out.row_ptr[out.E * out.A]; ++k) all.push_back(static_cast<float>(out.col_idx[k]));
    for (const auto& i : out.info) all.push_back(i.episode_return);
  }
  return all;
}

TEST(CombatDeterminism, SameSeedSameTrajectoryAtOneAndTwoThreads) {
  for (const char* map : {"smac:3m", "smac:MMM2", "smac:2c_vs_64zg", "smac:6h_vs_8z"}) {
    const auto a = trajectory(map, 1, 11, 150, "los");
    const auto b = trajectory(map, 2, 11, 150, "los");
    ASSERT_EQ(a.size(), b.size());
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << map;
    const auto c = trajectory(map, 2, 12, 150, "los");
    EXPECT_NE(0, std::memcmp(a.data(), c.data(), std::min(a.size(), c.size()) * sizeof(float))) << map;
  }
}

TEST(CombatDeterminism, OneWorkerSteppingEveryBlockWritesTheWholeGraph) {
  // 37 envs: 3 blocks, 2 in worker 0's static chunk; worker 1 steps and writes them all
  for (const char* map : {"smac:3m", "smac:MMM2"}) {
    const auto a = trajectory(map, 1, 11, 60, "sight");
    const auto b = trajectory(map, 2, 11, 60, "sight", true);
    ASSERT_EQ(a.size(), b.size());
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << map;
  }
}

TEST(CombatDeterminism, StepDoesNotAllocateAfterWarmUp) {
  ThreadPool pool(2);
  for (const char* graph : {"sight", "los"}) {
    EnvOptions o;
    o.id = "smac:2c_vs_64zg";
    o.num_envs = 40;
    o.kv = {{"graph", graph}};
    auto env = make_combat_env(o, &pool);
    test::Outputs out(env->spec(), o.num_envs);
    env->reset(1, out.out);
    std::vector<int32_t> act(static_cast<size_t>(o.num_envs) * env->spec().n_agents);
    Rng pick(3, rng_stream(RngDomain::Test, 3));
    std::vector<std::vector<int32_t>> plans;
    for (int t = 0; t < 3; ++t) {
      for (int e = 0; e < o.num_envs; ++e)
        test::random_actions(pick, out.avail_of(e, 0), 2, 70, &act[static_cast<size_t>(e) * 2]);
      ActionsIn in;
      in.discrete = act.data();
      env->step(in, out.out);
    }
    for (int e = 0; e < o.num_envs; ++e) test::random_actions(pick, out.avail_of(e, 0), 2, 70, &act[static_cast<size_t>(e) * 2]);
    ActionsIn in;
    in.discrete = act.data();
    matgat::test::AllocationScope scope;
    env->step(in, out.out);
    EXPECT_EQ(scope.count(), 0) << graph;
  }
}

}  // namespace
}  // namespace matgat::combat
