#include "vecenv/combat/combat_data.h"

#include <algorithm>
#include <cmath>
#include <tuple>

#include "core/error.h"

namespace matgat::combat {
namespace {

constexpr float kLoops = 16.0f;  // game loops per game second ("normal" speed), spec §1.1

// Game-second figures (spec §1.2: SC2DATA stock weapons, map UnitData.xml copies) -> per loop.
UnitStats make(const char* name, UnitKind kind, float hp, float shield, float armor, float damage, int attacks,
               float bonus, uint8_t bonus_attr, bool ground, bool air, float range, float cd_s, float speed_s,
               float radius, float sep_radius, float sight, uint8_t attrs, Layer layer, bool walker, float regen_s,
               float max_cd_norm, bool healer) {
  return UnitStats{name,  kind,   hp,     shield, armor,  damage, attacks, bonus,
                   bonus_attr, ground, air, range, cd_s * kLoops, speed_s / kLoops, radius, sep_radius,
                   sight, attrs, layer, walker, regen_s / kLoops, max_cd_norm, healer};
}

struct StatsTable {
  std::array<std::array<UnitStats, kNumKinds>, 2> s;
  StatsTable() {
    const uint8_t LB = kAttrLight | kAttrBio, AB = kAttrArmored | kAttrBio, AM = kAttrArmored | kAttrMech;
    // SMAC unit_max_cooldown (starcraft2.py) is the last-but-one column.
    for (int side = 0; side < 2; ++side) {
      s[side][kMarine] = make("marine", kMarine, 45, 0, 0, 6, 1, 0, 0, true, true, 5, 0.8608f, 2.25f, 0.375f, 0.375f,
                              9, LB, kLayerGround, false, 0, 15, false);
      s[side][kMarauder] = make("marauder", kMarauder, 125, 0, 1, 10, 1, 10, kAttrArmored, true, false, 6, 1.5f, 2.25f,
                                0.5625f, 0.5625f, 10, AB, kLayerGround, false, 0, 25, false);
      // Medivac: map copy speed 2.75, stock 2.5 (spec §11.8); heal range 4.
      s[side][kMedivac] = make("medivac", kMedivac, 150, 0, 1, 0, 0, 0, 0, false, false, 4, 0, side == 0 ? 2.75f : 2.5f,
                               0.75f, 0.75f, 11, AM, kLayerAir, false, 0, 200, true);
      s[side][kStalker] = make("stalker", kStalker, 80, 80, 1, 13, 1, 5, kAttrArmored, true, true, 6, 1.8701f, 2.9531f,
                               0.625f, 0.625f, 10, AM, kLayerGround, false, 0, 35, false);
      s[side][kZealot] = make("zealot", kZealot, 100, 50, 1, 8, 2, 0, 0, true, false, 0.1f, 1.2f, 2.25f, 0.5f, 0.5f, 9,
                              LB, kLayerGround, false, 0, 22, false);
      s[side][kColossus] = make("colossus", kColossus, 200, 150, 1, 10, 2, 5, kAttrLight, true, false, 7, 1.5f, 2.25f,
                                1.0f, 0.75f, 10, AM | kAttrMassive, kLayerColossus, true, 0, 24, false);
      // Hydralisk: the map copy has 80 HP (allies); stock 90 (spec §1.2). Zerg regen 0.2734 HP/s.
      s[side][kHydralisk] = make("hydralisk", kHydralisk, side == 0 ? 80 : 90, 0, 0, 12, 1, 0, 0, true, true, 5, 0.825f,
                                 2.25f, 0.625f, 0.625f, 9, LB, kLayerGround, false, 0.2734f, 10, false);
      s[side][kZergling] = make("zergling", kZergling, 35, 0, 0, 5, 1, 0, 0, true, false, 0.1f, 0.696f, 2.9531f,
                                0.375f, 0.375f, 8, LB, kLayerGround, false, 0.2734f, 11, false);
    }
  }
};

std::vector<MapDef> build_defs() {
  const float ax = 9, ay = 16, ex = 23, ey = 16;  // "Team 1/Team 2" spawns (SC2Map Objects)
  auto team = [&](const char* n, std::vector<UnitGroup> a, std::vector<UnitGroup> e, int limit, MapType t, int utb,
                  bool pa, bool pe) {
    return MapDef{n, std::move(a), std::move(e), limit, t, utb, pa, pe, ax, ay, ex, ey, ax, ay, false, 0};
  };
  std::vector<MapDef> d;
  d.push_back(team("3m", {{kMarine, 3}}, {{kMarine, 3}}, 60, kMarines, 0, false, false));
  d.push_back(team("8m", {{kMarine, 8}}, {{kMarine, 8}}, 120, kMarines, 0, false, false));
  d.push_back(team("1c3s5z", {{kColossus, 1}, {kStalker, 3}, {kZealot, 5}}, {{kColossus, 1}, {kStalker, 3}, {kZealot, 5}},
                   180, kColossiStalkersZealots, 3, true, true));
  d.push_back(team("MMM", {{kMarauder, 2}, {kMarine, 7}, {kMedivac, 1}}, {{kMarauder, 2}, {kMarine, 7}, {kMedivac, 1}},
                   150, kMMM, 3, false, false));
  d.push_back(MapDef{"2c_vs_64zg", {{kColossus, 2}}, {{kZergling, 64}}, 400, kColossusMap, 0, true, false, 16, 16, 16, 9,
                     16, 16, true, 2});
  d.push_back(team("5m_vs_6m", {{kMarine, 5}}, {{kMarine, 6}}, 70, kMarines, 0, false, false));
  d.push_back(team("8m_vs_9m", {{kMarine, 8}}, {{kMarine, 9}}, 120, kMarines, 0, false, false));
  d.push_back(team("10m_vs_11m", {{kMarine, 10}}, {{kMarine, 11}}, 150, kMarines, 0, false, false));
  d.push_back(team("27m_vs_30m", {{kMarine, 27}}, {{kMarine, 30}}, 180, kMarines, 0, false, false));
  d.push_back(MapDef{"6h_vs_8z", {{kHydralisk, 6}}, {{kZealot, 8}}, 150, kHydralisks, 0, false, true, 14.60f, 9.49f,
                     14.41f, 16.76f, 14.60f, 9.49f, false, 1});
  d.push_back(team("MMM2", {{kMarauder, 2}, {kMarine, 7}, {kMedivac, 1}}, {{kMarauder, 3}, {kMarine, 8}, {kMedivac, 1}},
                   180, kMMM, 3, false, false));
  // Enemies of stalkers_and_zealots are listed zealots first: their one-hot is zealot 0, stalker 1.
  d.push_back(team("3s5z_vs_3s6z", {{kStalker, 3}, {kZealot, 5}}, {{kZealot, 6}, {kStalker, 3}}, 170, kStalkersZealots,
                   2, true, true));
  return d;
}

// SMAC get_unit_type_id: allies and enemies of each map type (spec §4.1).
int type_id(MapType t, int side, UnitKind k) {
  switch (t) {
    case kMMM: return k == kMarauder ? 0 : k == kMarine ? 1 : 2;
    case kColossiStalkersZealots: return k == kColossus ? 0 : k == kStalker ? 1 : 2;
    case kStalkersZealots: return side == 0 ? (k == kStalker ? 0 : 1) : (k == kZealot ? 0 : 1);
    default: return 0;
  }
}

// Packs the units of one side around their spawn point: each unit takes the free spot nearest
// the point on a 0.125-cell lattice (SC2 "CreateUnitsWithDefaultFacing" places n units at a point
// and the engine spreads them so bodies do not overlap; the exact pattern is engine-internal).
void pack_side(MapInfo& m, int first, int count, float px, float py) {
  std::vector<std::pair<float, float>> spots;
  for (int i = -64; i <= 64; ++i)
    for (int j = -64; j <= 64; ++j) spots.emplace_back(i * 0.125f, j * 0.125f);
  std::stable_sort(spots.begin(), spots.end(), [](auto a, auto b) {
    const float da = a.first * a.first + a.second * a.second, db = b.first * b.first + b.second * b.second;
    if (da != db) return da < db;
    return std::atan2(a.second, a.first) < std::atan2(b.second, b.first);
  });
  for (int u = first; u < first + count; ++u) {
    const UnitStats& s = *m.slot_stats[u];
    for (const auto& [ox, oy] : spots) {
      const float x = px + ox, y = py + oy;
      bool free = true;
      for (int v = first; v < u && free; ++v) {
        const UnitStats& t = *m.slot_stats[v];
        if (t.layer != s.layer) continue;
        const float dx = x - m.spawn_x[v], dy = y - m.spawn_y[v], r = s.sep_radius + t.sep_radius + 0.01f;
        free = dx * dx + dy * dy >= r * r;
      }
      if (free) {
        m.spawn_x[u] = x;
        m.spawn_y[u] = y;
        break;
      }
    }
  }
}

// SMAC sorts the agents by (unit_type, x, y) at episode start; slots of one kind are contiguous
// and already in one-hot order, so sorting each kind's spawn points by (x, y) reproduces it.
void sort_allies(MapInfo& m) {
  for (int b = 0; b < m.n_agents;) {
    int e = b;
    while (e < m.n_agents && m.slot_kind[e] == m.slot_kind[b]) ++e;
    std::vector<std::pair<float, float>> p;
    for (int k = b; k < e; ++k) p.emplace_back(m.spawn_x[k], m.spawn_y[k]);
    std::sort(p.begin(), p.end());
    for (int k = b; k < e; ++k) std::tie(m.spawn_x[k], m.spawn_y[k]) = p[k - b];
    b = e;
  }
}

}  // namespace

const UnitStats& unit_stats(UnitKind kind, int side) {
  static const StatsTable table;
  return table.s[side][kind];
}

const std::vector<MapDef>& map_defs() {
  static const std::vector<MapDef> defs = build_defs();
  return defs;
}

const MapDef* find_map(const std::string& name) {
  for (const auto& d : map_defs())
    if (name == d.name) return &d;
  return nullptr;
}

std::vector<std::string> map_names() {
  std::vector<std::string> n;
  for (const auto& d : map_defs()) n.emplace_back(d.name);
  return n;
}

MapInfo build_map_info(const MapDef& def) {
  MapInfo m;
  m.def = &def;
  for (int side = 0; side < 2; ++side)
    for (const auto& g : side == 0 ? def.allies : def.enemies)
      for (int k = 0; k < g.count; ++k) {
        m.slot_kind.push_back(g.kind);
        m.slot_side.push_back(static_cast<uint8_t>(side));
        m.slot_type_id.push_back(static_cast<uint8_t>(type_id(def.type, side, g.kind)));
        m.slot_stats.push_back(&unit_stats(g.kind, side));
        (side == 0 ? m.n_agents : m.n_enemies)++;
      }
  m.n_units = m.n_agents + m.n_enemies;
  m.n_actions = 6 + m.n_enemies;
  m.sh_a = def.ally_protoss ? 1 : 0;
  m.sh_e = def.enemy_protoss ? 1 : 0;
  m.utb = def.unit_type_bits;
  m.mmm = def.type == kMMM;
  const int na = m.n_agents, ne = m.n_enemies, u = m.utb;
  // Spec §4.3 size formulas.
  m.smac_obs_dim = 4 + ne * (5 + u + m.sh_e) + (na - 1) * (5 + u + m.sh_a) + (1 + m.sh_a + u);
  m.mat_obs_dim = (na - 1) * (5 + u + m.sh_a + m.n_actions) + ne * (5 + u + m.sh_e) + 4 +
                  (5 + u + m.sh_a + m.n_actions) + na;
  m.state_dim = na * (4 + m.sh_a + u) + ne * (3 + m.sh_e + u) + na * m.n_actions;
  m.max_reward = ne * 10.0f + 200.0f;
  for (int k = na; k < m.n_units; ++k) m.max_reward += m.slot_stats[k]->hp_max + m.slot_stats[k]->shield_max;
  m.spawn_x.assign(m.n_units, 0);
  m.spawn_y.assign(m.n_units, 0);
  pack_side(m, 0, na, def.ally_spawn_x, def.ally_spawn_y);
  sort_allies(m);
  pack_side(m, na, ne, def.enemy_spawn_x, def.enemy_spawn_y);
  MATGAT_CHECK(na <= 32, "agent graph rows are 32-bit masks");
  return m;
}

}  // namespace matgat::combat
