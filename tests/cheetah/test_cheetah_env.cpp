// The batched cheetah env: equal to plain mj_step, layouts, options, bad actions, instability.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <string>

#include "core/error.h"
#include "core/thread_pool.h"
#include "tests/cheetah/cheetah_test_util.h"
#include "tests/support/alloc_counter.h"
#include "vecenv/cheetah/cheetah_env.h"

namespace matgat::cheetah {
namespace {

using test::cheetah_options;
using test::Outputs;

std::string error_of(const EnvOptions& o) {
  try {
    CheetahEnv env(o, nullptr);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

TEST(CheetahEnv, SpecDefaultsAreMats) {
  auto env = make_cheetah_env(cheetah_options(3), nullptr);
  const EnvSpec& s = env->spec();
  EXPECT_EQ(s.name, "cheetah");
  EXPECT_EQ(s.n_agents, 6);
  EXPECT_EQ(s.obs_dim, 13);  // obsk 0 + 5 globals + 6 one-hot (spec §8.3)
  EXPECT_EQ(s.state_dim, 17);
  EXPECT_EQ(s.action_dim, 1);
  EXPECT_FALSE(s.discrete);
  EXPECT_EQ(s.episode_limit, 1000);
  EXPECT_EQ(env->num_envs(), 3);
  bool has_gears = false;
  for (const auto& [k, v] : env->describe())
    if (k == "actuator_gears") has_gears = v == "120,90,60,120,60,30";
  EXPECT_TRUE(has_gears);
}

TEST(CheetahEnv, ObsWidthsMatchSpecTable) {
  // spec §8.3: MAMUJOCO 2/4, + globals 7/9, + one-hot 13/15
  const struct { const char *k, *g, *id; int w; } rows[] = {
      {"0", "0", "0", 2}, {"1", "0", "0", 4}, {"0", "1", "0", 7},
      {"1", "1", "0", 9}, {"0", "1", "1", 13}, {"1", "1", "1", 15},
  };
  for (const auto& r : rows) {
    CheetahEnv env(cheetah_options(1, {{"obsk", r.k}, {"globals", r.g}, {"agent_id", r.id}}), nullptr);
    EXPECT_EQ(env.spec().obs_dim, r.w) << r.k << r.g << r.id;
  }
}

TEST(CheetahEnv, BadOptionsNameKeyAndClosest) {
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"obsq", "1"}})), "did you mean 'obsk'"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"obsk", "2"}})), "'obsk'"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"disable_joint", "back_tigh"}})), "did you mean 'back_thigh'"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"actuator_map", "matt"}})), "did you mean 'mat'"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"zscore", "yes"}})), "'zscore'"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"mask_disable_obs", "1"}})), "'mask_disabled_obs'"));
}

// Known state: qpos[i] = 0.1 (i+1), qvel[i] = -0.3 (i+1) - 0.05 i^2.
void set_known_state(mjData* d) {
  for (int i = 0; i < 9; ++i) {
    d->qpos[i] = 0.1 * (i + 1);
    d->qvel[i] = -0.3 * (i + 1) - 0.05 * i * i;
  }
}

TEST(CheetahEnv, ObsLayoutObsk1HandComputed) {
  CheetahEnv env(cheetah_options(1, {{"obsk", "1"}, {"zscore", "0"}}), nullptr);
  set_known_state(env.env_data(0));
  const mjData* d = env.env_data(0);
  std::vector<float> obs(6 * 15), state(17);
  env.observe(0, obs.data(), state.data());
  const double* p = d->qpos;
  const double* v = d->qvel;
  const double g[5] = {p[2], p[1], v[0], v[2], v[1]};
  // agent order bfoot, bshin, bthigh, ffoot, fshin, fthigh; neighbours' qpos sorted by label
  const std::vector<std::vector<double>> local = {
      {p[5], v[5], p[4]},        // bfoot: + bshin
      {p[4], v[4], p[5], p[3]},  // bshin: + bfoot, bthigh
      {p[3], v[3], p[4], p[6]},  // bthigh: + bshin, fthigh
      {p[8], v[8], p[7]},        // ffoot: + fshin
      {p[7], v[7], p[8], p[6]},  // fshin: + ffoot, fthigh
      {p[6], v[6], p[3], p[7]},  // fthigh: + bthigh, fshin
  };
  for (int j = 0; j < 6; ++j) {
    std::vector<double> want = local[j];
    want.insert(want.end(), g, g + 5);
    while (want.size() < 9) want.push_back(0);  // pad after globals
    for (int k = 0; k < 6; ++k) want.push_back(k == j);
    for (int k = 0; k < 15; ++k) EXPECT_EQ(obs[j * 15 + k], static_cast<float>(want[k])) << "agent " << j << " k " << k;
  }
  for (int i = 0; i < 8; ++i) EXPECT_EQ(state[i], static_cast<float>(p[i + 1]));
  for (int i = 0; i < 9; ++i) EXPECT_EQ(state[8 + i], static_cast<float>(v[i]));
}

