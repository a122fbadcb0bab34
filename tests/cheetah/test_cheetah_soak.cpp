// Soak: 10^6 random agent actions (E=64 envs x 6 agents x 2605 steps = 1,000,320), one in ~50
// adversarial (out of range up to 1e30), at 2 threads: no NaN anywhere, clipping counted exactly,
// episodes end only by the time limit. About 167k env steps = 833k mj_step: ~3 s in Release on
// 2 cores (MuJoCo itself is not instrumented under ASan, so ASan costs little more).
// MATGAT_CHEETAH_SOAK_STEPS=N runs N steps instead.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "core/thread_pool.h"
#include "tests/cheetah/cheetah_test_util.h"

namespace matgat::cheetah {
namespace {

int soak_steps() {
  const char* s = std::getenv("MATGAT_CHEETAH_SOAK_STEPS");
  return s ? std::atoi(s) : 2605;
}

TEST(CheetahSoak, MillionRandomActionsStayFinite) {
  const int E = 64, T = soak_steps();
  ThreadPool pool(2);
  CheetahEnv env(test::cheetah_options(E, {{"obsk", "1"}}), &pool);
  test::Outputs o(env.spec(), E);
  env.reset(2026, o.out);
  Rng rng(5, rng_stream(RngDomain::Test, 4));
  std::vector<float> act(E * 6);  // (E, A, 1)
  int64_t out_of_range = 0, episodes = 0;
  for (int t = 0; t < T; ++t) {
    for (auto& a : act) {
      const uint32_t r = rng.below(100);
      a = r == 0 ? rng.uniform(-1e30f, 1e30f) : r == 1 ? rng.uniform(-3.f, 3.f) : rng.uniform(-1.f, 1.f);
      out_of_range += a < -1.f || a > 1.f;
    }
    env.step({nullptr, act.data()}, o.out);
    for (float x : o.obs) ASSERT_TRUE(std::isfinite(x)) << "step " << t;
    for (float x : o.state) ASSERT_TRUE(std::isfinite(x)) << "step " << t;
    for (int e = 0; e < E; ++e) {
      ASSERT_TRUE(std::isfinite(o.reward[e])) << "step " << t << " env " << e;
      ASSERT_EQ(o.terminated[e], 0);
      if (o.info[e].finished) {
        ++episodes;
        ASSERT_EQ(o.info[e].timeout, 1);
        ASSERT_EQ(o.info[e].sim_unstable, 0);
        ASSERT_EQ(o.info[e].episode_length, 1000);
      }
    }
  }
  EXPECT_EQ(env.clipped_total(), out_of_range);
  EXPECT_GT(out_of_range, 0);
  EXPECT_EQ(env.unstable_total(), 0);
  // peak MuJoCo stack use (mjtNums) and constraint rows over every step: the steps run in the
  // workers' mjData, whose maxuse_* counters cover all of them
  int max_stack = 0, max_nefc = 0;
  for (int w = 0; w < env.num_workers(); ++w) {
    max_stack = std::max(max_stack, env.worker_data(w)->maxuse_stack);
    max_nefc = std::max(max_nefc, env.worker_data(w)->maxuse_efc);
  }
  EXPECT_GT(max_nefc, 0) << "the cheetah touches the floor";
  EXPECT_LT(max_stack, env.model()->nstack / 10) << "nstack margin (cheetah_model.cpp)";
  EXPECT_LE(max_nefc, 70) << "njmax margin (cheetah_model.cpp)";
  EXPECT_EQ(episodes, int64_t{E} * (T / 1000));
}

}  // namespace
}  // namespace matgat::cheetah
