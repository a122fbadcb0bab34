#include "combat_reference.h"

#include <algorithm>
#include <cmath>

#include "vecenv/combat/combat_sim.h"

namespace matgat::combat::ref {

RefEnv::RefEnv(const MapDef& def, bool mat_obs, int graph_mode, uint64_t seed, uint64_t stream)
    : map_(build_map_info(def)), terrain_(def), mat_obs_(mat_obs), graph_mode_(graph_mode), rng_(seed, stream) {
  units_.resize(map_.n_units);
  last_action_.assign(map_.n_agents, -1);
  want_x_.assign(map_.n_units, 0);
  want_y_.assign(map_.n_units, 0);
  fire_at_.assign(map_.n_units, -1);
  heal_at_.assign(map_.n_units, -1);
  start_episode();
  write_output();
}

void RefEnv::start_episode() {
  for (int u = 0; u < map_.n_units; ++u) {
    Unit& n = units_[u];
    n = Unit{};
    n.st = map_.slot_stats[u];
    n.kind = map_.slot_kind[u];
    n.side = map_.slot_side[u];
    n.type_id = map_.slot_type_id[u];
    n.x = map_.spawn_x[u];
    n.y = map_.spawn_y[u];
    n.hp = n.st->hp_max;
    n.shield = n.st->shield_max;
    n.energy = n.st->healer ? 50.0f : 0.0f;
    n.goal_x = map_.def->attack_x;
    n.goal_y = map_.def->attack_y;
    n.alive = true;
    n.order = n.side == 1 ? 4 : 0;
  }
  std::fill(last_action_.begin(), last_action_.end(), -1);
  steps_ = 0;
  invalid_ = 0;
  ret_ = 0;
}

float RefEnv::dist(const Unit& a, const Unit& b) const {
  const float dx = b.x - a.x, dy = b.y - a.y;
  return std::sqrt(std::fma(dy, dy, dx * dx));
}

void RefEnv::command(int i, int a) {
  Unit& me = units_[i];
  last_action_[i] = a;
  if (!me.alive || a == 0) return;
  if (a == 1) {
    me.order = 0;
    return;
  }
  if (a >= 2 && a <= 5) {
    float gx = me.x, gy = me.y;
    if (a == 2) gy = me.y + 2.0f;
    if (a == 3) gy = me.y + -2.0f;
    if (a == 4) gx = me.x + 2.0f;
    if (a == 5) gx = me.x + -2.0f;
    me.order = 1;
    me.goal_x = gx;
    me.goal_y = gy;
    return;
  }
  if (me.st->healer) {
    me.order = 3;
    me.target = a - 6;
    return;
  }
  const int t = map_.n_agents + a - 6;
  const bool can = units_[t].st->layer == kLayerAir ? me.st->hits_air : me.st->hits_ground;
  me.order = can ? 2 : 0;
  if (can) me.target = t;
}

void RefEnv::step(const int32_t* actions) {
  const int A = map_.n_agents, N = map_.n_enemies;
  std::vector<float> before(N);
  std::vector<bool> was_alive(N);
  for (int k = 0; k < N; ++k) {
    before[k] = units_[A + k].hp + units_[A + k].shield;
    was_alive[k] = units_[A + k].alive;
  }
  for (int i = 0; i < A; ++i) {
    int a = actions[i];
    if (a < 0 || a >= map_.n_actions || !out_.avail[i * map_.n_actions + a]) {
      ++invalid_;
      a = units_[i].alive ? 1 : 0;
    }
    command(i, a);
  }
  for (int l = 0; l < 8; ++l) game_loop();

  // reward and the end of the episode
  float de = 0, dd = 0;
  int e_alive = 0, a_alive = 0, a_dead = 0, e_dead = 0;
  int only = -1;
  for (int k = 0; k < N; ++k) {
    const Unit& n = units_[A + k];
    if (n.alive) {
      ++e_alive;
      only = A + k;
    } else {
      ++e_dead;
    }
    if (!was_alive[k]) continue;
    if (n.alive) de += before[k] - (n.hp + n.shield);
    else {
      de += before[k];
      dd += 10.0f;
    }
  }
  for (int i = 0; i < A; ++i) {
    if (!units_[i].alive) ++a_dead;
    else if (!(map_.mmm && units_[i].kind == kMedivac)) ++a_alive;
  }
  if (map_.mmm && e_alive == 1 && units_[only].kind == kMedivac) e_alive = 0;
  float r = std::fabs(de + dd);
  ++steps_;
  bool term = false, win = false, tout = false;
  if (a_alive == 0 || e_alive == 0) {
    term = true;
    win = a_alive > 0;
    if (win) r += 200.0f;
  } else if (steps_ >= map_.def->episode_limit) {
    tout = true;
  }
  r = r / (map_.max_reward / 20.0f);
  ret_ += r;
  EpisodeInfo info;
  if (term || tout) {
    info.finished = 1;
    info.won = win;
    info.timeout = tout;
    info.episode_return = ret_;
    info.episode_length = steps_;
    info.dead_allies = a_dead;
    info.dead_enemies = e_dead;
    info.invalid_actions = invalid_;
    start_episode();
  }
  write_output();
  out_.reward = r;
  out_.terminated = term;
  out_.truncated = tout;
  out_.info = info;
}

void RefEnv::game_loop() {
  const int U = map_.n_units;
  for (int u = 0; u < U; ++u) think(u);
  // volleys and heals in unit order
  for (int u = 0; u < U; ++u) {
    Unit& me = units_[u];
    if (fire_at_[u] >= 0) {
      const int t = fire_at_[u];
      const float base = me.st->damage;
      float amount = base;
      if (units_[t].st->attrs & me.st->bonus_attr) amount = base + me.st->bonus;
      float ux = 0, uy = 0;
      if (me.kind == kColossus) {
        const float dx = units_[t].x - me.x, dy = units_[t].y - me.y;
        const float d = std::sqrt(std::fma(dy, dy, dx * dx));
        if (d > 1e-6f) {
          ux = dx / d;
          uy = dy / d;
        } else {
          ux = 1.0f;
          uy = 0.0f;
        }
      }
      for (int k = 0; k < me.st->attacks; ++k) {
        strike(t, amount, u);
        if (me.kind != kColossus) continue;
        for (int v = 0; v < U; ++v) {
          const Unit& o = units_[v];
          if (v == t || o.side != units_[t].side || !o.alive || o.st->layer == kLayerAir) continue;
          const float rx = o.x - units_[t].x, ry = o.y - units_[t].y;
          const float along = -uy * rx + ux * ry;
          const float across = ux * rx + uy * ry;
          if (std::fabs(along) <= 1.4f && std::fabs(across) <= o.st->radius)
            strike(v, (o.st->attrs & me.st->bonus_attr) ? base + me.st->bonus : base + 0.0f, u);
        }
      }
      me.cooldown = me.st->cooldown + static_cast<float>(static_cast<int>(rng_.below(4)) - 1);
    }
    if (heal_at_[u] >= 0) {
      Unit& t = units_[heal_at_[u]];
      float amount = 9.0f / 16.0f;
      amount = std::min(amount, t.st->hp_max - t.hp);
      amount = std::min(amount, me.energy * 3.0f);
      t.hp += amount;
      me.energy = std::max(0.0f, me.energy - amount * (1.0f / 3.0f));
    }
  }
  for (Unit& n : units_)
    if (n.alive && n.hp <= 0) {
      n.alive = false;
      n.hp = 0;
      n.shield = 0;
      n.order = 0;
      n.target = -1;
      n.hit_by = -1;
    }
  move_all();
  // separation from the positions at the start of the pass
  std::vector<float> px(U, 0.0f), py(U, 0.0f);
  for (int i = 0; i < U; ++i)
    for (int j = i + 1; j < U; ++j) {
      const Unit &a = units_[i], &b = units_[j];
      if (!a.alive || !b.alive || a.st->layer != b.st->layer) continue;
      const float R = a.st->sep_radius + b.st->sep_radius;
      const float dx = b.x - a.x, dy = b.y - a.y;
      if (std::fabs(dx) >= R || std::fabs(dy) >= R) continue;
      // explicit fused multiply-adds: the SoA step computes these 8 pairs at a time
      const float d2 = std::fma(dy, dy, dx * dx);
      if (!(d2 < R * R)) continue;
      const float d = std::sqrt(d2);
      float nx = 1.0f, ny = 0.0f;
      if (d > 1e-6f) {
        nx = dx / d;
        ny = dy / d;
      }
      const float push = (R - d) * 0.5f;
      px[i] = std::fma(-nx, push, px[i]);
      py[i] = std::fma(-ny, push, py[i]);
      px[j] = std::fma(nx, push, px[j]);
      py[j] = std::fma(ny, push, py[j]);
    }
  want_x_ = px;
  want_y_ = py;
  move_all();
  for (Unit& n : units_) {
    if (!n.alive) continue;
    if (n.cooldown > 0) n.cooldown -= 1;
    if (n.calm < (1 << 20)) n.calm += 1;
    if (n.st->shield_max > 0 && n.calm >= 160 && n.shield < n.st->shield_max)
      n.shield = std::min(n.st->shield_max, n.shield + 2.0f / 16.0f);
    if (n.st->hp_regen > 0 && n.hp < n.st->hp_max) n.hp = std::min(n.st->hp_max, n.hp + n.st->hp_regen);
    if (n.st->healer) n.energy = std::min(200.0f, n.energy + 0.5625f / 16.0f);
  }
}

void RefEnv::strike(int t, float amount, int by) {
  Unit& n = units_[t];
  n.calm = 0;
  n.hit_by = by;
  if (n.shield >= amount) {
    n.shield -= amount;
    return;
  }
  const bool shielded = n.shield > 0;
  const float rest = amount - n.shield;
  n.shield = 0;
  n.hp -= std::max(rest - n.st->armor, shielded ? 0.0f : 0.5f);
}

void RefEnv::pick_target(int u) {
  Unit& me = units_[u];
  const float s2 = me.st->sight * me.st->sight;
  auto d2 = [&](const Unit& o) {
    const float dx = o.x - me.x, dy = o.y - me.y;
    return std::fma(dy, dy, dx * dx);
  };
  if (me.st->healer) {
    if (me.target >= 0) {
      const Unit& t = units_[me.target];
      if (!t.alive || !(t.hp < t.st->hp_max) || d2(t) > s2) me.target = -1;
    }
    if (me.target >= 0) return;
    float best = s2;
    for (int v = map_.n_agents; v < map_.n_units; ++v) {
      const Unit& o = units_[v];
      if (v == u || !o.alive || !(o.st->attrs & kAttrBio) || !(o.hp < o.st->hp_max)) continue;
      const float q = d2(o);
      if (q < best || (q == best && me.target < 0)) {
        me.target = v;
        best = q;
      }
    }
    return;
  }
  // an armed enemy: allies in sight, and for one second the ally that last hit it, are candidates
  const int attacker = me.calm < 16 ? me.hit_by : -1;
  auto candidate = [&](int v) {
    const Unit& o = units_[v];
    if (!o.alive || !(o.st->layer == kLayerAir ? me.st->hits_air : me.st->hits_ground)) return false;
    return d2(o) < s2 || v == attacker;
  };
  auto in_range = [&](const Unit& o) {
    const float reach = me.st->range + 1e-4f + me.st->radius + o.st->radius;
    return d2(o) <= reach * reach;
  };
  // a target still in weapon range is kept
  if (me.target >= 0 && candidate(me.target) && in_range(units_[me.target])) return;
  // else the best candidate: healing healers and armed units, then in weapon range, then nearest
  me.target = -1;
  int best_rank = -1;
  float best_d2 = 0;
  for (int v = 0; v < map_.n_agents; ++v) {
    if (!candidate(v)) continue;
    const Unit& o = units_[v];
    const bool threat = o.st->healer ? heal_at_[v] >= 0 : true;
    const int rank = (threat ? 2 : 0) + (in_range(o) ? 1 : 0);
    const float q = d2(o);
    if (rank > best_rank || (rank == best_rank && q < best_d2)) {
      me.target = v;
      best_rank = rank;
      best_d2 = q;
    }
  }
}

void RefEnv::think(int u) {
  Unit& me = units_[u];
  want_x_[u] = 0;
  want_y_[u] = 0;
  fire_at_[u] = -1;
  heal_at_[u] = -1;
  if (!me.alive) return;
  if (me.order == 4) {
    pick_target(u);
    if (me.target >= 0) {
      go_for(u, me.target, me.st->healer);
      return;
    }
    float gx = me.goal_x, gy = me.goal_y;
    if (map_.def->attack_colossi)
      for (int v = 0; v < map_.n_agents; ++v)
        if (units_[v].alive) {
          gx = units_[v].x;
          gy = units_[v].y;
          break;
        }
    const float dx = gx - me.x, dy = gy - me.y;
    const float d = std::sqrt(std::fma(dy, dy, dx * dx));
    if (d > 0.5f) head_to(u, gx, gy, d);
  } else if (me.order == 1) {
    const float dx = me.goal_x - me.x, dy = me.goal_y - me.y;
    const float d = std::sqrt(std::fma(dy, dy, dx * dx));
    if (d <= me.st->speed) {
      want_x_[u] = dx;
      want_y_[u] = dy;
      me.order = 0;
    } else {
      want_x_[u] = dx / d * me.st->speed;
      want_y_[u] = dy / d * me.st->speed;
    }
  } else if (me.order == 2 || me.order == 3) {
    if (!units_[me.target].alive) {
      me.order = 0;
      return;
    }
    go_for(u, me.target, me.order == 3);
  }
}

void RefEnv::go_for(int u, int t, bool heal) {
  Unit& me = units_[u];
  const Unit& o = units_[t];
  const float gap = dist(me, o) - me.st->radius - o.st->radius;
  if (gap <= me.st->range + 1e-4f) {
    if (heal && o.hp < o.st->hp_max && me.energy > 0) heal_at_[u] = t;
    if (!heal && me.cooldown <= 0) fire_at_[u] = t;
    return;
  }
  head_to(u, o.x, o.y, gap - me.st->range);
}

void RefEnv::head_to(int u, float tx, float ty, float limit) {
  const Unit& me = units_[u];
  float aim_x = tx, aim_y = ty;
  float step = std::min(me.st->speed, limit);
  if (terrain_.has_cliffs() && me.st->layer == kLayerGround && !me.st->cliff_walker) {
    const int from = Terrain::cell(me.x, me.y), to = Terrain::cell(tx, ty);
    const int grid = terrain_.path_steps(to, from);
    const int straight = std::max(std::abs(from % 32 - to % 32), std::abs(from / 32 - to / 32));
    if (from != to && grid < 255 && grid > straight) {
      const int n = terrain_.path_next(to, from);
      aim_x = static_cast<float>(n % 32) + 0.5f;
      aim_y = static_cast<float>(n / 32) + 0.5f;
      step = me.st->speed;
    }
  }
  const float dx = aim_x - me.x, dy = aim_y - me.y;
  const float d = std::sqrt(std::fma(dy, dy, dx * dx));
  if (!(d > 1e-6f) || !(step > 0)) return;
  step = std::min(step, d);
  want_x_[u] = dx / d * step;
  want_y_[u] = dy / d * step;
}

bool RefEnv::is_blocked(const Unit& n, float dx, float dy) const {
  return terrain_.blocked(n.st->cliff_walker ? kSceneWalker : kSceneGround, n.x, n.y, 0.5f, dx, dy);
}

// Each living unit takes its wanted displacement; a ground move through a wall is retried as
// its x part, then its y part.
void RefEnv::move_all() {
  for (int u = 0; u < map_.n_units; ++u) {
    Unit& n = units_[u];
    float dx = want_x_[u], dy = want_y_[u];
    if (!n.alive || (dx == 0 && dy == 0)) continue;
    if (n.st->layer != kLayerAir && is_blocked(n, dx, dy)) {
      if (dx != 0 && !is_blocked(n, dx, 0.0f)) dy = 0;
      else if (dy != 0 && !is_blocked(n, 0.0f, dy)) dx = 0;
      else continue;
    }
    n.x = std::clamp(n.x + dx, 0.0f, 32.0f);
    n.y = std::clamp(n.y + dy, 0.0f, 32.0f);
  }
}

void RefEnv::write_output() {
  const int A = map_.n_agents, N = map_.n_enemies, K = map_.n_actions, utb = map_.utb;
  const int sa = map_.sh_a, se = map_.sh_e;
  const int O = mat_obs_ ? map_.mat_obs_dim : map_.smac_obs_dim;
  out_.obs.assign(static_cast<size_t>(A) * O, 0.0f);
  out_.state.assign(map_.state_dim, 0.0f);
  out_.avail.assign(static_cast<size_t>(A) * K, 0);
  out_.active.assign(A, 0);
  out_.graph.assign(A, {});
  // availability (spec §3)
  for (int i = 0; i < A; ++i) {
    const Unit& me = units_[i];
    uint8_t* av = &out_.avail[i * K];
    out_.active[i] = me.alive;
    if (!me.alive) {
      av[0] = 1;
      continue;
    }
    av[1] = 1;
    av[2] = terrain_.pathable_at(me.x, me.y + 1);
    av[3] = terrain_.pathable_at(me.x, me.y - 1);
    av[4] = terrain_.pathable_at(me.x + 1, me.y);
    av[5] = terrain_.pathable_at(me.x - 1, me.y);
    if (me.st->healer) {
      for (int j = 0; j < A; ++j) av[6 + j] = units_[j].alive && units_[j].kind != kMedivac && dist(me, units_[j]) <= 6.0f;
    } else {
      for (int k = 0; k < N; ++k) av[6 + k] = units_[A + k].alive && dist(me, units_[A + k]) <= 6.0f;
    }
  }
  // observations (spec §4.1 / §4.4)
  const int ew = 5 + utb + se, aw = 5 + utb + sa + (mat_obs_ ? K : 0);
  for (int i = 0; i < A; ++i) {
    const Unit& me = units_[i];
    float* ob = &out_.obs[static_cast<size_t>(i) * O];
    if (!me.alive) {  // zero; MAT's layout keeps the agent id (MAT's get_obs_agent sets it for the dead too)
      if (mat_obs_) ob[O - A + i] = 1;
      continue;
    }
    const uint8_t* av = &out_.avail[i * K];
    const int move_at = mat_obs_ ? (A - 1) * aw + N * ew : 0;
    const int enemy_at = mat_obs_ ? (A - 1) * aw : 4;
    const int ally_at = mat_obs_ ? 0 : 4 + N * ew;
    const int own_at = mat_obs_ ? move_at + 4 : 4 + N * ew + (A - 1) * aw;
    for (int m = 0; m < 4; ++m) ob[move_at + m] = av[2 + m];
    for (int k = 0; k < N; ++k) {
      const Unit& o = units_[A + k];
      const float d = dist(me, o);
      if (!o.alive || !(d < 9.0f)) continue;
      float* row = ob + enemy_at + k * ew;
      row[0] = av[6 + k];
      row[1] = d / 9.0f;
      row[2] = (o.x - me.x) / 9.0f;
      row[3] = (o.y - me.y) / 9.0f;
      row[4] = o.hp / o.st->hp_max;
      if (se) row[5] = o.shield / o.st->shield_max;
      if (utb) row[5 + se + o.type_id] = 1;
    }
    int slot = 0;
    for (int j = 0; j < A; ++j) {
      if (j == i) continue;
      const Unit& o = units_[j];
      const float d = dist(me, o);
      float* row = ob + ally_at + slot * aw;
      ++slot;
      if (!o.alive || !(d < 9.0f)) continue;
      row[0] = 1;
      row[1] = d / 9.0f;
      row[2] = (o.x - me.x) / 9.0f;
      row[3] = (o.y - me.y) / 9.0f;
      row[4] = o.hp / o.st->hp_max;
      if (sa) row[5] = o.shield / o.st->shield_max;
      if (utb) row[5 + sa + o.type_id] = 1;
      if (mat_obs_ && last_action_[j] >= 0) row[5 + sa + utb + last_action_[j]] = 1;
    }
    float* own = ob + own_at;
    if (mat_obs_) {
      own[0] = 1;
      own[4] = me.hp / me.st->hp_max;
      if (sa) own[5] = me.shield / me.st->shield_max;
      if (utb) own[5 + sa + me.type_id] = 1;
      if (last_action_[i] >= 0) own[5 + sa + utb + last_action_[i]] = 1;
      own[5 + sa + utb + K + i] = 1;
    } else {
      own[0] = me.hp / me.st->hp_max;
      if (sa) own[1] = me.shield / me.st->shield_max;
      if (utb) own[1 + sa + me.type_id] = 1;
    }
  }
  // state (spec §4.2)
  const int asw = 4 + sa + utb, esw = 3 + se + utb;
  for (int i = 0; i < A; ++i) {
    const Unit& n = units_[i];
    if (!n.alive) continue;
    float* row = &out_.state[i * asw];
    row[0] = n.hp / n.st->hp_max;
    row[1] = n.st->healer ? n.energy / 200.0f : std::max(0.0f, n.cooldown) / n.st->max_cooldown_norm;
    row[2] = (n.x - 16.0f) / 32.0f;
    row[3] = (n.y - 16.0f) / 32.0f;
    if (sa) row[4] = n.shield / n.st->shield_max;
    if (utb) row[4 + sa + n.type_id] = 1;
  }
  for (int k = 0; k < N; ++k) {
    const Unit& n = units_[A + k];
    if (!n.alive) continue;
    float* row = &out_.state[A * asw + k * esw];
    row[0] = n.hp / n.st->hp_max;
    row[1] = (n.x - 16.0f) / 32.0f;
    row[2] = (n.y - 16.0f) / 32.0f;
    if (se) row[3] = n.shield / n.st->shield_max;
    if (utb) row[3 + se + n.type_id] = 1;
  }
  for (int i = 0; i < A; ++i)
    if (last_action_[i] >= 0) out_.state[A * asw + N * esw + i * K + last_action_[i]] = 1;
  // graph (spec §10.1)
  for (int i = 0; i < A; ++i) {
    const Unit& me = units_[i];
    for (int j = 0; j < A; ++j) {
      bool edge;
      if (graph_mode_ == kGraphFull) edge = true;
      else if (j == i) edge = true;
      else edge = me.alive && units_[j].alive && dist(me, units_[j]) < 9.0f;
      if (edge && graph_mode_ == kGraphLos && j != i && me.st->layer != kLayerAir) {
        const int lvl = terrain_.level(Terrain::cell(me.x, me.y));
        if (lvl < terrain_.max_level() &&
            terrain_.blocked(kSceneSight, me.x, me.y, static_cast<float>(lvl) + 0.5f, units_[j].x - me.x, units_[j].y - me.y))
          edge = false;
      }
      if (edge) out_.graph[i].push_back(j);
    }
  }
}

}  // namespace matgat::combat::ref
