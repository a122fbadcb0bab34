// The SoA step against the plain array-of-structs reference: bit-identical outputs on thousands
// of random-action steps on every map, with both obs layouts, all graph modes and both output
// store paths, and (cases named *_avx2) the AVX2 twins of the AVX-512 loops.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>

#include "combat_reference.h"
#include "combat_test_util.h"
#include "core/cpu.h"
#include "core/thread_pool.h"
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat::combat {
namespace {

struct Case {
  const char* map;
  const char* obs;
  const char* graph;
  int steps;
  bool avx2 = false;  // force the AVX2 loops (the AVX-512 ones are the default where the CPU has them)
};

class Equivalence : public ::testing::TestWithParam<Case> {};

TEST_P(Equivalence, SoaMatchesReference) {
  const Case c = GetParam();
  const int E = 6;
  const uint64_t seed = 1234, offset = 40;
  ThreadPool pool(2);
  EnvOptions o;
  o.id = std::string("smac:") + c.map;
  o.num_envs = E;
  o.env_offset = offset;
  // the MAT-layout cases write their outputs with streaming stores (the default for large batches)
  o.kv = {{"obs", c.obs}, {"graph", c.graph}, {"stream", std::string(c.obs) == "mat" ? "on" : "off"}};
  if (c.avx2) set_simd_override(SimdLevel::Avx2);
  auto env = make_combat_env(o, &pool);  // the sim picks its SIMD loops at construction
  clear_simd_override();
  const EnvSpec& spec = env->spec();
  test::Outputs out(spec, E);
  env->reset(seed, out.out);
  const MapDef& def = *find_map(c.map);
  const int gmode = std::string(c.graph) == "sight" ? kGraphSight : std::string(c.graph) == "full" ? kGraphFull : kGraphLos;
  std::vector<std::unique_ptr<ref::RefEnv>> refs;
  for (int e = 0; e < E; ++e)
    refs.push_back(std::make_unique<ref::RefEnv>(def, std::string(c.obs) == "mat", gmode, seed,
                                                  rng_stream(RngDomain::Env, offset + e)));
  const int A = spec.n_agents, O = spec.obs_dim, S = spec.state_dim, K = spec.action_dim;
  Rng pick(7, rng_stream(RngDomain::Test, 1));
  std::vector<int32_t> actions(static_cast<size_t>(E) * A);
  int episodes = 0;
  for (int t = 0; t <= c.steps; ++t) {
    for (int e = 0; e < E; ++e) {
      const ref::Output& r = refs[e]->output();
      SCOPED_TRACE(testing::Message() << c.map << " step " << t << " env " << e);
      ASSERT_EQ(0, std::memcmp(r.avail.data(), out.avail_of(e, 0), static_cast<size_t>(A) * K));
      ASSERT_EQ(0, std::memcmp(r.active.data(), &out.active[e * A], A));
      for (int k = 0; k < A * O; ++k)
        ASSERT_EQ(r.obs[k], out.obs[static_cast<size_t>(e) * A * O + k]) << "obs agent " << k / O << " feature " << k % O;
      for (int k = 0; k < S; ++k) ASSERT_EQ(r.state[k], out.state[static_cast<size_t>(e) * S + k]) << "state " << k;
      if (t > 0) {
        ASSERT_EQ(r.reward, out.reward[e]);
        ASSERT_EQ(r.terminated, out.terminated[e] != 0);
        ASSERT_EQ(r.truncated, out.truncated[e] != 0);
        ASSERT_EQ(r.info.finished, out.info[e].finished);
        ASSERT_EQ(r.info.won, out.info[e].won);
        ASSERT_EQ(r.info.episode_return, out.info[e].episode_return);
        ASSERT_EQ(r.info.episode_length, out.info[e].episode_length);
        ASSERT_EQ(r.info.dead_allies, out.info[e].dead_allies);
        ASSERT_EQ(r.info.dead_enemies, out.info[e].dead_enemies);
        episodes += out.info[e].finished;
      }
      for (int i = 0; i < A; ++i) {
        const int row = e * A + i;
        std::vector<int> cols;
        for (int p = out.row_ptr[row]; p < out.row_ptr[row + 1]; ++p) cols.push_back(out.col_idx[p] - e * A);
        ASSERT_EQ(r.graph[i], cols) << "graph row " << i;
      }
    }
    if (t == c.steps) break;
    for (int e = 0; e < E; ++e) test::random_actions(pick, out.avail_of(e, 0), A, K, &actions[static_cast<size_t>(e) * A]);
    ActionsIn in;
    in.discrete = actions.data();
    env->step(in, out.out);
    for (int e = 0; e < E; ++e) refs[e]->step(&actions[static_cast<size_t>(e) * A]);
  }
  EXPECT_GT(episodes, 0) << "the random runs should finish some episodes";
}

// The CSR of a batch of several blocks (37 envs: 16 + 16 + 5), at 1 and 2 threads and both SIMD
// levels, against rows built plainly from the units: both alive and distance < 9, plus the self-loop.
TEST(GraphAcrossBlocks, RowsMatchUnits) {
  const int E = 37;
  const SimdLevel top = active_simd();
  for (const char* map : {"3m", "27m_vs_30m"})
    for (SimdLevel level : {SimdLevel::Avx2, top})
      for (int threads : {1, 2}) {
        SCOPED_TRACE(testing::Message() << map << " simd " << static_cast<int>(level) << " threads " << threads);
        set_simd_override(level);
        ThreadPool pool(threads);
        CombatSim sim(*find_map(map), E, 0, SimOptions{}, &pool);
        clear_simd_override();
        const MapInfo& mi = sim.map();
        const int A = mi.n_agents, U = mi.n_units, K = mi.n_actions;
        EnvSpec spec;
        spec.n_agents = A;
        spec.obs_dim = sim.obs_dim();
        spec.state_dim = mi.state_dim;
        spec.action_dim = K;
        test::Outputs out(spec, E);
        sim.reset(5, out.out);
        Rng pick(7, rng_stream(RngDomain::Test, 4));
        std::vector<int32_t> actions(static_cast<size_t>(E) * A);
        for (int t = 0; t < 40; ++t) {
          for (int e = 0; e < E; ++e) test::random_actions(pick, out.avail_of(e, 0), A, K, &actions[static_cast<size_t>(e) * A]);
          sim.step(actions.data(), out.out);
          ASSERT_EQ(out.row_ptr[0], 0);
          for (int e = 0; e < E; ++e)
            for (int i = 0; i < A; ++i) {
              const size_t o = static_cast<size_t>(e) * U;
              std::vector<int> want;
              for (int j = 0; j < A; ++j) {
                const float dx = sim.unit_x()[o + j] - sim.unit_x()[o + i], dy = sim.unit_y()[o + j] - sim.unit_y()[o + i];
                const bool seen = sim.unit_alive()[o + i] && sim.unit_alive()[o + j] && std::sqrt(std::fma(dy, dy, dx * dx)) < 9.0f;
                if (j == i || seen) want.push_back(e * A + j);
              }
              const int row = e * A + i;
              const std::vector<int> got(out.col_idx.begin() + out.row_ptr[row], out.col_idx.begin() + out.row_ptr[row + 1]);
              ASSERT_EQ(want, got) << "step " << t << " env " << e << " agent " << i;
            }
        }
      }
}

// Streamed outputs (streaming stores; a row's first and last lines, shared with its neighbours,
// by plain stores) of a batch of several blocks, at 1 and 2 threads, are exactly the plain
// stores' outputs, step by step (obs, state, avail, active, rewards, graph).
TEST(StreamedOutputs, MatchUnstreamedOutputs) {
  const int E = 37;
  for (const char* map : {"27m_vs_30m", "3s5z_vs_3s6z", "3m"})
    for (const char* obs : {"mat", "smac"})
      for (int threads : {1, 2}) {
        SCOPED_TRACE(testing::Message() << map << " obs " << obs << " threads " << threads);
        ThreadPool pool(threads);
        std::vector<std::unique_ptr<VecEnv>> envs;
        std::vector<std::unique_ptr<test::Outputs>> outs;
        for (const char* stream : {"off", "on"}) {
          EnvOptions o;
          o.id = std::string("smac:") + map;
          o.num_envs = E;
          o.kv = {{"obs", obs}, {"stream", stream}, {"graph", "los"}};
          envs.push_back(make_combat_env(o, &pool));
          outs.push_back(std::make_unique<test::Outputs>(envs.back()->spec(), E));
          envs.back()->reset(3, outs.back()->out);
        }
        const int A = envs[0]->spec().n_agents, K = envs[0]->spec().action_dim;
        Rng pick(8, rng_stream(RngDomain::Test, 5));
        std::vector<int32_t> actions(static_cast<size_t>(E) * A);
        for (int t = 0; t < 60; ++t) {
          for (int e = 0; e < E; ++e) test::random_actions(pick, outs[0]->avail_of(e, 0), A, K, &actions[static_cast<size_t>(e) * A]);
          ActionsIn in;
          in.discrete = actions.data();
          for (auto& env : envs) env->step(in, outs[&env - &envs[0]]->out);
          const test::Outputs &a = *outs[0], &b = *outs[1];
          ASSERT_EQ(a.obs, b.obs) << "step " << t;
          ASSERT_EQ(a.state, b.state) << "step " << t;
          ASSERT_EQ(a.avail, b.avail) << "step " << t;
          ASSERT_EQ(a.active, b.active) << "step " << t;
          ASSERT_EQ(a.reward, b.reward) << "step " << t;
          ASSERT_EQ(a.terminated, b.terminated) << "step " << t;
          ASSERT_EQ(a.row_ptr, b.row_ptr) << "step " << t;
          ASSERT_EQ(a.col_idx, b.col_idx) << "step " << t;
        }
      }
}

INSTANTIATE_TEST_SUITE_P(AllMaps, Equivalence,
                         ::testing::Values(Case{"3m", "mat", "sight", 600}, Case{"8m", "smac", "full", 500},
                                           Case{"1c3s5z", "mat", "sight", 500}, Case{"MMM", "smac", "sight", 500},
                                           Case{"2c_vs_64zg", "mat", "los", 500}, Case{"5m_vs_6m", "smac", "los", 500},
                                           Case{"8m_vs_9m", "mat", "sight", 500}, Case{"10m_vs_11m", "smac", "sight", 500},
                                           Case{"27m_vs_30m", "mat", "sight", 400}, Case{"6h_vs_8z", "smac", "los", 500},
                                           Case{"MMM2", "mat", "full", 500}, Case{"3s5z_vs_3s6z", "smac", "sight", 500},
                                           Case{"27m_vs_30m", "smac", "sight", 300, true},
                                           Case{"2c_vs_64zg", "mat", "sight", 300, true},
                                           Case{"MMM2", "smac", "los", 300, true}),
                         [](const auto& info) { return std::string(info.param.map) + (info.param.avx2 ? "_avx2" : ""); });

// 27m_vs_30m's 16 envs (two 8-env AVX2 passes, one AVX-512 pass) after place(e, A, U, units) has
// moved env e's units in the reference, stepped 4 times with every ally on stop: the positions
// must match the reference's.
template <class Place>
void check_across_sides(Place place) {
  const int E = 16;
  const uint64_t seed = 99;
  const MapDef& def = *find_map("27m_vs_30m");
  SimOptions so;
  CombatSim sim(def, E, 0, so, nullptr);
  const MapInfo& mi = sim.map();
  const int A = mi.n_agents, U = mi.n_units;
  EnvSpec spec;
  spec.n_agents = A;
  spec.obs_dim = sim.obs_dim();
  spec.state_dim = mi.state_dim;
  spec.action_dim = mi.n_actions;
  test::Outputs out(spec, E);
  sim.reset(seed, out.out);
  std::vector<std::unique_ptr<ref::RefEnv>> refs;
  for (int e = 0; e < E; ++e) refs.push_back(std::make_unique<ref::RefEnv>(def, true, kGraphSight, seed, rng_stream(RngDomain::Env, e)));
  for (int e = 0; e < E; ++e) {
    if (!place(e, A, U, refs[e]->units())) continue;
    for (int u = 0; u < U; ++u) {
      const ref::Unit& unit = refs[e]->units()[u];
      sim.set_unit(e, u, unit.x, unit.y, unit.hp, unit.shield, unit.alive);
    }
    refs[e]->refresh_output();
  }
  sim.refresh(out.out);
  std::vector<int32_t> actions(static_cast<size_t>(E) * A);
  for (int t = 0; t < 4; ++t) {
    for (int e = 0; e < E; ++e)
      for (int i = 0; i < A; ++i) actions[static_cast<size_t>(e) * A + i] = refs[e]->units()[i].alive ? 1 : 0;  // stop
    sim.step(actions.data(), out.out);
    for (int e = 0; e < E; ++e) {
      refs[e]->step(&actions[static_cast<size_t>(e) * A]);
      for (int u = 0; u < U; ++u) {
        SCOPED_TRACE(testing::Message() << "step " << t << " env " << e << " unit " << u);
        ASSERT_EQ(refs[e]->units()[u].x, sim.unit_x()[static_cast<size_t>(e) * U + u]);
        ASSERT_EQ(refs[e]->units()[u].y, sim.unit_y()[static_cast<size_t>(e) * U + u]);
      }
    }
  }
}

// Bodies of both sides overlapping (rare in random play: the sides fight at weapon range, so the
// Equivalence cases never exercise separation_envs' ally-enemy pairs); the pushes must match the
// reference's. Every enemy k < 27 put at 0.2, 0.5 or 0.7 from ally k (all inside the marines'
// 0.75), or left at its spawn, so a pass mixes envs with and without overlapping sides.
TEST(SeparationAcrossSides, OverlappingSidesMatchReference) {
  check_across_sides([](int e, int A, int U, auto& units) {
    const float offset[4] = {0.2f, 0.5f, 0.7f, 0};  // marines push apart below 0.75; 0: left at its spawn
    const float d = offset[(e + e / 4) % 4];
    if (d == 0) return false;
    for (int k = 0; k < A && A + k < U; ++k) {
      units[A + k].x = units[k].x + d * 0.8f;
      units[A + k].y = units[k].y - d * 0.6f;
    }
    return true;
  });
}

// One overlapping ally-enemy pair in one env of the 16, the sides apart everywhere else: the
// separation passes skip an ally's enemy partners where the ally is outside the enemies' box in
// every env of the pass, so the one env (and the one ally) that is not must still be pushed: env
// 13 (lane 5 of the second AVX2 pass, lane 13 of the AVX-512 pass), ally 20 and enemy 45, which
// sits 0.5 from it at an edge of the enemies' box; and in env 2 enemy 30 put 0.75 (the marines' R,
// the skip's bound) from ally 0.
TEST(SeparationAcrossSides, OneOverlapInOneEnvMatchesReference) {
  check_across_sides([](int e, int A, int, auto& units) {
    if (e == 13) {
      units[A + 18].x = units[20].x + 0.4f;
      units[A + 18].y = units[20].y + 0.3f;
      return true;
    }
    if (e == 2) {
      units[A + 3].x = units[0].x + 0.75f;
      units[A + 3].y = units[0].y;
      return true;
    }
    return false;
  });
}

}  // namespace
}  // namespace matgat::combat
