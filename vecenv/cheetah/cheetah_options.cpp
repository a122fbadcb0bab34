#include "vecenv/cheetah/cheetah_options.h"

#include <algorithm>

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

// One paper label (back_thigh ... fore_foot) as an actuator index, or -1 for "none".
int parse_joint_label(const std::string& v) {
  std::vector<std::string> names(kPaperJointNames.begin(), kPaperJointNames.end());
  names.push_back("none");
  for (int a = 0; a < kAgents; ++a)
    if (v == kPaperJointNames[a]) return a;
  if (v == "none") return -1;
  throw_unknown_name("disable_joint value", v, names);
}

// "back_foot" or "back_foot,fore_shin" added to the mask; "none" alone clears it.
uint32_t parse_disabled(const std::string& v, uint32_t mask) {
  if (v == "none") return 0;
  size_t start = 0;
  while (start <= v.size()) {
    const size_t comma = std::min(v.find(',', start), v.size());
    const int a = parse_joint_label(v.substr(start, comma - start));
    if (a < 0) throw_config_error("disable_joint", "'" + v + "'", "joint labels, or 'none' alone");
    mask |= 1u << a;
    start = comma + 1;
  }
  return mask;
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
    else if (k == "disable_joint") c.disabled_mask = parse_disabled(v, c.disabled_mask);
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

bool actuator_disabled(const CheetahConfig& c, int act) { return (c.disabled_mask >> act) & 1u; }

std::string disabled_joint_name(const CheetahConfig& c) {
  std::string names;
  for (int a = 0; a < kAgents; ++a)
    if (actuator_disabled(c, a)) names += (names.empty() ? "" : ",") + std::string(kPaperJointNames[a]);
  return names.empty() ? "none" : names;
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
