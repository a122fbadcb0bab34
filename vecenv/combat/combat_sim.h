// The SoA combat simulator: E envs x U units (allies 0..A-1, enemies A..U-1), every field one
// contiguous (E, U) array, and all envs of a worker advanced together system by system
// (decide, fire, heal, deaths, move, separate, regenerate), 8 game loops per agent step.
// The rules are written out in docs/combat.md; tests/combat holds a plain array-of-structs
// reference step that must produce the same outputs.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/buffer.h"
#include "core/rng.h"
#include "vecenv/combat/combat_data.h"
#include "vecenv/combat/combat_simd.h"
#include "vecenv/combat/combat_terrain.h"
#include "vecenv/vecenv.h"

namespace matgat {
class ThreadPool;
}

namespace matgat::combat {

enum ObsLayout : uint8_t { kObsMat, kObsSmac };
enum GraphMode : uint8_t { kGraphSight, kGraphFull, kGraphLos };
enum Order : uint8_t { kOrderIdle, kOrderMove, kOrderAttack, kOrderHeal, kOrderAttackMove };

struct SimOptions {
  ObsLayout obs = kObsMat;
  GraphMode graph = kGraphSight;
  bool invalid_is_error = true;  // false: an unavailable action counts and acts as stop (no-op if dead)
  bool profile = false;          // time the Embree calls (steady_clock around each packet)
  int8_t rows_writer = -1;       // rows form: -1 the cheaper for the map (CombatSim's count), 0 pairs from the units (AVX-512), 1 every row composed dense and compressed (the reference writer)
  int8_t stream = -1;            // outputs by streaming stores: -1 when obs + state of all envs >= 8 MB (the rows form's blocks: always), 0 never, 1 always
};

// Per-loop constants of the rules (shared by the SoA step and the reference, which cite them).
inline constexpr float kHealPerLoop = 9.0f / 16.0f;       // 9 HP per game s [LIQ]
inline constexpr float kEnergyPerHp = 1.0f / 3.0f;        // 1 energy per 3 HP [starcraft.fandom Heal]
inline constexpr float kEnergyRegen = 0.5625f / 16.0f;    // medivac map copy 0.5625 / s
inline constexpr float kEnergyMax = 200, kEnergyStart = 50;
inline constexpr int kShieldDelayLoops = 160;             // ShieldRegenDelay 10 s
inline constexpr float kShieldRegen = 2.0f / 16.0f;       // ShieldRegenRate 2 / s
inline constexpr float kMinDamage = 0.5f;                 // [LIQ Armor]
inline constexpr float kSplashHalfWidth = 1.4f;           // colossus line (our approximation)
inline constexpr float kAttackMoveArrive = 0.5f;          // an attack-move ends this close to its point
inline constexpr int kRespondLoops = 16;                  // an enemy answers the ally that hit it for 1 s (our choice)

struct CombatStats {
  int64_t rays = 0;             // Embree rays cast
  int64_t ray_packets = 0;
  double embree_seconds = 0;    // time inside Embree (profile=1 only)
};

class CombatSim {
 public:
  CombatSim(const MapDef& def, int num_envs, uint64_t env_offset, const SimOptions& opt, ThreadPool* pool);
  ~CombatSim();

  const MapInfo& map() const { return map_; }
  const Terrain& terrain() const { return *terrain_; }
  int obs_dim() const { return opt_.obs == kObsMat ? map_.mat_obs_dim : map_.smac_obs_dim; }
  // The most nonzeros one observation row of the layout can hold (EnvSpec::obs_row_nnz;
  // docs/combat.md "Session 22" counts it), and an env's block of the nonzeros form.
  int obs_row_nnz() const { return row_nnz_; }
  int64_t obs_env_cap() const { return env_cap_; }
  int num_envs() const { return E_; }

  void reset(uint64_t seed, const StepOut& out);
  void step(const int32_t* actions, const StepOut& out);  // actions (E, A)
  CombatStats stats() const;
  void clear_stats();

