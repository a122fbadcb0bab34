#include "vecenv/cheetah/cheetah_options.h"

#include "core/error.h"
#include "vecenv/cheetah/cheetah_model.h"

namespace matgat::cheetah {
namespace {

bool parse_bool(const std::string& key, const std::string& v) {
  if (v == "1" || v == "true") return true;
  if (v == "0" || v == "false") return false;
  throw_config_error(key, "'" + v + "'", "0 or 1");
}

int parse_obsk(const std::string& v) {
  if (v == "0") return 0;
  if (v == "1") return 1;
  throw_config_error("obsk", "'" + v + "'", "0 or 1");
}

int parse_disabled(const std::string& v) {
  std::vector<std::string> names(kPaperJointNames.begin(), kPaperJointNames.end());
  names.push_back("none");
  for (int a = 0; a < kAgents; ++a)
    if (v == kPaperJointNames[a]) return a;
  if (v == "none") return -1;
  throw_unknown_name("disable_joint value", v, names);
}

ActuatorMap parse_map(const std::string& v) {
  if (v == "mamujoco") return ActuatorMap::Mamujoco;
  if (v == "mat") return ActuatorMap::Mat;
  throw_unknown_name("actuator_map value", v, {"mamujoco", "mat"});
}

}  // namespace

const std::vector<std::string>& cheetah_option_keys() {
  static const std::vector<std::string> keys = {"obsk",    "disable_joint", "mask_disabled_obs", "agent_id",
                                                "globals", "zscore",        "actuator_map"};
  return keys;
}

CheetahConfig parse_cheetah_options(const std::vector<std::pair<std::string, std::string>>& kv) {
  CheetahConfig c;
  for (const auto& [k, v] : kv) {
    if (k == "obsk") c.obsk = parse_obsk(v);
    else if (k == "disable_joint") c.disabled_actuator = parse_disabled(v);
    else if (k == "mask_disabled_obs") c.mask_disabled_obs = parse_bool(k, v);
    else if (k == "agent_id") c.agent_id = parse_bool(k, v);
    else if (k == "globals") c.globals = parse_bool(k, v);
    else if (k == "zscore") c.zscore = parse_bool(k, v);
    else if (k == "actuator_map") c.actuator_map = parse_map(v);
    else throw_unknown_name("cheetah option", k, cheetah_option_keys());
  }
  return c;
}

int cheetah_local_width(int obsk) { return obsk == 0 ? 2 : 4; }

int cheetah_obs_width(const CheetahConfig& c) {
  return cheetah_local_width(c.obsk) + (c.globals ? 5 : 0) + (c.agent_id ? kAgents : 0);
}

std::string disabled_joint_name(const CheetahConfig& c) {
  return c.disabled_actuator < 0 ? "none" : kPaperJointNames[c.disabled_actuator];
}

int actuator_of_agent(const CheetahConfig& c, int agent) {
  return c.actuator_map == ActuatorMap::Mat ? kAgentActuatorMat[agent] : kAgentActuatorMamujoco[agent];
}

int agent_of_actuator(const CheetahConfig& c, int act) {
  for (int j = 0; j < kAgents; ++j)
    if (actuator_of_agent(c, j) == act) return j;
  return -1;
}

}  // namespace matgat::cheetah
