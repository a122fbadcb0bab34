// E envs' outputs and actions, sized from their spec: what a render plays with.
#pragma once

#include <cstdint>
#include <vector>

#include "vecenv/step_buffers.h"
#include "vecenv/vecenv.h"

namespace matgat::render {

struct EnvBatch : StepBuffers {
  // every output, the agent graph included, and room for one step's actions
  EnvBatch(const EnvSpec& s, int num_envs)
      : StepBuffers(s, num_envs), actions(s.discrete ? size_t(E) * A : 0),
        actions_cont(s.discrete ? 0 : size_t(E) * A * K) {}
  ActionsIn in() const {
    ActionsIn a;
    a.discrete = actions.empty() ? nullptr : actions.data();
    a.continuous = actions_cont.empty() ? nullptr : actions_cont.data();
    return a;
  }
  std::vector<int32_t> actions;      // (E, A) discrete only
  std::vector<float> actions_cont;   // (E, A, K) continuous only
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
