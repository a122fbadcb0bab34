#include "apps/render/replay.h"

#include "apps/render/action_source.h"
#include "apps/render/one_env.h"

#include <cmath>
#include <nlohmann/json.hpp>
#include <vector>

#include "core/error.h"
#include "vecenv/combat/combat_data.h"
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat::render {
namespace {

using nlohmann::json;

const char* kind_letter(combat::UnitKind k) {
  static const char* letters[] = {"m", "M", "V", "S", "Z", "C", "H", "z"};
  return letters[k];
}

json map_json(const combat::CombatSim& sim) {
  const combat::MapInfo& mi = sim.map();
  json levels = json::array(), pathable = json::array();
  for (int c = 0; c < 32 * 32; ++c) {
    levels.push_back(sim.terrain().level(c));
    pathable.push_back(sim.terrain().pathable_at(c % 32 + 0.5f, c / 32 + 0.5f) ? 1 : 0);
  }
  json units = json::array();
  for (int u = 0; u < mi.n_units; ++u) {
    const combat::UnitStats& st = *mi.slot_stats[u];
    units.push_back({{"kind", st.name}, {"letter", kind_letter(mi.slot_kind[u])}, {"side", mi.slot_side[u]},
                     {"radius", st.radius}, {"hp_max", st.hp_max}, {"shield_max", st.shield_max}});
  }
  const combat::MapDef& d = *mi.def;
  return {{"map", d.name}, {"size", combat::kMapSize}, {"agents", mi.n_agents}, {"levels", levels},
          {"pathable", pathable}, {"units", units},
          {"spawns", {{d.ally_spawn_x, d.ally_spawn_y}, {d.enemy_spawn_x, d.enemy_spawn_y}}}};
}

// Positions and health of env 0 now, plus what happened since `prev_*` (volleys, heals).
json frame_json(const combat::CombatSim& sim, const OneEnv& env, const std::vector<float>& prev_cd,
                const std::vector<float>& prev_energy, int episode, int t, double ret) {
  const int U = sim.map().n_units;
  json x = json::array(), y = json::array(), hp = json::array(), sh = json::array(), fire = json::array(),
       heal = json::array(), edges = json::array();
  for (int u = 0; u < U; ++u) {
    const bool alive = sim.unit_alive()[u] != 0;
    x.push_back(std::lround(sim.unit_x()[u] * 100));
    y.push_back(std::lround(sim.unit_y()[u] * 100));
    hp.push_back(alive ? std::lround(sim.unit_hp()[u]) : 0);
    sh.push_back(alive ? std::lround(sim.unit_shield()[u]) : 0);
    const int tgt = sim.unit_target()[u];
    if (!prev_cd.empty() && tgt >= 0 && sim.unit_cooldown()[u] > prev_cd[static_cast<size_t>(u)] + 0.5f)
      fire.push_back({u, tgt});  // the cooldown restarted: a volley left this step
    if (!prev_energy.empty() && tgt >= 0 && sim.unit_order()[u] == combat::kOrderHeal &&
        sim.unit_energy()[u] < prev_energy[static_cast<size_t>(u)] - 1e-4f)
      heal.push_back({u, tgt});
  }
  for (int i = 0; i < env.A; ++i)
    for (int k = env.row_ptr[static_cast<size_t>(i)]; k < env.row_ptr[static_cast<size_t>(i) + 1]; ++k)
      if (env.col_idx[static_cast<size_t>(k)] > i) edges.push_back({i, env.col_idx[static_cast<size_t>(k)]});
  return {{"ep", episode}, {"t", t}, {"x", x}, {"y", y}, {"hp", hp}, {"sh", sh}, {"fire", fire}, {"heal", heal},
          {"edges", edges}, {"r", std::round(env.reward * 1000) / 1000}, {"ret", std::round(ret * 1000) / 1000}};
}

std::string outcome_of(const EpisodeInfo& info) {
  if (info.won) return "won";
  if (info.timeout) return "timeout";
  return info.dead_allies > 0 && info.dead_enemies > 0 && info.dead_allies == info.dead_enemies ? "draw or lost" : "lost";
}

}  // namespace

Replay record_smac_replay(const ReplayOptions& opt) {
  EnvOptions eo;
  eo.id = "smac:" + opt.map;
  eo.num_envs = 1;
  std::unique_ptr<ActionSource> source;
  if (!opt.checkpoint.empty()) {
    // The env as the policy was trained on it (its graph mode included).
    CheckpointEnv trained;
    source = make_checkpoint_source(opt.checkpoint, eo.id, &trained);
    eo.kv = trained.env_opts;
  }
  bool has_graph = false;
  for (const auto& [k, v] : eo.kv) has_graph |= k == "graph";
  if (!has_graph) eo.kv.emplace_back("graph", opt.graph);
  auto env = make_combat_env(eo, nullptr);
  const combat::CombatSim* sim = combat_sim_of(env.get());
  MATGAT_CHECK(sim != nullptr, "make_combat_env did not return the combat simulator");
  if (!source) source = make_scripted_source(opt.policy, env->spec(), opt.seed);
  OneEnv one(env->spec());
  const StepOut out = one.out();
  const int U = sim->map().n_units;

  json frames = json::array(), outcomes = json::array();
  Replay replay;
  int64_t step = 0;
  env->reset(opt.seed, out);
  for (int ep = 0; ep < opt.episodes; ++ep) {
    double ret = 0;
    frames.push_back(frame_json(*sim, one, {}, {}, ep, 0, ret));
    for (int t = 1;; ++t) {
      const std::vector<float> prev_cd(sim->unit_cooldown(), sim->unit_cooldown() + U);
      const std::vector<float> prev_energy(sim->unit_energy(), sim->unit_energy() + U);
      source->choose(one.obs.data(), one.avail.data(), out.graph.view(), static_cast<uint64_t>(step++),
                     one.actions.data(), nullptr);
      env->step(one.in(), out);
      ret += one.reward;
      if (one.info.finished) {
        // The env has already reset itself: the episode's result closes it, no new positions.
        outcomes.push_back({{"ep", ep}, {"t", t}, {"outcome", outcome_of(one.info)}, {"return", one.info.episode_return},
                            {"dead_allies", one.info.dead_allies}, {"dead_enemies", one.info.dead_enemies}});
        replay.episodes_won += one.info.won;
        break;
      }
      frames.push_back(frame_json(*sim, one, prev_cd, prev_energy, ep, t, ret));
    }
  }
  replay.frames = static_cast<int>(frames.size());
  json data = map_json(*sim);
  data["policy"] = source->describe();
  data["graph"] = opt.graph;
  data["seed"] = opt.seed;
  data["frames"] = std::move(frames);
  data["outcomes"] = std::move(outcomes);
  replay.html = replay_page("matgat replay: " + opt.map, data.dump());
  return replay;
}

}  // namespace matgat::render
