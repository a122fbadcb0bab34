// The plain reference step for one env: array of structs, scalar, written from the rules in
// docs/combat.md without looking at the SoA code's structure. The SoA simulator must match it.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/rng.h"
#include "vecenv/combat/combat_data.h"
#include "vecenv/combat/combat_terrain.h"
#include "vecenv/vecenv.h"

namespace matgat::combat::ref {

struct Unit {
  float x = 0, y = 0, hp = 0, shield = 0, energy = 0, cooldown = 0, goal_x = 0, goal_y = 0;
  bool alive = false;
  int order = 0;  // 0 idle, 1 move, 2 attack, 3 heal, 4 attack-move
  int target = -1;
  int calm = 0;
  int hit_by = -1;  // the unit whose attack hit this one last
  const UnitStats* st = nullptr;
  UnitKind kind = kMarine;
  int side = 0;
  int type_id = 0;
};

struct Output {
  std::vector<float> obs;      // (A, O)
  std::vector<float> state;    // (S)
  std::vector<uint8_t> avail;  // (A, K)
  std::vector<uint8_t> active; // (A)
  std::vector<std::vector<int>> graph;  // per agent, sorted local ids
  float reward = 0;
  bool terminated = false, truncated = false;
  EpisodeInfo info;
};

class RefEnv {
 public:
  RefEnv(const MapDef& def, bool mat_obs, int graph_mode, uint64_t seed, uint64_t stream);
  const Output& output() const { return out_; }
  void step(const int32_t* actions);  // (A); actions must be available
  const std::vector<Unit>& units() const { return units_; }
  std::vector<Unit>& units() { return units_; }
  void refresh_output() { write_output(); }  // after a test edits units()

 private:
  void start_episode();
  void command(int i, int a);
  void game_loop();
  void think(int u);
  void go_for(int u, int t, bool heal);
  void head_to(int u, float tx, float ty, float limit);
  void pick_target(int u);
  void strike(int t, float amount, int by);
  bool is_blocked(const Unit& u, float dx, float dy) const;
  void move_all();
  void write_output();
  float dist(const Unit& a, const Unit& b) const;

  MapInfo map_;
  Terrain terrain_;
  bool mat_obs_;
  int graph_mode_;
  Rng rng_;
  std::vector<Unit> units_;
  std::vector<int> last_action_;
  std::vector<float> want_x_, want_y_;
  std::vector<int> fire_at_, heal_at_;
  int steps_ = 0, invalid_ = 0;
  float ret_ = 0;
  Output out_;
};

}  // namespace matgat::combat::ref
