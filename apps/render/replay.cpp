#include "apps/render/replay.h"

#include "apps/render/action_source.h"
#include "apps/render/env_batch.h"

#include <algorithm>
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

// Positions and health of env e now, plus what happened since `prev_*` (volleys, heals).
json frame_json(const combat::CombatSim& sim, const EnvBatch& b, int e, const float* prev_cd, const float* prev_energy,
                const int16_t* prev_target, const uint8_t* prev_alive, int episode, int t, double ret, bool terminal) {
  const int U = sim.map().n_units, A = b.A;
  const size_t o = static_cast<size_t>(e) * U;
  json x = json::array(), y = json::array(), hp = json::array(), sh = json::array(), fire = json::array(),
       heal = json::array(), edges = json::array();
  for (int u = 0; u < U; ++u) {
    const bool alive = sim.unit_alive()[o + u] != 0;
    x.push_back(std::lround(sim.unit_x()[o + u] * 100));
    y.push_back(std::lround(sim.unit_y()[o + u] * 100));
    hp.push_back(alive ? std::lround(sim.unit_hp()[o + u]) : 0);
    sh.push_back(alive ? std::lround(sim.unit_shield()[o + u]) : 0);
    // the volley's target: a target that died this step (the unit has dropped or replaced it;
    // one volley per step at most, cooldowns outlast a step), else the current one
    const int now = sim.unit_target()[o + u], before = prev_target ? prev_target[o + u] : -1;
    const bool before_died = before >= 0 && !sim.unit_alive()[o + before] && prev_alive && prev_alive[o + before];
    const int tgt = before_died || now < 0 ? before : now;
    if (prev_cd && tgt >= 0 && sim.unit_cooldown()[o + u] > prev_cd[o + u] + 0.5f)
      fire.push_back({u, tgt});  // the cooldown restarted: a volley left this step
    if (prev_energy && tgt >= 0 && sim.unit_order()[o + u] == combat::kOrderHeal &&
        sim.unit_energy()[o + u] < prev_energy[o + u] - 1e-4f)
      heal.push_back({u, tgt});
  }
  // the step's graph rows of env e, as local agent ids (i < j once)
  const int base = e * A;
  for (int i = 0; i < A; ++i)
    for (int k = b.row_ptr[static_cast<size_t>(base + i)]; k < b.row_ptr[static_cast<size_t>(base + i) + 1]; ++k)
      if (b.col_idx[static_cast<size_t>(k)] - base > i) edges.push_back({i, b.col_idx[static_cast<size_t>(k)] - base});
  json f = {{"ep", episode}, {"t", t}, {"x", x}, {"y", y}, {"hp", hp}, {"sh", sh}, {"fire", fire}, {"heal", heal},
            {"edges", edges}, {"r", std::round(b.reward[static_cast<size_t>(e)] * 1000) / 1000},
            {"ret", std::round(ret * 1000) / 1000}};
  if (terminal) f["end"] = 1;
  return f;
}

std::string outcome_of(const EpisodeInfo& info) {
  if (info.won) return "won";
  if (info.timeout) return "timeout";
  return info.dead_allies > 0 && info.dead_enemies > 0 && info.dead_allies == info.dead_enemies ? "draw or lost" : "lost";
}

// A finished env plays on until the batch is done: give it an allowed action (first available).
void idle_finished(const EnvBatch& b, const std::vector<uint8_t>& done, std::vector<int32_t>& actions) {
  for (int e = 0; e < b.E; ++e) {
    if (!done[static_cast<size_t>(e)]) continue;
    for (int i = 0; i < b.A; ++i) {
      const size_t a = static_cast<size_t>(e) * b.A + i;
      for (int k = 0; k < b.K; ++k)
        if (b.avail[a * b.K + k]) {
          actions[a] = k;
          break;
        }
    }
  }
}

std::string graph_option(const EnvOptions& eo) {
  for (const auto& [k, v] : eo.kv)
    if (k == "graph") return v;
  return "sight";
}

}  // namespace