  // Scenario set-up for tests: place unit u of env e (slot order: allies, then enemies), and
  // rewrite the outputs for the edited state.
  void set_unit(int e, int u, float x, float y, float hp, float shield, bool alive = true);
  void set_energy(int e, int u, float energy);
  void set_order_idle(int e, int u);  // an enemy stops its attack-move (a scripted target dummy)
  void set_attack_move(int e, int u);  // an enemy resumes the map's attack-move order
  void refresh(const StepOut& out);
  // Off: a finished env keeps its terminal state until reset() (VecEnv::set_auto_reset).
  void set_auto_reset(bool on) { auto_reset_ = on; }

  // Read access for tests.
  const float* unit_x() const { return unit_x_.data(); }  // (E, U)
  const float* unit_y() const { return unit_y_.data(); }  // (E, U)
  const float* unit_hp() const { return unit_hp_.data(); }  // (E, U)
  // Read access for replays (apps/render).
  const float* unit_shield() const { return unit_shield_.data(); }      // (E, U)
  const float* unit_energy() const { return unit_energy_.data(); }      // (E, U)
  const float* unit_cooldown() const { return unit_cooldown_.data(); }  // (E, U) loops until the next volley
  const uint8_t* unit_alive() const { return unit_alive_.data(); }      // (E, U)
  const uint8_t* unit_order() const { return unit_order_.data(); }      // (E, U) Order
  const int16_t* unit_target() const { return unit_target_.data(); }    // (E, U) unit slot, -1 = none

 private:
  struct Scratch;
  void validate_actions(const int32_t* actions) const;
  bool actions_valid(const int32_t* actions, int64_t f0, int64_t f1) const;
  [[noreturn]] void name_invalid_action(const int32_t* actions) const;
  void step_in_one_region(const int32_t* actions, int64_t blocks, const StepOut& out);
  void step_block(Scratch& s, int b0, int b1, const int32_t* actions, const StepOut& out);
  void reset_env(int e);
  void apply_commands(Scratch& s, int e, const int32_t* actions);
  void game_loop_block(Scratch& s, int b0, int b1);
  void decide(Scratch& s, int e, int r);
  void decide_block(Scratch& s, int b0, int b1);
  void engage(Scratch& s, int e, int r, int u, int t, bool heal);
  void walk_toward(Scratch& s, int e, int r, int u, float tx, float ty, float max_step);
  int responds_to(size_t o, int u) const;
  bool keeps_target(size_t o, int u, int tgt, int attacker, float sight2) const;
  void acquire_target(Scratch& s, int e, int r, int u);
  void enemy_targets(Scratch& s, int e, int r);
  void fire_and_heal_block(Scratch& s, int b0, int b1);
  void volley(int e, int u, int t, Rng& rng);
  void heal_once(int e, int u, int h);
  void hit(int e, int t, float damage, int by);
  void deaths(int b0, int b1);
  void displace_block(Scratch& s, int b0, int b1);
  void separation_envs(Scratch& s, int b0, int b1);
  void regenerate(int b0, int b1);
  void finish_step(Scratch& s, int e, const float* prev_hs, const uint8_t* prev_alive, const StepOut& out);
  void write_outputs(Scratch& s, int e, const StepOut& out);
  void check_out(const StepOut& out) const;
  void write_obs_dense(Scratch& s, int e, float* dst);
  void write_obs_rows(Scratch& s, int e, const ObsRowsOut& rows);
  int compose_mat_units(Scratch& s, int e, int i, int32_t* col, float* val) const;
  int compose_smac_units(Scratch& s, int e, int i, int32_t* col, float* val) const;
  int enemy_units_pairs(Scratch& s, int e, int i, int c, int32_t* col, float* val) const;
  bool units_beat_compress() const;
  UnitRunIn unit_run(Scratch& s, int e, int i, int u0, int n, int w, int col0, int sh_bits) const;
  void move_out_rows(Scratch& s, int e, int nnz, const ObsRowsOut& rows) const;
  void move_out_words(void* dst, const void* src, int n) const;
  void move_out(float* dst, float* row, int n, bool clear) const;
  void unit_fractions(Scratch& s, int e);
  void agent_geometry(Scratch& s, int e);
  void write_avail(Scratch& s, int e);
  float* write_enemy_rows(Scratch& s, int e, int i, float* ob, int& n_hot, float* p) const;
  void write_obs_smac(Scratch& s, int e, int i, float* o) const;
  void write_obs_mat(Scratch& s, int e, int i, float* o) const;
  void write_state(int e, float* st) const;
  void write_state_units(int e, float* st) const;
  int32_t write_graph_bits(Scratch& s, int e);
  void write_graph(const StepOut& out);
  void graph_rows(int e0, int e1, int32_t off, const StepOut& out) const;
  void graph_rows_stepped(Scratch& s, bool last_row, const StepOut& out);
  void flush_rays(Scratch& s, SceneKind scene);

