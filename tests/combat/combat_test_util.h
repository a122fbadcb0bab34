// Shared helpers of the combat tests: caller-owned output buffers and random valid actions.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/rng.h"
#include "vecenv/vecenv.h"

namespace matgat::combat::test {

struct Outputs {
  std::vector<float> obs, state, reward;
  std::vector<uint8_t> avail, active, terminated, truncated;
  std::vector<EpisodeInfo> info;
  std::vector<int32_t> row_ptr, col_idx;
  StepOut out;
  int E, A, O, S, K;

  Outputs(const EnvSpec& s, int num_envs, bool graph = true)
      : E(num_envs), A(s.n_agents), O(s.obs_dim), S(s.state_dim), K(s.action_dim) {
    obs.assign(static_cast<size_t>(E) * A * O, 0);
    state.assign(static_cast<size_t>(E) * S, 0);
    reward.assign(E, 0);
    avail.assign(static_cast<size_t>(E) * A * K, 0);
    active.assign(static_cast<size_t>(E) * A, 0);
    terminated.assign(E, 0);
    truncated.assign(E, 0);
    info.assign(E, EpisodeInfo{});
    out.obs = obs.data();
    out.state = state.data();
    out.avail = avail.data();
    out.active = active.data();
    out.reward = reward.data();
    out.terminated = terminated.data();
    out.truncated = truncated.data();
    out.info = info.data();
    if (graph) {
      row_ptr.assign(static_cast<size_t>(E) * A + 1, 0);
      col_idx.assign(static_cast<size_t>(E) * A * A, 0);
      out.graph.n_rows = E * A;
      out.graph.capacity = E * A * A;
      out.graph.row_ptr = row_ptr.data();
      out.graph.col_idx = col_idx.data();
    }
  }
  const float* obs_of(int e, int i) const { return &obs[(static_cast<size_t>(e) * A + i) * O]; }
  const uint8_t* avail_of(int e, int i) const { return &avail[(static_cast<size_t>(e) * A + i) * K]; }
};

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