TEST(CheetahEnv, ObsDefaultIsZscoredMatLayout) {
  CheetahEnv env(cheetah_options(1), nullptr);
  set_known_state(env.env_data(0));
  const mjData* d = env.env_data(0);
  std::vector<float> obs(6 * 13), state(17);
  env.observe(0, obs.data(), state.data());
  const double* p = d->qpos;
  const double* v = d->qvel;
  for (int j = 0; j < 6; ++j) {
    const int q = kAgentQpos[j];
    double w[13] = {p[q], v[q], p[2], p[1], v[0], v[2], v[1], 0, 0, 0, 0, 0, 0};
    w[7 + j] = 1;
    double mean = 0, var = 0;
    for (double x : w) mean += x / 13;
    for (double x : w) var += (x - mean) * (x - mean) / 13;
    double sum = 0;
    for (int k = 0; k < 13; ++k) {
      EXPECT_NEAR(obs[j * 13 + k], (w[k] - mean) / std::sqrt(var), 1e-5) << j << " " << k;
      sum += obs[j * 13 + k];
    }
    EXPECT_NEAR(sum, 0, 1e-5);
  }
}

TEST(CheetahEnv, RewardIsForwardVelocityMinusCtrlCost) {
  CheetahEnv env(cheetah_options(2), nullptr);
  Outputs o(env.spec(), 2);
  env.reset(5, o.out);
  // reference copies taken right after reset
  DataPtr ref(mj_makeData(env.model()));
  mj_copyData(ref.get(), env.model(), env.env_data(1));
  const double x0 = env.env_data(1)->qpos[0];
  std::vector<float> act = {0.5f, -0.25f, 1.5f, 0, 0.75f, -1, 0.1f, 0.2f, 0.3f, -0.4f, -0.5f, 0.6f};
  env.step({nullptr, act.data()}, o.out);
  for (int k = 0; k < 5; ++k) {
    for (int j = 0; j < 6; ++j) ref->ctrl[kAgentActuatorMamujoco[j]] = std::clamp(act[6 + j], -1.f, 1.f);
    mj_step(env.model(), ref.get());
  }
  const double sq = 0.01 + 0.04 + 0.09 + 0.16 + 0.25 + 0.36;
  const double want = (ref->qpos[0] - x0) / 0.05 - 0.1 * sq;
  EXPECT_NEAR(o.reward[1], want, 1e-5 * std::max(1.0, std::abs(want)));
  EXPECT_EQ(std::memcmp(ref->qpos, env.env_data(1)->qpos, 9 * sizeof(double)), 0);
  // env 0 had 1.5 clipped, and the cost uses the raw action (gym: 2.25 counted)
  EXPECT_EQ(env.clipped_total(), 1);
}

