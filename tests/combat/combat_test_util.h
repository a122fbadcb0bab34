// Shared helpers of the combat tests: caller-owned output buffers and random valid actions.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/rng.h"
#include "vecenv/step_buffers.h"
#include "vecenv/vecenv.h"

namespace matgat::combat::test {

// Every StepOut buffer for E envs of a map (the shared owner type).
using Outputs = StepBuffers;

// A random available action per agent; attacks (and heals) are preferred half of the time so
// that episodes see fights, kills and ends.
inline void random_actions(Rng& rng, const uint8_t* avail, int n_agents, int K, int32_t* actions) {
  for (int i = 0; i < n_agents; ++i) {
    const uint8_t* av = avail + static_cast<size_t>(i) * K;
    int n = 0, n_att = 0;
    for (int a = 0; a < K; ++a) {
      n += av[a];
      n_att += a >= 6 ? av[a] : 0;
    }
    const bool attack = n_att > 0 && rng.uniform() < 0.5f;
    int pick = static_cast<int>(rng.below(static_cast<uint32_t>(attack ? n_att : n)));
    for (int a = attack ? 6 : 0; a < K; ++a)
      if (av[a] && pick-- == 0) {
        actions[i] = a;
        break;
      }
  }
}

}  // namespace matgat::combat::test