  MapInfo map_;
  std::unique_ptr<Terrain> terrain_;
  SimOptions opt_;
  ThreadPool* pool_;
  int E_, A_, N_, U_, K_;
  uint64_t env_offset_;
  bool stream_outputs_ = false;  // SimOptions::stream resolved
  bool enemy_rows16_ = false;    // AVX-512, 5-wide enemy rows, >= 8 enemies: the obs' enemy rows 16 at a time (enemy_rows5_avx512)
  bool state16_ = false;         // AVX-512, no shields, type bits or ally healers, U > 8: write_state's unit rows 16 at a time (state_rows43_avx512)
  bool ally_rows16_ = false;     // AVX-512, 5-wide ally rows, >= 8 allies: MAT's ally rows 16 at a time (ally_rows5_avx512)
  bool geometry16_ = false;      // AVX-512 and U > 8: agent_geometry 16 units per vector (agent_geometry_avx512)
  bool geometry_dist_only_ = false;  // agent_geometry_avx512 writes the distances only (MAT rows from x / y)
  bool enemy_scan16_ = false;    // AVX-512: enemy_targets' scans 16 enemies per vector (enemy_scan_avx512)
  bool scan_threats_only_ = false;  // no ally is a healer (enemy_scan_avx512's key update)
  bool radius_uniform_ = false;     // every unit has one radius (decide_block_avx512 needs no radius gathers)
  bool scan_uniform_ = false;       // every enemy weapon hits every ally, one reach per enemy (enemy_scan_avx512)
  bool rows_units_ = false;      // rows form straight from the unit data, no dense row: the 16-wide ally / enemy pairs (MAT, ally_rows16_ and enemy_rows16_) or runs of units (unit_run_pairs_avx512); else composed dense and compressed
  int row_nnz_ = 0;              // obs_row_nnz()
  int64_t env_cap_ = 0;          // obs_env_cap()
  bool rows_stream_ = false;     // the rows form's blocks by streaming stores (SimOptions::stream != 0)
  bool wide_stream_ = false;     // AVX-512: streamed outputs go out by 64-byte stores (stream_row_avx512)
  bool sep_avx512_ = false;      // separation over 16 envs per vector (separation_envs_avx512; core/cpu.h active_simd at construction), else separation_envs
  bool enemy_batch_ = false;     // >= 8 allies: the enemies' target scans run 8 enemies at a time (enemy_targets)
  bool displace16_ = false;      // AVX-512: displace_block's vector pass 16 slots at a time (displace_avx512)
  bool decide_wide_ = false;     // no healer, no grid paths, no colossi goal: decide 8 (env, unit) slots at a time
  bool graph16_ = false;         // AVX-512: the graph's columns by compress, a row per store (graph_rows_avx512)
  bool decide16_ = false;        // AVX-512 and decide_wide_: 16 slots at a time (decide_block_avx512)
  int decide_window_ = 0;        // decide_block_avx512 reads other units by permutes of a 32 (2), 48 (3) or 128-slot (8) window, 0 by gathers
  static constexpr size_t kStreamBytes = size_t{8} << 20;  // far beyond the per-core caches
  bool auto_reset_ = true;