// Batched stepping == each env stepped alone by plain MuJoCo calls, bit for bit (the batch runs
// every env's steps in its worker's mjData; more envs than workers make them take turns there).
void expect_batched_equals_plain(int threads, std::vector<std::pair<std::string, std::string>> kv, int E = 5,
                                 int T = 40) {
  std::unique_ptr<ThreadPool> pool = std::make_unique<ThreadPool>(threads);
  CheetahEnv env(cheetah_options(E, kv), pool.get());
  Outputs o(env.spec(), E);
  env.reset(11, o.out);
  std::vector<DataPtr> ref;
  for (int e = 0; e < E; ++e) {
    ref.emplace_back(mj_makeData(env.model()));
    mj_resetData(env.model(), ref[e].get());
    std::memcpy(ref[e]->qpos, env.env_data(e)->qpos, 9 * sizeof(double));
    std::memcpy(ref[e]->qvel, env.env_data(e)->qvel, 9 * sizeof(double));
    mj_forward(env.model(), ref[e].get());
  }
  Rng rng(3, rng_stream(RngDomain::Test, 1));
  std::vector<float> act(E * 6);
  for (int t = 0; t < T; ++t) {
    test::random_actions(rng, act, -1.2f, 1.2f);
    env.step({nullptr, act.data()}, o.out);
    for (int e = 0; e < E; ++e) {
      const double r = test::reference_step(env.model(), ref[e].get(), env.config(), &act[e * 6]);
      ASSERT_EQ(std::memcmp(ref[e]->qpos, env.env_data(e)->qpos, 9 * sizeof(double)), 0) << "t " << t << " e " << e;
      ASSERT_EQ(std::memcmp(ref[e]->qvel, env.env_data(e)->qvel, 9 * sizeof(double)), 0) << "t " << t << " e " << e;
      ASSERT_NEAR(o.reward[e], r, 1e-5 * std::max(1.0, std::abs(r)));
      ASSERT_EQ(o.truncated[e], 0);
    }
  }
  // update_derived: the env's derived fields then equal the plain env's after mj_forward
  for (int e = 0; e < E; ++e) {
    env.update_derived(e);
    mj_forward(env.model(), ref[e].get());
    const int nbody = env.model()->nbody;
    EXPECT_EQ(std::memcmp(ref[e]->xpos, env.env_data(e)->xpos, 3 * nbody * sizeof(double)), 0) << "e " << e;
    EXPECT_EQ(std::memcmp(ref[e]->xquat, env.env_data(e)->xquat, 4 * nbody * sizeof(double)), 0) << "e " << e;
    EXPECT_EQ(std::memcmp(ref[e]->qpos, env.env_data(e)->qpos, 9 * sizeof(double)), 0) << "e " << e;
  }
}

TEST(CheetahEnv, BatchedEqualsPlainMjStep1Thread) { expect_batched_equals_plain(1, {}); }
TEST(CheetahEnv, BatchedEqualsPlainMjStep2Threads) { expect_batched_equals_plain(2, {}); }
TEST(CheetahEnv, BatchedEqualsPlainMjStepLongInterleaved) { expect_batched_equals_plain(2, {}, 7, 400); }
TEST(CheetahEnv, BatchedEqualsPlainMjStepMatMapDisabled) {
  expect_batched_equals_plain(2, {{"actuator_map", "mat"}, {"disable_joint", "fore_shin"}});
}

// Runs T random steps and returns every output concatenated as bytes.
std::vector<uint8_t> rollout_bytes(int threads, uint64_t seed, int E, int T) {
  ThreadPool pool(threads);
  CheetahEnv env(cheetah_options(E, {{"obsk", "1"}}), &pool);
  Outputs o(env.spec(), E);
  env.reset(seed, o.out);
  std::vector<uint8_t> bytes;
  auto add = [&](const void* p, size_t n) {
    const auto* b = static_cast<const uint8_t*>(p);
    bytes.insert(bytes.end(), b, b + n);
  };
  Rng rng(9, rng_stream(RngDomain::Test, 2));
  std::vector<float> act(E * 6);
  for (int t = 0; t < T; ++t) {
    add(o.obs.data(), o.obs.size() * 4);
    add(o.state.data(), o.state.size() * 4);
    add(o.reward.data(), o.reward.size() * 4);
    add(o.row_ptr.data(), o.row_ptr.size() * 4);
    test::random_actions(rng, act);
    env.step({nullptr, act.data()}, o.out);
  }
  return bytes;
}

TEST(CheetahEnv, DeterministicAcrossRunsAndThreadCountsSeedsDiffer) {
  const auto a = rollout_bytes(1, 42, 7, 30);
  EXPECT_EQ(a, rollout_bytes(1, 42, 7, 30));
  EXPECT_EQ(a, rollout_bytes(2, 42, 7, 30));
  EXPECT_NE(a, rollout_bytes(2, 43, 7, 30));
}

