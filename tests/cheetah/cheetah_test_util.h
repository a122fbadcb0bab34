// Shared helpers for the cheetah tests: caller-owned output buffers and a plain reference stepper.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "core/rng.h"
#include "vecenv/cheetah/cheetah_sim.h"
#include "vecenv/step_buffers.h"

namespace matgat::cheetah::test {

// Every StepOut buffer for E envs of a cheetah spec (the shared owner type).
using Outputs = StepBuffers;

inline EnvOptions cheetah_options(int envs, std::vector<std::pair<std::string, std::string>> kv = {}) {
  EnvOptions o;
  o.id = "cheetah";
  o.num_envs = envs;
  o.kv = std::move(kv);
  return o;
}

// Uniform random actions in [lo, hi) for E envs from a test stream.
inline void random_actions(Rng& rng, std::vector<float>& act, float lo = -1.f, float hi = 1.f) {
  for (auto& a : act) a = rng.uniform(lo, hi);
}

// One env step by plain MuJoCo calls (the reference the batched env must equal bit for bit):
// ctrl = clip(a) through the actuator map, disabled actuator 0, frame_skip mj_steps; returns
// gym's reward computed in the same operation order.
inline double reference_step(const mjModel* m, mjData* d, const CheetahConfig& c, const float* act) {
  double sq = 0;
  for (int j = 0; j < kAgents; ++j) {
    const int u = actuator_of_agent(c, j);
    if (actuator_disabled(c, u)) {
      d->ctrl[u] = 0;
      continue;
    }
    d->ctrl[u] = std::clamp(act[j], -1.f, 1.f);
    const double r = act[j];
    sq += r * r;
  }
  const double x0 = d->qpos[0];
  for (int k = 0; k < kFrameSkip; ++k) mj_step(m, d);
  return (d->qpos[0] - x0) / kDt - kCtrlCostWeight * sq;
}

}  // namespace matgat::cheetah::test