  // Per-slot constants (U)
  Buffer<float> slot_radius_, slot_sep_, slot_range_, slot_speed_;  // (U rounded up to 16)
  Buffer<float> slot_hp_max_, slot_shield_max_;                       // (kBlock * U + 16) repeated per env
  Buffer<uint8_t> slot_layer_;
  // (kBlock * U + 16): slot k % U, repeated for the envs of a block (also hp_max, shield_max)
  Buffer<float> slot_hp_regen_;   // zerg hp per loop
  Buffer<float> slot_cd_norm_;    // (U rounded up to 16) UnitStats::max_cooldown_norm
  Buffer<int32_t> slot_ground_;   // -1: moves through a terrain scene (not air)
  Buffer<int32_t> slot_scene_off_;  // offset of the unit's scene in clear_tab_
  Buffer<int32_t> slot_healer_;   // -1: medivac
  Buffer<int32_t> slot_unit_;     // the slot k % U itself (decide_block's gathers)
  Buffer<float> slot_radius_rep_, slot_range_rep_, slot_speed_rep_, slot_sight2_rep_;  // radius, range, speed, sight^2
  Buffer<float> clear_tab_;       // (2, 32*32) Terrain::clearance of the ground and walker scenes
  Buffer<uint32_t> clear_rows_;   // (2 * 32) bit ci of word 32 scene + cj: clear_tab_ >= 1 there (displace_avx512)
  std::vector<SepPair> sep_pairs_;  // separation's same-layer pairs in row-major order (combat_simd.h)
  std::vector<SepRun> sep_runs_;    // sep_pairs_ by unit i, with each ally's cross tail (j >= A)
  bool sep_cross_ = false;          // some run has a cross tail (the enemies' box is needed)
  Buffer<float> slot_reach2_;  // (U, U) (range_u + slack + r_u + r_v)^2: v is in u's weapon range
  Buffer<float> slot_reach2_ally_;  // (A, kBlock * U + 16) slot_reach2_ of block slot k's unit on ally v
  // enemy_targets' per-enemy columns (N rounded up to 16, per ally v for the (A, ...) tables)
  Buffer<float> enemy_sight2_;       // (N) sight^2
  Buffer<int32_t> enemy_armed_;      // (N) -1: not a healer
  Buffer<float> ally_reach2_;        // (A, N) slot_reach2_ of enemy k on ally v, transposed
  Buffer<int32_t> ally_hit_by_;      // (A, N) -1: enemy k's weapon hits ally v's layer

  // Unit state (E, U)
  Buffer<float> unit_x_, unit_y_, unit_hp_, unit_shield_, unit_energy_, unit_cooldown_, unit_goal_x_, unit_goal_y_;
  Buffer<uint8_t> unit_alive_, unit_order_;
  Buffer<int16_t> unit_target_;
  Buffer<int16_t> unit_hit_by_;  // the unit whose attack hit this one last, -1 none
  Buffer<int32_t> unit_calm_;  // loops since the unit last took damage
  // Agent and env state
  Buffer<int32_t> agent_last_action_;  // (E, A), -1 = none yet
  Buffer<uint8_t> agent_avail_;        // (E, A, K) the mask of the latest output
  Buffer<uint32_t> agent_graph_bits_;  // (E, A) row i's neighbours as bits
  Buffer<int32_t> env_nnz_;            // (E) the env's graph edges (its rows' bits)
  Buffer<int32_t> block_off_;          // (blocks of kBlock envs) the first edge of each block's rows
  Buffer<int32_t> block_nnz_;          // (blocks) the block's graph edges (step_in_one_region)
  Buffer<int32_t> env_steps_, env_invalid_;  // (E)
  Buffer<float> env_return_;                 // (E)
  Buffer<RngState> env_rng_;                 // (E)
  std::vector<std::unique_ptr<Scratch>> scratch_;  // one per worker
};

}  // namespace matgat::combat