TEST(CheetahEnv, EnvOffsetSelectsTheGlobalStream) {
  // env 3 of a 5-env batch == env 0 of a 2-env batch with env_offset 3
  CheetahEnv a(cheetah_options(5), nullptr);
  EnvOptions ob = cheetah_options(2);
  ob.env_offset = 3;
  CheetahEnv b(ob, nullptr);
  Outputs oa(a.spec(), 5), obb(b.spec(), 2);
  a.reset(8, oa.out);
  b.reset(8, obb.out);
  EXPECT_EQ(std::memcmp(a.env_data(3)->qpos, b.env_data(0)->qpos, 9 * sizeof(double)), 0);
  EXPECT_EQ(std::memcmp(a.env_data(3)->qvel, b.env_data(0)->qvel, 9 * sizeof(double)), 0);
  EXPECT_NE(std::memcmp(a.env_data(0)->qpos, b.env_data(0)->qpos, 9 * sizeof(double)), 0);
}

TEST(CheetahEnv, ResetNoiseWithinSpecBounds) {
  CheetahEnv env(cheetah_options(100), nullptr);
  Outputs o(env.spec(), 100);
  env.reset(1, o.out);
  double qvel_sq = 0;
  for (int e = 0; e < 100; ++e)
    for (int i = 0; i < 9; ++i) {
      EXPECT_LE(std::abs(env.env_data(e)->qpos[i]), 0.1);
      qvel_sq += env.env_data(e)->qvel[i] * env.env_data(e)->qvel[i];
    }
  EXPECT_NEAR(std::sqrt(qvel_sq / 900), 0.1, 0.01);  // 0.1 N(0, 1)
}

TEST(CheetahEnv, DisabledJointGetsExactlyZeroCtrl) {
  for (const char* map : {"mamujoco", "mat"})
    for (int u = 0; u < 6; ++u) {
      CheetahEnv env(cheetah_options(2, {{"disable_joint", kPaperJointNames[u]}, {"actuator_map", map}}), nullptr);
      Outputs o(env.spec(), 2);
      env.reset(2, o.out);
      std::vector<float> act(12, 0.7f);
      env.step({nullptr, act.data()}, o.out);
      for (int e = 0; e < 2; ++e)
        for (int k = 0; k < 6; ++k) {
          if (k == u) EXPECT_EQ(env.env_data(e)->ctrl[k], 0.0) << map << " " << u;
          else EXPECT_EQ(env.env_data(e)->ctrl[k], 0.7f) << map << " " << u << " " << k;
        }
    }
}

TEST(CheetahEnv, SeveralDisabledJointsAccumulate) {
  CheetahEnv env(cheetah_options(1, {{"disable_joint", "back_foot"}, {"disable_joint", "fore_thigh,fore_foot"}}), nullptr);
  EXPECT_EQ(env.config().disabled_mask, (1u << 2) | (1u << 3) | (1u << 5));
  Outputs o(env.spec(), 1);
  env.reset(2, o.out);
  std::vector<float> act(6, -0.6f);
  env.step({nullptr, act.data()}, o.out);
  for (int k = 0; k < 6; ++k) EXPECT_EQ(env.env_data(0)->ctrl[k], (k == 2 || k == 3 || k == 5) ? 0.0 : double(-0.6f)) << k;
  bool listed = false;
  for (const auto& [key, v] : env.describe()) listed |= key == "disable_joint" && v == "back_foot,fore_thigh,fore_foot";
  EXPECT_TRUE(listed);
  CheetahEnv none(cheetah_options(1, {{"disable_joint", "back_foot"}, {"disable_joint", "none"}}), nullptr);
  EXPECT_EQ(none.config().disabled_mask, 0u);
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"disable_joint", "back_foot,none"}})), "disable_joint"));
  EXPECT_TRUE(contains(error_of(cheetah_options(1, {{"disable_joint", "back_foot,"}})), "disable_joint"));
}

