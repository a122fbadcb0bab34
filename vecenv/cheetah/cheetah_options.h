// Options of the cheetah env, parsed and validated from EnvOptions::kv (docs/cheetah.md).
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace matgat::cheetah {

enum class ActuatorMap { Mamujoco, Mat };

struct CheetahConfig {
  int obsk = 0;                 // 0: own joint (MAT's train_mujoco.sh); 1: + neighbours' qpos
  // Actuators (XML order) held at zero torque, bit u = actuator u; 0 = none. The paper disables
  // one; repeated disable_joint keys (or a comma list) add more.
  uint32_t disabled_mask = 0;
  bool mask_disabled_obs = false;  // zero the disabled agents' obs and drop their graph edges
  bool agent_id = true;         // append the 6-dim agent one-hot (MAT)
  bool globals = true;          // append the 5 root globals (MAT)
  bool zscore = true;           // z-score each agent's obs vector and the state (MAT)
  ActuatorMap actuator_map = ActuatorMap::Mamujoco;  // each agent drives its own joint
};

// The valid option keys, in documentation order.
const std::vector<std::string>& cheetah_option_keys();

// Parses "key=value" pairs; an unknown key or bad value throws matgat::Error naming it.
CheetahConfig parse_cheetah_options(const std::vector<std::pair<std::string, std::string>>& kv);

// Per-agent obs width O for a config (local block, globals, pad, one-hot).
int cheetah_local_width(int obsk);
int cheetah_obs_width(const CheetahConfig& c);

bool actuator_disabled(const CheetahConfig& c, int act);

// The paper labels of the disabled joints, comma-separated, or "none".
std::string disabled_joint_name(const CheetahConfig& c);

// The agent whose action drives actuator `act` under the config's map.
int agent_of_actuator(const CheetahConfig& c, int act);
// The actuator driven by agent `agent` under the config's map.
int actuator_of_agent(const CheetahConfig& c, int agent);

}  // namespace matgat::cheetah
