// E envs' outputs and actions, sized from their spec: what a render plays with.
#pragma once

#include <cstdint>
#include <vector>

#include "vecenv/vecenv.h"

namespace matgat::render {

struct EnvBatch {
  EnvBatch(const EnvSpec& s, int num_envs)
      : E(num_envs), A(s.n_agents), K(s.action_dim), obs(static_cast<size_t>(E) * A * s.obs_dim),
        state(static_cast<size_t>(E) * s.state_dim), avail(s.discrete ? static_cast<size_t>(E) * A * K : 0),
        active(static_cast<size_t>(E) * A), row_ptr(static_cast<size_t>(E) * A + 1),
        col_idx(static_cast<size_t>(E) * A * A), actions(s.discrete ? static_cast<size_t>(E) * A : 0),
        actions_cont(s.discrete ? 0 : static_cast<size_t>(E) * A * K), reward(static_cast<size_t>(E)),
        terminated(static_cast<size_t>(E)), truncated(static_cast<size_t>(E)), info(static_cast<size_t>(E)) {}
  // Every output, the agent graph included.
  StepOut out() {
    StepOut o;
    o.obs = obs.data();
    o.state = state.empty() ? nullptr : state.data();
    o.avail = avail.empty() ? nullptr : avail.data();
    o.active = active.data();
    o.reward = reward.data();
    o.terminated = terminated.data();
    o.truncated = truncated.data();
    o.info = info.data();
    o.graph = {E * A, E * A * A, row_ptr.data(), col_idx.data()};
    return o;
  }
  ActionsIn in() const {
    ActionsIn a;
    a.discrete = actions.empty() ? nullptr : actions.data();
    a.continuous = actions_cont.empty() ? nullptr : actions_cont.data();
    return a;
  }
  int E, A, K;
  std::vector<float> obs, state;                  // (E, A, O), (E, S)
  std::vector<uint8_t> avail, active;             // (E, A, K) discrete only, (E, A)
  std::vector<int32_t> row_ptr, col_idx, actions; // (E*A + 1), (E*A*A), (E, A) discrete only
  std::vector<float> actions_cont;                // (E, A, K) continuous only
  std::vector<float> reward;                      // (E)
  std::vector<uint8_t> terminated, truncated;     // (E)
  std::vector<EpisodeInfo> info;                  // (E)
};

// Which episodes a render plays: the first episode of each of envs 0 .. episodes-1 of
// env.num_envs envs stepped together (the batch the policy sees), reset with `seed`. With the
// eval envs' options and seed these are the episodes Trainer::evaluate plays.
struct EpisodeBatch {
  EnvOptions env;
  uint64_t seed = 1;
  int episodes = 1;
};

}  // namespace matgat::render
