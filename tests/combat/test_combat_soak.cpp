// Soak: random valid actions on every map family, no crash and nothing non-finite in obs, state
// or reward. Sized for CI by default (10^5 agent actions per family); set
// MATGAT_COMBAT_SOAK_ACTIONS=1000000 for the full 10^6 per family (run it under the
// sanitizer build: ctest --test-dir build-asan -L combat -R Soak).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>

#include "combat_test_util.h"
#include "core/thread_pool.h"
#include "vecenv/combat/combat_env.h"

namespace matgat::combat {
namespace {

int64_t soak_actions() {
  const char* v = std::getenv("MATGAT_COMBAT_SOAK_ACTIONS");
  return v ? std::max<int64_t>(1000, std::atoll(v)) : 100000;
}

struct Family {
  const char* name;
  std::vector<const char*> maps;
};

class Soak : public ::testing::TestWithParam<Family> {};

TEST_P(Soak, RandomValidActionsStayFinite) {
  const Family f = GetParam();
  const int64_t per_map = soak_actions() / static_cast<int64_t>(f.maps.size());
  ThreadPool pool(2);
  for (const char* map : f.maps) {
    EnvOptions o;
    o.id = std::string("smac:") + map;
    o.num_envs = 16;
    o.kv = {{"graph", "los"}};
    auto env = make_combat_env(o, &pool);
    const EnvSpec& s = env->spec();
    test::Outputs out(s, o.num_envs);
    env->reset(2024, out.out);
    Rng pick(5, rng_stream(RngDomain::Test, 4));
    std::vector<int32_t> act(static_cast<size_t>(o.num_envs) * s.n_agents);
    int64_t done = 0, episodes = 0;
    while (done < per_map) {
      for (int e = 0; e < o.num_envs; ++e)
        test::random_actions(pick, out.avail_of(e, 0), s.n_agents, s.action_dim, &act[static_cast<size_t>(e) * s.n_agents]);
      ActionsIn in;
      in.discrete = act.data();
      env->step(in, out.out);
      done += static_cast<int64_t>(act.size());
      for (float v : out.obs) ASSERT_TRUE(std::isfinite(v) && std::fabs(v) <= 2.0f) << map << " obs " << v;
      for (float v : out.state) ASSERT_TRUE(std::isfinite(v) && std::fabs(v) <= 2.0f) << map << " state " << v;
      for (int e = 0; e < o.num_envs; ++e) {
        ASSERT_TRUE(std::isfinite(out.reward[e]) && out.reward[e] >= 0) << map;
        episodes += out.info[e].finished;
      }
    }
    EXPECT_GT(episodes, 0) << map;
  }
}

INSTANTIATE_TEST_SUITE_P(
    Families, Soak,
    ::testing::Values(Family{"marines", {"3m", "8m", "5m_vs_6m", "8m_vs_9m", "10m_vs_11m", "27m_vs_30m"}},
                      Family{"MMM", {"MMM", "MMM2"}}, Family{"protoss", {"1c3s5z", "3s5z_vs_3s6z"}},
                      Family{"colossi_vs_zerglings", {"2c_vs_64zg"}}, Family{"hydralisks_vs_zealots", {"6h_vs_8z"}}),
    [](const auto& info) { return std::string(info.param.name); });

}  // namespace
}  // namespace matgat::combat
