// One env's outputs and actions, sized from its spec: what a render plays with.
#pragma once

#include <cstdint>
#include <vector>

#include "vecenv/vecenv.h"

namespace matgat::render {

struct OneEnv {
  explicit OneEnv(const EnvSpec& s)
      : A(s.n_agents), K(s.action_dim), obs(static_cast<size_t>(A) * s.obs_dim), state(static_cast<size_t>(s.state_dim)),
        avail(s.discrete ? static_cast<size_t>(A) * K : 0), active(static_cast<size_t>(A)),
        row_ptr(static_cast<size_t>(A) + 1), col_idx(static_cast<size_t>(A) * A),
        actions(s.discrete ? static_cast<size_t>(A) : 0), actions_cont(s.discrete ? 0 : static_cast<size_t>(A) * K) {}
  // Every output, the agent graph included.
  StepOut out() {
    StepOut o;
    o.obs = obs.data();
    o.state = state.empty() ? nullptr : state.data();
    o.avail = avail.empty() ? nullptr : avail.data();
    o.active = active.data();
    o.reward = &reward;
    o.terminated = &terminated;
    o.truncated = &truncated;
    o.info = &info;
    o.graph = {A, A * A, row_ptr.data(), col_idx.data()};
    return o;
  }
  ActionsIn in() const {
    ActionsIn a;
    a.discrete = actions.empty() ? nullptr : actions.data();
    a.continuous = actions_cont.empty() ? nullptr : actions_cont.data();
    return a;
  }
  int A, K;
  std::vector<float> obs, state;                  // (A, O), (S)
  std::vector<uint8_t> avail, active;             // (A, K) discrete only, (A)
  std::vector<int32_t> row_ptr, col_idx, actions; // (A + 1), (A * A), (A) discrete only
  std::vector<float> actions_cont;                // (A, K) continuous only
  float reward = 0;
  uint8_t terminated = 0, truncated = 0;
  EpisodeInfo info;
};

}  // namespace matgat::render