Replay record_smac_replay(const EpisodeBatch& batch, ActionSource& source, const std::string& title) {
  auto env = make_combat_env(batch.env, nullptr);
  const combat::CombatSim* sim = combat_sim_of(env.get());
  MATGAT_CHECK(sim != nullptr, "make_combat_env did not return the combat simulator");
  MATGAT_CHECK(env->set_auto_reset(false), "the combat env cannot keep its terminal state");
  MATGAT_CHECK(batch.episodes >= 1 && batch.episodes <= env->num_envs(), "replay of ", batch.episodes,
               " episodes from a batch of ", env->num_envs(), " envs");
  const int E = env->num_envs(), N = batch.episodes, U = sim->map().n_units;
  EnvBatch b(env->spec(), E);
  const StepOut out = b.out;
  env->reset(batch.seed, out);

  // per recorded episode: its frames, return and outcome
  std::vector<json> frames(static_cast<size_t>(N), json::array());
  std::vector<double> ret(static_cast<size_t>(N), 0.0);
  std::vector<uint8_t> done(static_cast<size_t>(E), 0);
  json outcomes = json::array();
  Replay replay;
  for (int e = 0; e < N; ++e) frames[static_cast<size_t>(e)].push_back(frame_json(*sim, b, e, nullptr, nullptr, nullptr, nullptr, e, 0, 0, false));
  std::vector<float> prev_cd(static_cast<size_t>(E) * U), prev_energy(static_cast<size_t>(E) * U);  // (E, U)
  std::vector<int16_t> prev_target(static_cast<size_t>(E) * U);                                     // (E, U)
  std::vector<uint8_t> prev_alive(static_cast<size_t>(E) * U);                                      // (E, U)
  int open = N;
  const int64_t limit = int64_t{env->spec().episode_limit} + 2;
  for (int64_t step = 0; open > 0 && step < limit; ++step) {
    std::copy(sim->unit_cooldown(), sim->unit_cooldown() + prev_cd.size(), prev_cd.begin());
    std::copy(sim->unit_energy(), sim->unit_energy() + prev_energy.size(), prev_energy.begin());
    std::copy(sim->unit_target(), sim->unit_target() + prev_target.size(), prev_target.begin());
    std::copy(sim->unit_alive(), sim->unit_alive() + prev_alive.size(), prev_alive.begin());
    source.choose(E, b.obs.data(), b.avail.data(), out.graph.view(), static_cast<uint64_t>(step), b.actions.data(), nullptr);
    idle_finished(b, done, b.actions);
    env->step(b.in(), out);
    for (int e = 0; e < E; ++e) {
      const size_t k = static_cast<size_t>(e);
      if (done[k]) continue;
      const EpisodeInfo& info = b.info[k];
      done[k] = info.finished;
      if (e >= N) continue;
      ret[k] += b.reward[k];
      const int t = static_cast<int>(step) + 1;
      // the env kept its terminal state: the last frame shows the final volley and the dead
      frames[k].push_back(frame_json(*sim, b, e, prev_cd.data(), prev_energy.data(), prev_target.data(), prev_alive.data(), e, t, ret[k],
                                        info.finished));
      if (!info.finished) continue;
      outcomes.push_back({{"ep", e}, {"t", t}, {"outcome", outcome_of(info)}, {"return", info.episode_return},
                          {"dead_allies", info.dead_allies}, {"dead_enemies", info.dead_enemies}});
      replay.episodes_won += info.won;
      --open;
    }
  }
  MATGAT_CHECK(open == 0, open, " replay episodes did not finish within the episode limit");
  json all = json::array();
  for (auto& f : frames)
    for (auto& x : f) all.push_back(std::move(x));
  replay.frames = static_cast<int>(all.size());
  json data = map_json(*sim);
  data["policy"] = source.describe();
  data["graph"] = graph_option(batch.env);
  data["seed"] = batch.seed;
  data["frames"] = std::move(all);
  data["outcomes"] = std::move(outcomes);
  replay.html = replay_page(title, data.dump());
  return replay;
}

Replay record_smac_replay(const ReplayOptions& opt) {
  EpisodeBatch batch;
  batch.env.id = "smac:" + opt.map;
  batch.env.num_envs = opt.episodes;
  batch.seed = opt.seed;
  batch.episodes = opt.episodes;
  std::unique_ptr<ActionSource> source;
  if (!opt.checkpoint.empty()) {
    // The env as the policy was trained on it (its graph mode included).
    CheckpointEnv trained;
    source = make_checkpoint_source(opt.checkpoint, batch.env.id, &trained, opt.episodes);
    batch.env.kv = trained.env_opts;
  }
  bool has_graph = false;
  for (const auto& [k, v] : batch.env.kv) has_graph |= k == "graph";
  if (!has_graph) batch.env.kv.emplace_back("graph", opt.graph);
  if (!source) {
    // the map is checked (did you mean) before the policy
    auto probe = make_combat_env({batch.env.id, 1, 0, batch.env.kv}, nullptr);
    source = make_scripted_source(opt.policy, probe->spec(), opt.seed);
  }
  return record_smac_replay(batch, *source, "matgat replay: " + opt.map);
}

}  // namespace matgat::render