TEST(CheetahEnv, MaskedDisabledAgentHasZeroObsAndOnlySelfLoop) {
  // back_foot = actuator 2 (bfoot) = agent 0 in the MAMUJOCO map
  CheetahEnv env(cheetah_options(2, {{"disable_joint", "back_foot"}, {"mask_disabled_obs", "1"}, {"zscore", "0"}}),
                 nullptr);
  Outputs o(env.spec(), 2);
  env.reset(2, o.out);
  const int O = env.spec().obs_dim;
  for (int e = 0; e < 2; ++e) {
    for (int k = 0; k < 7; ++k) EXPECT_EQ(o.obs[(e * 6 + 0) * O + k], 0.f);
    EXPECT_EQ(o.obs[(e * 6 + 0) * O + 7], 1.f);          // one-hot kept
    EXPECT_NE(o.obs[(e * 6 + 1) * O + 0], 0.f);          // bshin sees its joint
  }
  // rows: bfoot {0}; bshin {1,2}; bthigh {1,2,5}; ffoot {3,4}; fshin {3,4,5}; fthigh {2,4,5}
  const std::vector<int> want_ptr = {0, 1, 3, 6, 8, 11, 14};
  const std::vector<int> want_col = {0, 1, 2, 1, 2, 5, 3, 4, 3, 4, 5, 2, 4, 5};
  for (int r = 0; r < 7; ++r) EXPECT_EQ(o.row_ptr[r], want_ptr[r]);
  for (int k = 0; k < 14; ++k) EXPECT_EQ(o.col_idx[k], want_col[k]);
  EXPECT_EQ(o.row_ptr[12], 28);
  EXPECT_EQ(o.col_idx[14], 6);  // env 1 starts at node 6
}

TEST(CheetahEnv, GraphIsChainPlusSelfLoopsSorted) {
  CheetahEnv env(cheetah_options(3), nullptr);
  Outputs o(env.spec(), 3);
  env.reset(2, o.out);
  const std::vector<std::vector<int>> rows = {{0, 1}, {0, 1, 2}, {1, 2, 5}, {3, 4}, {3, 4, 5}, {2, 4, 5}};
  int pos = 0;
  for (int e = 0; e < 3; ++e)
    for (int j = 0; j < 6; ++j) {
      ASSERT_EQ(o.row_ptr[e * 6 + j], pos);
      for (int c : rows[j]) EXPECT_EQ(o.col_idx[pos++], e * 6 + c);
    }
  EXPECT_EQ(o.row_ptr[18], pos);
  EXPECT_EQ(pos, 48);
  // symmetric: every edge i->j has j->i
  for (int i = 0; i < 18; ++i)
    for (int k = o.row_ptr[i]; k < o.row_ptr[i + 1]; ++k) {
      const int j = o.col_idx[k];
      bool back = false;
      for (int q = o.row_ptr[j]; q < o.row_ptr[j + 1]; ++q) back |= o.col_idx[q] == i;
      EXPECT_TRUE(back) << i << "->" << j;
    }
}

TEST(CheetahEnv, NonFiniteActionsRejectedNamingEnvAndAgent) {
  CheetahEnv env(cheetah_options(5), nullptr);
  Outputs o(env.spec(), 5);
  env.reset(2, o.out);
  double before[9];
  std::memcpy(before, env.env_data(0)->qpos, sizeof(before));
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                    -std::numeric_limits<float>::infinity()}) {
    std::vector<float> act(30, 0.f);
    act[3 * 6 + 4] = bad;
    try {
      env.step({nullptr, act.data()}, o.out);
      FAIL() << "accepted " << bad;
    } catch (const Error& e) {
      const std::string msg = e.what();
      EXPECT_TRUE(contains(msg, "env 3")) << msg;
      EXPECT_TRUE(contains(msg, "agent 4 (fshin)")) << msg;
    }
  }
  EXPECT_EQ(std::memcmp(before, env.env_data(0)->qpos, sizeof(before)), 0);  // no env moved
  EXPECT_THROW(env.step({nullptr, nullptr}, o.out), Error);
}

TEST(CheetahEnv, OutOfRangeActionsClippedAndCounted) {
  CheetahEnv env(cheetah_options(2), nullptr);
  Outputs o(env.spec(), 2);
  env.reset(2, o.out);
  std::vector<float> act = {3.f, -1e30f, 1.f, -1.f, 0.5f, 1.0001f, 0, 0, 0, 0, 0, 0};
  env.step({nullptr, act.data()}, o.out);
  EXPECT_EQ(env.clipped_total(), 3);
  EXPECT_EQ(env.env_data(0)->ctrl[kAgentActuatorMamujoco[0]], 1.0);
  EXPECT_EQ(env.env_data(0)->ctrl[kAgentActuatorMamujoco[1]], -1.0);
  EXPECT_EQ(env.env_data(0)->ctrl[kAgentActuatorMamujoco[5]], 1.0);
  EXPECT_TRUE(std::isfinite(o.reward[0]));
  EXPECT_LT(o.reward[0], -1e10f);  // raw-action cost, capped at |a| = 1e6
  // the count reaches the episode stats at the episode's end
  std::vector<float> zero(12, 0.f);
  for (int t = 1; t < 1000; ++t) env.step({nullptr, zero.data()}, o.out);
  EXPECT_EQ(o.info[0].finished, 1);
  EXPECT_EQ(o.info[0].invalid_actions, 3);
  EXPECT_EQ(o.info[1].invalid_actions, 0);
}

