// Tiny trainer configs on a real built-in simulator (smac:3m when the combat sim is built, else
// the cheetah), for the integration tests.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <string>

#include "train/config.h"
#include "vecenv/vecenv.h"

namespace matgat::test {

// The env the trainer tests run on, or "" when this build has no simulator.
inline std::string trainer_test_env() {
  const auto ids = vecenv_ids();
  for (const char* want : {"smac:3m", "cheetah"})
    if (std::find(ids.begin(), ids.end(), want) != ids.end()) return want;
  return "";
}

inline TrainConfig tiny_config(const std::string& env, int threads) {
  TrainConfig c = default_config(env);
  c.envs = 2;
  c.rollout = 16;
  c.steps = 4 * 32;  // 4 updates
  c.ppo_epoch = 3;
  c.num_mini_batch = 2;
  c.threads = threads;
  c.seed = 11;
  c.n_embd = 32;
  c.eval_episodes = 0;
  c.checkpoint_interval = 2;
  c.progress = false;
  return c;
}

#define MATGAT_NEED_ENV(env)                                                  \
  const std::string env = ::matgat::test::trainer_test_env();                 \
  if (env.empty()) GTEST_SKIP() << "this build has no simulator (vecenv_ids() is empty)"

}  // namespace matgat::test
