// The combat simulator's fixed tables: SC2 unit stats (spec §1.2) and the 12 SMAC scenarios (§2),
// turned into per-map constants (slot types, spawn points, obs/state widths) once at construction.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace matgat::combat {

inline constexpr int kMapSize = 32;       // all 12 maps are 32 x 32 cells (MapInfo)
inline constexpr int kLoopsPerStep = 8;   // SMAC step_mul
inline constexpr float kSightRange = 9;   // SMAC unit_sight_range (strict <)
inline constexpr float kShootRange = 6;   // SMAC unit_shoot_range (<=)
inline constexpr float kMoveAmount = 2;   // SMAC move_amount
inline constexpr float kRangeSlack = 1e-4f;  // an approach ends within this of weapon range

enum UnitKind : uint8_t { kMarine, kMarauder, kMedivac, kStalker, kZealot, kColossus, kHydralisk, kZergling, kNumKinds };
enum Layer : uint8_t { kLayerGround, kLayerColossus, kLayerAir };
enum Attr : uint8_t { kAttrLight = 1, kAttrArmored = 2, kAttrBio = 4, kAttrMech = 8, kAttrMassive = 16 };

// Per game loop (1/16 game s) figures of one unit type as one side fields it.
struct UnitStats {
  const char* name;
  UnitKind kind;
  float hp_max, shield_max, armor;
  float damage;          // per attack
  int attacks;           // attacks per volley (zealot, colossus 2)
  float bonus;           // extra damage vs bonus_attr
  uint8_t bonus_attr;
  bool hits_ground, hits_air;
  float range;           // weapon range, edge to edge (heal range for the medivac)
  float cooldown;        // loops between volleys
  float speed;           // cells per loop
  float radius;          // body radius (weapon range is measured edge to edge)
  float sep_radius;      // separation radius (colossus 0.75, others = radius)
  float sight;           // acquisition range of the stock enemy AI
  uint8_t attrs;
  Layer layer;
  bool cliff_walker;     // colossus Mover
  float hp_regen;        // HP per loop (zerg)
  float max_cooldown_norm;  // SMAC unit_max_cooldown (state cooldown feature)
  bool healer;
};

// side 0 = the map's allied copies (_RL), side 1 = stock enemy units.
const UnitStats& unit_stats(UnitKind kind, int side);

enum MapType : uint8_t { kMarines, kMMM, kColossiStalkersZealots, kStalkersZealots, kColossusMap, kHydralisks };

struct UnitGroup {
  UnitKind kind;
  int count;
};

// One scenario as SMAC's smac_maps.py and the SC2Map define it.
struct MapDef {
  const char* name;
  std::vector<UnitGroup> allies, enemies;  // in slot order
  int episode_limit;
  MapType type;
  int unit_type_bits;
  bool ally_protoss, enemy_protoss;
  float ally_spawn_x, ally_spawn_y, enemy_spawn_x, enemy_spawn_y;
  float attack_x, attack_y;     // enemy attack-move point
  bool attack_colossi;          // 2c_vs_64zg: attack-move toward the colossi group
  int terrain;                  // 0 band maps, 1 6h_vs_8z octagon, 2 2c_vs_64zg plateau
};

const std::vector<MapDef>& map_defs();

// Everything per map that the step needs, computed once.
struct MapInfo {
  const MapDef* def = nullptr;
  int n_agents = 0, n_enemies = 0, n_units = 0;  // A, N, U = A + N
  int n_actions = 0;                              // K = 6 + N
  int sh_a = 0, sh_e = 0, utb = 0;
  int smac_obs_dim = 0, mat_obs_dim = 0, state_dim = 0;
  float max_reward = 0;                           // n_e*10 + 200 + sum(hp_max + shield_max)
  bool mmm = false;
  std::vector<UnitKind> slot_kind;                // (U) allies then enemies
  std::vector<uint8_t> slot_side;                 // (U)
  std::vector<uint8_t> slot_type_id;              // (U) SMAC one-hot index
  std::vector<float> spawn_x, spawn_y;            // (U)
  std::vector<const UnitStats*> slot_stats;       // (U)
};

MapInfo build_map_info(const MapDef& def);
const MapDef* find_map(const std::string& name);  // nullptr if unknown
std::vector<std::string> map_names();

}  // namespace matgat::combat
