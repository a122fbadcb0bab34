#include "vecenv/combat/combat_env.h"

#include <cstdio>
#include <map>

#include "core/error.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat {
namespace {

using combat::CombatSim;

class CombatEnv final : public VecEnv {
 public:
  CombatEnv(const combat::MapDef& def, const EnvOptions& opts, const combat::SimOptions& so, ThreadPool* pool)
      : sim_(def, opts.num_envs, opts.env_offset, so, pool), obs_name_(so.obs == combat::kObsMat ? "mat" : "smac") {
    const combat::MapInfo& m = sim_.map();
    spec_.name = std::string("smac:") + def.name;
    spec_.n_agents = m.n_agents;
    spec_.obs_dim = sim_.obs_dim();
    spec_.state_dim = m.state_dim;
    spec_.action_dim = m.n_actions;
    spec_.discrete = true;
    spec_.episode_limit = def.episode_limit;
    spec_.obs_row_nnz = sim_.obs_row_nnz();  // the observations also as their nonzeros (StepOut::obs_rows)
    spec_.bootstrap_on_timeout = false;  // SMAC/MAT: a timeout is a loss, treated as terminal
    const char* graphs[] = {"sight", "full", "los"};
    graph_name_ = graphs[so.graph];
    invalid_name_ = so.invalid_is_error ? "error" : "stop";
  }
  const EnvSpec& spec() const override { return spec_; }
  int32_t num_envs() const override { return sim_.num_envs(); }
  void reset(uint64_t seed, const StepOut& out) override { sim_.reset(seed, out); }
  void step(const ActionsIn& actions, const StepOut& out) override {
    MATGAT_CHECK(actions.discrete, "smac envs take discrete actions");
    sim_.step(actions.discrete, out);
  }
  bool set_auto_reset(bool on) override {
    sim_.set_auto_reset(on);
    return true;
  }
  std::vector<std::pair<std::string, std::string>> describe() const override;
  CombatSim& sim() { return sim_; }

 private:
  CombatSim sim_;
  EnvSpec spec_;
  std::string obs_name_, graph_name_, invalid_name_;
};

std::string composition(const std::vector<combat::UnitGroup>& g) {
  std::string s;
  for (const auto& u : g) s += (s.empty() ? "" : ", ") + std::to_string(u.count) + " " + combat::unit_stats(u.kind, 0).name;
  return s;
}

std::vector<std::pair<std::string, std::string>> CombatEnv::describe() const {
  const combat::MapInfo& m = sim_.map();
  const char* levels[] = {"level-1 band y 7-24 (full width)", "level-1 octagon x 7-22, y 7-20",
                          "level 1 at y 5-20, level-2 plateau x 7-24, y 13-20, ramps at x 7 and x 25 (y 15-16)"};
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.0f", m.max_reward);
  return {{"allies", composition(m.def->allies)},
          {"enemies", composition(m.def->enemies)},
          {"n_enemies", std::to_string(m.n_enemies)},
          {"obs_layout", obs_name_},
          {"smac_obs_dim", std::to_string(m.smac_obs_dim)},
          {"mat_obs_dim", std::to_string(m.mat_obs_dim)},
          {"obs_row_nnz", std::to_string(sim_.obs_row_nnz())},  // of the layout built (obs_layout)
          {"smac_state_dim", std::to_string(m.state_dim)},
          {"unit_type_bits", std::to_string(m.utb)},
          {"shield_bits_ally", std::to_string(m.sh_a)},
          {"shield_bits_enemy", std::to_string(m.sh_e)},
          {"max_reward", buf},
          {"map_size", "32x32"},
          {"terrain", levels[m.def->terrain]},
          {"game_loops_per_step", "8"},
          {"graph", graph_name_},
          {"invalid_action", invalid_name_}};
}

void parse_option(const std::string& key, const std::string& value, combat::SimOptions& so) {
  auto pick = [&](std::initializer_list<const char*> names) {
    int k = 0;
    std::string list;
    for (const char* n : names) {
      if (value == n) return k;
      list += (list.empty() ? "" : "|") + std::string(n);
      ++k;
    }
    throw_config_error(std::string("env option ") + key, value, list);
  };
  if (key == "obs") so.obs = pick({"mat", "smac"}) == 0 ? combat::kObsMat : combat::kObsSmac;
  else if (key == "graph") so.graph = static_cast<combat::GraphMode>(pick({"sight", "full", "los"}));
  else if (key == "invalid_action") so.invalid_is_error = pick({"error", "stop"}) == 0;
  else if (key == "profile") so.profile = pick({"0", "1"}) == 1;
  else if (key == "stream") so.stream = static_cast<int8_t>(pick({"off", "on", "auto"}) - (value == "auto" ? 3 : 0));
  else if (key == "rows_writer") so.rows_writer = static_cast<int8_t>(pick({"units", "compress", "auto"}) - (value == "auto" ? 3 : 0));
  else throw_unknown_name("smac env option", key, {"obs", "graph", "invalid_action", "profile", "stream", "rows_writer"});
}

}  // namespace

std::vector<std::string> combat_map_names() { return combat::map_names(); }

std::unique_ptr<VecEnv> make_combat_env(const EnvOptions& opts, ThreadPool* pool) {
  const std::string map = opts.id.rfind("smac:", 0) == 0 ? opts.id.substr(5) : opts.id;
  const combat::MapDef* def = combat::find_map(map);
  if (!def) throw_unknown_name("map", map, combat::map_names());
  combat::SimOptions so;
  for (const auto& [k, v] : opts.kv) parse_option(k, v, so);
  return std::make_unique<CombatEnv>(*def, opts, so, pool);
}

combat::CombatSim* combat_sim_of(VecEnv* env) {
  auto* c = dynamic_cast<CombatEnv*>(env);
  return c ? &c->sim() : nullptr;
}

}  // namespace matgat
