// The SMAC re-creation as a VecEnv: "smac:MAP" for the 12 maps of spec §2.
// Options (EnvOptions::kv): obs=mat|smac (default mat, MAT's layout that training uses),
// graph=sight|full|los (default sight), invalid_action=error|stop (default error),
// profile=0|1 (time Embree calls; default 0). See docs/combat.md.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "vecenv/vecenv.h"

namespace matgat {

namespace combat {
class CombatSim;
}

std::vector<std::string> combat_map_names();
std::unique_ptr<VecEnv> make_combat_env(const EnvOptions& opts, ThreadPool* pool);

// The simulator behind a VecEnv made by make_combat_env (nullptr for any other env): for
// benchmarks (Embree share of the step) and tests.
combat::CombatSim* combat_sim_of(VecEnv* env);

}  // namespace matgat