TEST(CheetahEnv, TimeLimitTruncatesAt1000WithReturn) {
  CheetahEnv env(cheetah_options(2), nullptr);
  Outputs o(env.spec(), 2);
  env.reset(4, o.out);
  Rng rng(1, rng_stream(RngDomain::Test, 3));
  std::vector<float> act(12);
  double ret = 0;
  for (int t = 1; t <= 1000; ++t) {
    test::random_actions(rng, act);
    env.step({nullptr, act.data()}, o.out);
    ret += o.reward[1];
    if (t < 1000) {
      ASSERT_EQ(o.truncated[1], 0) << t;
    }
  }
  EXPECT_EQ(o.truncated[1], 1);
  EXPECT_EQ(o.terminated[1], 0);
  EXPECT_EQ(o.info[1].finished, 1);
  EXPECT_EQ(o.info[1].timeout, 1);
  EXPECT_EQ(o.info[1].sim_unstable, 0);
  EXPECT_EQ(o.info[1].episode_length, 1000);
  EXPECT_NEAR(o.info[1].episode_return, ret, 1e-3 * std::max(1.0, std::abs(ret)));
  // the outputs are the new episode's first obs: the env was reset near the origin
  EXPECT_LE(std::abs(env.env_data(1)->qpos[0]), 0.1);
  env.step({nullptr, act.data()}, o.out);
  EXPECT_EQ(o.info[1].finished, 0);
}

TEST(CheetahEnv, InstabilityTruncatesWithSimUnstable) {
  CheetahEnv env(cheetah_options(3), nullptr);
  Outputs o(env.spec(), 3);
  env.reset(4, o.out);
  std::vector<float> act(18, 0.3f);
  env.step({nullptr, act.data()}, o.out);
  env.env_data(1)->qvel[3] = 1e12;  // beyond mjMAXVAL: MuJoCo warns and resets the data
  env.env_data(2)->qpos[4] = std::numeric_limits<double>::quiet_NaN();
  env.step({nullptr, act.data()}, o.out);
  EXPECT_EQ(o.truncated[0], 0);
  for (int e : {1, 2}) {
    EXPECT_EQ(o.truncated[e], 1) << e;
    EXPECT_EQ(o.terminated[e], 0);
    EXPECT_EQ(o.info[e].finished, 1);
    EXPECT_EQ(o.info[e].sim_unstable, 1);
    EXPECT_EQ(o.info[e].timeout, 0);
    EXPECT_EQ(o.info[e].episode_length, 2);
    EXPECT_TRUE(std::isfinite(o.reward[e]));
  }
  EXPECT_NE(last_mujoco_warning().find("unstable"), std::string::npos) << last_mujoco_warning();
  EXPECT_EQ(env.unstable_total(), 2);
  for (float x : o.obs) ASSERT_TRUE(std::isfinite(x));
  // the new episodes run normally
  env.step({nullptr, act.data()}, o.out);
  for (int e = 0; e < 3; ++e) EXPECT_EQ(o.truncated[e], 0);
}

TEST(CheetahEnv, StepAllocatesNothingAfterWarmUp) {
  ThreadPool pool(2);
  CheetahEnv env(cheetah_options(8), &pool);
  Outputs o(env.spec(), 8);
  env.reset(1, o.out);
  std::vector<float> act(48, 0.2f);
  env.step({nullptr, act.data()}, o.out);
  matgat::test::AllocationScope scope;
  for (int t = 0; t < 20; ++t) env.step({nullptr, act.data()}, o.out);
  EXPECT_EQ(scope.count(), 0);
}

TEST(CheetahEnv, BadOutputBuffersRejected) {
  CheetahEnv env(cheetah_options(2), nullptr);
  Outputs o(env.spec(), 2);
  o.out.graph.capacity = 10;
  EXPECT_THROW(env.reset(1, o.out), Error);
  Outputs p(env.spec(), 2);
  p.out.obs = nullptr;
  EXPECT_THROW(env.reset(1, p.out), Error);
}

}  // namespace
}  // namespace matgat::cheetah
