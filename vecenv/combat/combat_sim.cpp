#include "vecenv/combat/combat_sim.h"

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>
#include <immintrin.h>  // AVX2 is the baseline ISA (x86-64-v3)

#include "core/cpu.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "kernels/sparse_rows.h"
#include "vecenv/combat/combat_simd.h"
#include "vecenv/obs_rows.h"

namespace matgat::combat {
namespace {

// The target scans' strict update, 8 lanes at once: ally v becomes a lane's best where its rank
// is higher, or equal with a smaller d2 (acquire_target's scalar rule: ties keep the lower slot).
inline void take_better(int v, __m256i rk, __m256 d2, __m256i& best, __m256i& best_rank, __m256& best_d2) {
  const __m256i better = _mm256_or_si256(_mm256_cmpgt_epi32(rk, best_rank),
                                         _mm256_and_si256(_mm256_cmpeq_epi32(rk, best_rank),
                                                          _mm256_castps_si256(_mm256_cmp_ps(d2, best_d2, _CMP_LT_OQ))));
  best = _mm256_blendv_epi8(best, _mm256_set1_epi32(v), better);
  best_rank = _mm256_blendv_epi8(best_rank, rk, better);
  best_d2 = _mm256_blendv_ps(best_d2, d2, _mm256_castsi256_ps(better));
}

constexpr int kBlock = 16;  // envs stepped together, system by system, inside one worker
constexpr int kSepEnvsUnits = 72;  // separation_envs' register tiles (the 12 maps have at most 66 units)
static_assert(kSepEnvsUnits <= kSepEnvs16Units);
constexpr float kMapMax = static_cast<float>(kMapSize);

float clamp_map(float v) { return v < 0 ? 0 : v > kMapMax ? kMapMax : v; }
int chebyshev(int a, int b) { return std::max(std::abs(a % 32 - b % 32), std::abs(a / 32 - b / 32)); }

// clamp_map on 8 lanes with the scalar's selects (v < 0 -> 0, v > 32 -> 32, else v; keeps -0.0)
__m256 clamp_map8(__m256 v, __m256 zero, __m256 top) {
  v = _mm256_blendv_ps(v, zero, _mm256_cmp_ps(v, zero, _CMP_LT_OQ));
  return _mm256_blendv_ps(v, top, _mm256_cmp_ps(v, top, _CMP_GT_OQ));
}
// lanes 0..n-1 set (n may exceed 8)
__m256i lanes_below(int n) { return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7)); }
// v into the lanes of p under mask m: on a vector wholly inside the caller's slots (whole) a
// blend with the loaded old value and a plain store (masked stores are slow on some cores, e.g.
// ~12 cycles each on Zen 1), else a masked store, which never writes the lanes outside m
inline void store_lanes(float* p, __m256 old, __m256 v, __m256i m, bool whole) {
  if (whole) _mm256_storeu_ps(p, _mm256_blendv_ps(old, v, _mm256_castsi256_ps(m)));
  else _mm256_maskstore_ps(p, m, v);
}
inline void store_lanes(int32_t* p, __m256i old, __m256i v, __m256i m, bool whole) {
  if (whole) _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), _mm256_blendv_epi8(old, v, m));
  else _mm256_maskstore_epi32(p, m, v);
}
// 8 x 8 transpose in registers: r[i] lane j becomes r[j] lane i
inline void transpose8(__m256* r) {
  __m256 t[8], u[8];
  for (int k = 0; k < 8; k += 2) {
    t[k] = _mm256_unpacklo_ps(r[k], r[k + 1]);      // r[k]0 r[k+1]0 r[k]1 r[k+1]1 | lanes 4, 5
    t[k + 1] = _mm256_unpackhi_ps(r[k], r[k + 1]);  // lanes 2, 3 | 6, 7
  }
  for (int h = 0; h < 8; h += 4) {
    u[h + 0] = _mm256_shuffle_ps(t[h], t[h + 2], 0x44);
    u[h + 1] = _mm256_shuffle_ps(t[h], t[h + 2], 0xEE);
    u[h + 2] = _mm256_shuffle_ps(t[h + 1], t[h + 3], 0x44);
    u[h + 3] = _mm256_shuffle_ps(t[h + 1], t[h + 3], 0xEE);
  }
  for (int c = 0; c < 4; ++c) {
    r[c] = _mm256_permute2f128_ps(u[c], u[4 + c], 0x20);
    r[c + 4] = _mm256_permute2f128_ps(u[c], u[4 + c], 0x31);
  }
}
// 8 alive bytes as lane masks
__m256i alive8(const uint8_t* a) {
  return _mm256_cmpgt_epi32(_mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(a))), _mm256_setzero_si256());
}

}  // namespace

// A queued terrain query: unit u of block row r wants to move by the displacement of `stage`
// (0 full, 1 x only, 2 y only).
struct PendingRay {
  int16_t r, u;
  int8_t stage;
  float dx, dy;
};

struct CombatSim::Scratch {
  Buffer<float> mv_x, mv_y;          // (kBlock, U) + 8 padding: displacement of this loop
  Buffer<int16_t> fire, heal;        // (kBlock, U) volley / heal target, -1 none
  Buffer<PendingRay> pending[2], next[2];  // (kBlock * U) per scene (ground, walker)
  Buffer<float> dist, dist_n, dx_n, dy_n;  // (A, U) agent-unit distance, and distance, dx, dy over 9
  Buffer<float> hp_frac, sh_frac;    // (U + 8) hp / max, shield / max of the env being written
  Buffer<float> obs_row, state_row;  // (obs_dim), (state_dim) one output composed in cache
  Buffer<float> zero_row;            // (obs_dim) all zero: a dead agent's observation (MAT: + its id)
  Buffer<int32_t> hot;               // (2 U + 4) offsets of the one-hot entries written into obs_row
  int n_hot = 0;
  Buffer<int32_t> rows_col;          // (obs_env_cap + O + 32) the env's nonzeros composed in cache (rows form)
  Buffer<float> rows_val;            // (obs_env_cap + O + 32)
  Buffer<int32_t> rows_ptr;          // (A + 1) env-local row offsets
  Buffer<float> prev_hs;             // (kBlock, N) enemy hp + shield at step start
  Buffer<uint8_t> prev_alive;        // (kBlock, N)
  Buffer<int32_t> enemy_attacker, enemy_scan;  // (N rounded up to 8) enemy_targets: respond-to slot, -1: scan
  Buffer<uint16_t> ray_bits;         // (kBlock * U / 16 + 1) displace_avx512's per-vector ray masks
  RayPacket packet;
  int n_pending[2] = {0, 0};
  int block_e0 = 0;  // first env of the block being displaced
  Buffer<int32_t> stepped;           // (blocks) the blocks this worker stepped in the current step
  int n_stepped = 0;
  Buffer<int32_t> block_off;         // (blocks) the first edge of each block's rows (this worker's copy)
  CombatStats stats;
};

CombatSim::CombatSim(const MapDef& def, int num_envs, uint64_t env_offset, const SimOptions& opt, ThreadPool* pool)
    : map_(build_map_info(def)), terrain_(std::make_unique<Terrain>(def)), opt_(opt), pool_(pool), E_(num_envs),
      A_(map_.n_agents), N_(map_.n_enemies), U_(map_.n_units), K_(map_.n_actions), env_offset_(env_offset) {
  const size_t EU = static_cast<size_t>(E_) * U_;
  MATGAT_CHECK(A_ <= 32, "smac:", map_.def->name, ": ", A_, " agents, at most 32 (graph rows are 32-bit masks)");
  MATGAT_CHECK(static_cast<int64_t>(E_) * A_ * K_ < (int64_t{1} << 31), "smac:", map_.def->name, ": ", E_, " envs x ", A_, " agents x ",
               K_, " actions exceed 2^31 (32-bit action mask offsets)");
  const int Upad = (U_ + 15) / 16 * 16;  // per-slot arrays padded (zeros) for 8- and 16-wide reads
  for (Buffer<float>* b : {&slot_radius_, &slot_sep_, &slot_range_, &slot_speed_}) b->resize(std::max(Upad, 48));  // 48: decide_block_avx512's radius window
  // repeated for the kBlock envs of a block (entry k = slot k % U), for the per-unit systems that
  // run over a whole block's units at once
  const size_t BU = static_cast<size_t>(kBlock) * U_ + 16;
  for (Buffer<float>* b : {&slot_hp_max_, &slot_shield_max_, &slot_hp_regen_}) b->resize(BU);
  for (Buffer<int32_t>* b : {&slot_ground_, &slot_scene_off_, &slot_healer_, &slot_unit_}) b->resize(BU);
  for (Buffer<float>* b : {&slot_radius_rep_, &slot_range_rep_, &slot_speed_rep_, &slot_sight2_rep_}) b->resize(BU);
  slot_layer_.resize(Upad + 8);
  slot_cd_norm_.resize(Upad);
  slot_reach2_.resize(static_cast<size_t>(U_) * U_ + 8);  // + 8: 8-wide reads of the last row
  for (int u = 0; u < U_; ++u) {
    const UnitStats& s = *map_.slot_stats[u];
    slot_radius_[u] = s.radius;
    slot_sep_[u] = s.sep_radius;
    slot_range_[u] = s.range;
    slot_speed_[u] = s.speed;
    slot_hp_max_[u] = s.hp_max;
    slot_shield_max_[u] = s.shield_max;
    slot_layer_[u] = s.layer;
    slot_hp_regen_[u] = s.hp_regen;
    slot_cd_norm_[u] = s.max_cooldown_norm;
    slot_ground_[u] = s.layer != kLayerAir ? -1 : 0;
    slot_scene_off_[u] = s.cliff_walker ? kMapSize * kMapSize : 0;
    slot_healer_[u] = s.healer ? -1 : 0;
  }
  for (size_t k = 0; k < static_cast<size_t>(kBlock) * U_; ++k) {
    const size_t u = k % U_;
    const UnitStats& st = *map_.slot_stats[u];
    slot_unit_[k] = static_cast<int32_t>(u);
    slot_radius_rep_[k] = st.radius;
    slot_range_rep_[k] = st.range;
    slot_speed_rep_[k] = st.speed;
    slot_sight2_rep_[k] = st.sight * st.sight;
    if (k < static_cast<size_t>(U_)) continue;
    slot_hp_max_[k] = slot_hp_max_[u];
    slot_shield_max_[k] = slot_shield_max_[u];
    slot_hp_regen_[k] = slot_hp_regen_[u];
    slot_ground_[k] = slot_ground_[u];
    slot_scene_off_[k] = slot_scene_off_[u];
    slot_healer_[k] = slot_healer_[u];
  }
  // clearance of the ground and walker scenes, one table for the 8-wide gathers
  clear_tab_.resize(2 * kMapSize * kMapSize);
  for (int k = 0; k < 2; ++k)
    for (int c = 0; c < kMapSize * kMapSize; ++c) clear_tab_[k * kMapSize * kMapSize + c] = terrain_->clearance(static_cast<SceneKind>(k), c);
  static_assert(kMapSize == 32, "clear_rows_: one 32-bit word per cell row");
  clear_rows_.resize(2 * kMapSize);
  for (int c = 0; c < 2 * kMapSize * kMapSize; ++c)
    if (clear_tab_[c] >= 1.0f) clear_rows_[c / kMapSize] |= 1u << (c % kMapSize);
  for (int u = 0; u < U_; ++u)
    for (int v = 0; v < U_; ++v) {
      const float reach = slot_range_[u] + kRangeSlack + slot_radius_[u] + slot_radius_[v];
      slot_reach2_[static_cast<size_t>(u) * U_ + v] = reach * reach;
    }
  // decide_block's scan tables: slot_reach2_ of the block slot's unit on ally v, (A, kBlock * U + 16)
  slot_reach2_ally_.resize(static_cast<size_t>(A_) * kBlock * U_ + 16);
  for (int v = 0; v < A_; ++v)
    for (int k = 0; k < kBlock * U_; ++k)
      slot_reach2_ally_[static_cast<size_t>(v) * kBlock * U_ + k] = slot_reach2_[static_cast<size_t>(k % U_) * U_ + v];
  // enemy_targets' tables as enemy columns (8 enemies per lane vector): sight^2, reach^2 to ally
  // v, -1 where enemy k's weapon hits ally v's layer
  const int Npad = (N_ + 15) / 16 * 16;  // whole 16-enemy vectors (enemy_scan_avx512)
  enemy_batch_ = A_ >= 8;  // with fewer allies the per-enemy scan is shorter than the batch's pre-pass
  enemy_sight2_.resize(Npad);
  enemy_armed_.resize(Npad);
  ally_reach2_.resize(static_cast<size_t>(A_) * Npad);
  ally_hit_by_.resize(static_cast<size_t>(A_) * Npad);
  for (int k = 0; k < N_; ++k) {
    const UnitStats& s = *map_.slot_stats[A_ + k];
    enemy_sight2_[k] = s.sight * s.sight;
    enemy_armed_[k] = s.healer ? 0 : -1;
    for (int v = 0; v < A_; ++v) {
      ally_reach2_[static_cast<size_t>(v) * Npad + k] = slot_reach2_[static_cast<size_t>(A_ + k) * U_ + v];
      ally_hit_by_[static_cast<size_t>(v) * Npad + k] = (slot_layer_[v] == kLayerAir ? s.hits_air : s.hits_ground) ? -1 : 0;
    }
  }
  radius_uniform_ = std::all_of(&slot_radius_[0], &slot_radius_[0] + U_, [&](float r) { return r == slot_radius_[0]; });
  // enemy_scan_avx512's faster forms: no ally healer; every weapon hits every ally at one reach
  scan_threats_only_ = true;
  scan_uniform_ = true;
  for (int v = 0; v < A_; ++v) {
    if (map_.slot_stats[v]->healer) scan_threats_only_ = false;
    for (int k = 0; k < N_; ++k)
      if (ally_hit_by_[static_cast<size_t>(v) * Npad + k] != -1 ||
          std::bit_cast<uint32_t>(ally_reach2_[static_cast<size_t>(v) * Npad + k]) != std::bit_cast<uint32_t>(ally_reach2_[k]))
        scan_uniform_ = false;
  }
  for (Buffer<float>* b : {&unit_x_, &unit_y_, &unit_hp_, &unit_shield_, &unit_energy_, &unit_cooldown_, &unit_goal_x_,
                           &unit_goal_y_})
    b->resize(EU + 128);  // + 128: 8- and 16-wide reads over the last env's units, decide_block_avx512's 128-slot windows
  unit_alive_.resize(EU + 128);
  unit_order_.resize(EU + 16);  // + 16: decide_block's 8-wide reads
  unit_target_.resize(EU + 16);
  unit_hit_by_.resize(EU + 16);
  unit_calm_.resize(EU + 16);  // + 16: enemy_targets' 8-wide reads up to the 16-enemy padding
  agent_last_action_.resize(static_cast<size_t>(E_) * A_);
  agent_avail_.resize(static_cast<size_t>(E_) * A_ * K_ + 16);  // + 16: enemy_rows5_avx512's 16-wide reads
  agent_graph_bits_.resize(static_cast<size_t>(E_) * A_);
  env_nnz_.resize(E_);
  block_off_.resize((E_ + kBlock - 1) / kBlock);
  block_nnz_.resize((E_ + kBlock - 1) / kBlock);
  env_steps_.resize(E_);
  env_invalid_.resize(E_);
  env_return_.resize(E_);
  env_rng_.resize(E_);
  // outputs far larger than the caches go out with streaming stores (no read-for-ownership)
  const size_t out_bytes = static_cast<size_t>(E_) * (static_cast<size_t>(A_) * obs_dim() + map_.state_dim) * sizeof(float);
  stream_outputs_ = opt_.stream < 0 ? out_bytes >= kStreamBytes : opt_.stream > 0;
  // the rows form's blocks stream at any size unless stream=off: with plain stores 3m's 0.9 MB of
  // blocks ran 1.04-1.13x slower at 2 threads (a block's lines move between the workers, whose
  // balanced split of the blocks changes from step to step), ~1.0 at 1 thread
  rows_stream_ = opt_.stream != 0;
  wide_stream_ = active_simd() == SimdLevel::Avx512;
  enemy_rows16_ = active_simd() == SimdLevel::Avx512 && map_.utb == 0 && map_.sh_e == 0 && N_ >= 8;  // the marine maps but 3m
  ally_rows16_ = active_simd() == SimdLevel::Avx512 && map_.utb == 0 && map_.sh_a == 0 && A_ >= 8;
  state16_ = active_simd() == SimdLevel::Avx512 && map_.utb == 0 && map_.sh_a == 0 && map_.sh_e == 0 && U_ > 8 &&
             std::none_of(map_.slot_stats.begin(), map_.slot_stats.begin() + A_, [](const UnitStats* st) { return st->healer; });
  geometry16_ = active_simd() == SimdLevel::Avx512 && U_ > 8;  // U <= 8: one 8-wide vector per agent
  // the rows form straight from the unit data (no dense row): MAT's 16-wide ally and enemy rows,
  // else runs of units where they beat compressing the composed row
  const bool pairs16 = opt_.obs == kObsMat && ally_rows16_ && enemy_rows16_ && opt_.rows_writer != 1;
  rows_units_ = pairs16 || (active_simd() == SimdLevel::Avx512 &&
                            (opt_.rows_writer == 0 || (opt_.rows_writer < 0 && units_beat_compress())));
  // the most nonzeros a row can hold: every field of every unit block, one entry per one-hot
  // group (type, last action), the move feats, the own fields (MAT: lead, hp, [shield], [type],
  // last action, agent id; its three constant zeros never count)
  const int ally_nz = 5 + map_.sh_a + (map_.utb > 0), enemy_nz = 5 + map_.sh_e + (map_.utb > 0);
  row_nnz_ = opt_.obs == kObsMat ? (A_ - 1) * (ally_nz + 1) + N_ * enemy_nz + 4 + (2 + map_.sh_a + (map_.utb > 0)) + 2
                                 : 4 + N_ * enemy_nz + (A_ - 1) * ally_nz + 1 + map_.sh_a + (map_.utb > 0);
  EnvSpec rows_spec;
  rows_spec.n_agents = A_;
  rows_spec.obs_row_nnz = row_nnz_;
  env_cap_ = matgat::obs_env_cap(rows_spec);
  // MAT's rows of both kinds 16 units at a time compute dist / 9, dx / 9, dy / 9 themselves
  geometry_dist_only_ = geometry16_ && enemy_rows16_ && ally_rows16_ && opt_.obs == kObsMat;
  enemy_scan16_ = active_simd() == SimdLevel::Avx512 && N_ > 8;  // 8m: one 8-wide vector
  sep_avx512_ = active_simd() == SimdLevel::Avx512 && U_ > 8;  // 16 envs per vector (separation_envs_avx512)
  displace16_ = active_simd() == SimdLevel::Avx512;
  graph16_ = active_simd() == SimdLevel::Avx512;
  // decide over (env, unit) slots needs every unit's intent to depend on its own state only: no
  // healer (heal intents feed the enemies' threat rank), no grid paths, no colossi goal, and
  // every enemy weapon hits every ally (the slot scan does not test layers)
  decide_wide_ = !map_.def->attack_colossi;
  for (int k0 = 0; k0 < kBlock * U_; k0 += 8)
    if (k0 % U_ + 7 >= 2 * U_) decide_wide_ = false;  // an 8-slot vector would span 3 envs
  for (int u = 0; u < U_; ++u) {
    const UnitStats& st = *map_.slot_stats[u];
    if (st.healer || (terrain_->has_cliffs() && st.layer == kLayerGround && !st.cliff_walker)) decide_wide_ = false;
    if (u >= A_)
      for (int v = 0; v < A_; ++v)
        if (!(slot_layer_[v] == kLayerAir ? st.hits_air : st.hits_ground)) decide_wide_ = false;
  }
  // decide_block_avx512 where AVX-512 is active; its permute windows of 32, 48 or 128 slots where
  // every 16-slot vector's envs lie within them from the row of its first slot's env
  int reach = 0;  // the largest window index a vector needs
  for (int k0 = 0; k0 < kBlock * U_; k0 += 16) {
    const int last = std::min(k0 + 15, kBlock * U_ - 1);
    reach = std::max(reach, last - last % U_ + U_ - 1 - (k0 - k0 % U_));
  }
  decide_window_ = reach < 32 ? 2 : reach < 48 ? 3 : reach < 128 ? 8 : 0;
  // by gathers (27m_vs_30m) only where enemy_targets scans the allies: no map has the gathered
  // in-loop scan, so it is not offered untested
  decide16_ = decide_wide_ && active_simd() == SimdLevel::Avx512 && (decide_window_ > 0 || enemy_batch_);
  // separation_envs' same-layer pairs, listed row-major
  MATGAT_CHECK(U_ <= kSepEnvsUnits, "smac:", map_.def->name, ": ", U_, " units, at most ", kSepEnvsUnits);
  for (int i = 0; i < U_; ++i)
    for (int j = i + 1; j < U_; ++j)
      if (slot_layer_[i] == slot_layer_[j]) {
        const float R = slot_sep_[i] + slot_sep_[j];
        sep_pairs_.push_back(SepPair{i, j, R, R * R});
      }
  // the pairs by unit i, each run's cross tail (j >= A) and its largest R; not on maps with < 4
  // enemies, where the box costs as much as the tails it skips (3m: 0.98 with it, session 17)
  for (int q = 0; q < static_cast<int>(sep_pairs_.size());) {
    SepRun run{sep_pairs_[q].i, q, -1, q, 0.0f};
    for (; run.q1 < static_cast<int>(sep_pairs_.size()) && sep_pairs_[run.q1].i == run.i; ++run.q1) {
      const SepPair& p = sep_pairs_[run.q1];
      if (run.i < A_ && p.j >= A_) {
        if (run.qc < 0) run.qc = run.q1;
        run.Rc = std::max(run.Rc, p.R);
      }
    }
    if (run.qc < 0 || N_ < 4) run.qc = run.q1;
    sep_cross_ = sep_cross_ || run.qc < run.q1;
    sep_runs_.push_back(run);
    q = run.q1;
  }
  const int workers = pool_ ? pool_->size() : 1;
  for (int w = 0; w < workers; ++w) {
    auto s = std::make_unique<Scratch>();
    s->mv_x.resize(kBlock * U_ + 16);  // + 16: separation's wide read-modify-write of the last row
    s->mv_y.resize(kBlock * U_ + 16);
    s->ray_bits.resize(kBlock * U_ / 16 + 1);
    s->fire.resize(kBlock * U_ + 16);  // + 16: fire_and_heal_block's 16-slot reads
    s->heal.resize(kBlock * U_ + 16);
    for (int k = 0; k < 2; ++k) {
      s->pending[k].resize(kBlock * U_);
      s->next[k].resize(kBlock * U_);
    }
    for (Buffer<float>* b : {&s->dist, &s->dist_n, &s->dx_n, &s->dy_n}) b->resize(static_cast<size_t>(A_) * U_ + 16);  // + 16: 8- and 16-wide accesses of the last row
    s->hp_frac.resize(U_ + 16);  // + 16: unit_fractions' 8-wide tail, enemy_rows5_avx512's 16-wide reads
    s->sh_frac.resize(U_ + 16);
    s->obs_row.resize(std::max(map_.mat_obs_dim, map_.smac_obs_dim));
    s->zero_row.resize(std::max(map_.mat_obs_dim, map_.smac_obs_dim));
    // per unit row a type and a last-action one-hot; own row + agent id; + 16: ally_rows5_avx512's
    // whole-vector store of its offsets
    s->hot.resize(2 * U_ + 4 + 16);
    s->state_row.resize(map_.state_dim);
    // + O + 32: a row's entries are checked against row_nnz_ after it is composed, and the
    // compresses store whole vectors past the count
    s->rows_col.resize(static_cast<size_t>(env_cap_) + obs_dim() + 32);
    s->rows_val.resize(static_cast<size_t>(env_cap_) + obs_dim() + 32);
    s->rows_ptr.resize(A_ + 1);
    s->prev_hs.resize(kBlock * N_);
    s->prev_alive.resize(kBlock * N_);
    s->enemy_attacker.resize((N_ + 15) / 16 * 16);
    s->enemy_scan.resize((N_ + 15) / 16 * 16);
    s->stepped.resize((E_ + kBlock - 1) / kBlock);
    s->block_off.resize((E_ + kBlock - 1) / kBlock);
    scratch_.push_back(std::move(s));
  }
}

CombatSim::~CombatSim() = default;

CombatStats CombatSim::stats() const {
  CombatStats t;
  for (const auto& s : scratch_) {
    t.rays += s->stats.rays;
    t.ray_packets += s->stats.ray_packets;
    t.embree_seconds += s->stats.embree_seconds;
  }
  return t;
}

void CombatSim::clear_stats() {
  for (auto& s : scratch_) s->stats = CombatStats{};
}

// ---- episode start -----------------------------------------------------------------------------

void CombatSim::reset_env(int e) {
  const size_t o = static_cast<size_t>(e) * U_;
  for (int u = 0; u < U_; ++u) {
    const UnitStats& s = *map_.slot_stats[u];
    unit_x_[o + u] = map_.spawn_x[u];
    unit_y_[o + u] = map_.spawn_y[u];
    unit_hp_[o + u] = s.hp_max;
    unit_shield_[o + u] = s.shield_max;
    unit_energy_[o + u] = s.healer ? kEnergyStart : 0;
    unit_cooldown_[o + u] = 0;
    unit_goal_x_[o + u] = map_.def->attack_x;
    unit_goal_y_[o + u] = map_.def->attack_y;
    unit_alive_[o + u] = 1;
    unit_order_[o + u] = u < A_ ? kOrderIdle : kOrderAttackMove;  // the map trigger's attack order
    unit_target_[o + u] = -1;
    unit_hit_by_[o + u] = -1;
    unit_calm_[o + u] = 0;
  }
  for (int i = 0; i < A_; ++i) agent_last_action_[static_cast<size_t>(e) * A_ + i] = -1;
  env_steps_[e] = 0;
  env_return_[e] = 0;
  env_invalid_[e] = 0;
}

void CombatSim::reset(uint64_t seed, const StepOut& out) {
  check_out(out);
  for (int e = 0; e < E_; ++e) env_rng_[e] = Rng(seed, rng_stream(RngDomain::Env, env_offset_ + e)).state();
  auto body = [&](int w, int64_t b, int64_t end) {
    Scratch& s = *scratch_[w];
    for (int64_t e = b; e < end; ++e) {
      reset_env(static_cast<int>(e));
      out.reward[e] = 0;
      out.terminated[e] = 0;
      out.truncated[e] = 0;
      out.info[e] = EpisodeInfo{};
      write_outputs(s, static_cast<int>(e), out);
    }
    _mm_sfence();  // streaming stores are visible before the caller reads the outputs
  };
  if (pool_) pool_->parallel_for(E_, body);
  else body(0, 0, E_);
  write_graph(out);
}

// ---- scenario set-up (tests, demos) -------------------------------------------------------------

void CombatSim::set_unit(int e, int u, float x, float y, float hp, float shield, bool alive) {
  const size_t k = static_cast<size_t>(e) * U_ + u;
  unit_x_[k] = x;
  unit_y_[k] = y;
  unit_hp_[k] = alive ? hp : 0;
  unit_shield_[k] = alive ? shield : 0;
  unit_alive_[k] = alive;
  if (!alive) {
    unit_order_[k] = kOrderIdle;
    unit_target_[k] = -1;
  }
}

void CombatSim::set_energy(int e, int u, float energy) { unit_energy_[static_cast<size_t>(e) * U_ + u] = energy; }

void CombatSim::set_order_idle(int e, int u) {
  unit_order_[static_cast<size_t>(e) * U_ + u] = kOrderIdle;
  unit_target_[static_cast<size_t>(e) * U_ + u] = -1;
}

void CombatSim::set_attack_move(int e, int u) {
  unit_order_[static_cast<size_t>(e) * U_ + u] = kOrderAttackMove;
  unit_target_[static_cast<size_t>(e) * U_ + u] = -1;
}

void CombatSim::refresh(const StepOut& out) {
  check_out(out);
  Scratch& s = *scratch_[0];
  for (int e = 0; e < E_; ++e) write_outputs(s, e, out);
  write_graph(out);
}

// ---- one agent step ----------------------------------------------------------------------------

void CombatSim::validate_actions(const int32_t* actions) const {
  if (!actions_valid(actions, 0, static_cast<int64_t>(E_) * A_)) name_invalid_action(actions);
}

// Whether actions [f0, f1) of the (E, A) batch are in [0, K) and available: 8 at a time (byte
// gathers from the + 16 padded mask), the rest one by one.
bool CombatSim::actions_valid(const int32_t* actions, int64_t f0, int64_t f1) const {
  const int* avail4 = reinterpret_cast<const int*>(agent_avail_.data());
  const __m256i K = _mm256_set1_epi32(K_), minus1 = _mm256_set1_epi32(-1), byte = _mm256_set1_epi32(0xFF);
  const __m256i lane_k = _mm256_mullo_epi32(_mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), K);
  __m256i bad = _mm256_setzero_si256();
  int64_t f = f0;
  for (; f + 8 <= f1; f += 8) {
    const __m256i a = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(actions + f));
    const __m256i in = _mm256_and_si256(_mm256_cmpgt_epi32(a, minus1), _mm256_cmpgt_epi32(K, a));
    const __m256i idx = _mm256_add_epi32(_mm256_add_epi32(_mm256_set1_epi32(static_cast<int32_t>(f * K_)), lane_k), a);
    const __m256i av = _mm256_and_si256(_mm256_mask_i32gather_epi32(_mm256_setzero_si256(), avail4, idx, in, 1), byte);
    bad = _mm256_or_si256(bad, _mm256_cmpeq_epi32(av, _mm256_setzero_si256()));
  }
  bool any_bad = !_mm256_testz_si256(bad, bad);
  for (; f < f1; ++f) {
    const int32_t a = actions[f];
    any_bad |= !(a >= 0 && a < K_ && agent_avail_[static_cast<size_t>(f) * K_ + a]);
  }
  return !any_bad;
}

// Throws the error naming the first unavailable action of the batch (the caller found one).
void CombatSim::name_invalid_action(const int32_t* actions) const {
  for (int e = 0; e < E_; ++e)
    for (int i = 0; i < A_; ++i) {
      const int32_t a = actions[static_cast<size_t>(e) * A_ + i];
      const bool ok = a >= 0 && a < K_ && agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_ + a];
      if (!ok)
        throw Error(cat("smac:", map_.def->name, ": env ", e, " agent ", i, " chose action ", a,
                        ", which is not available (", a < 0 || a >= K_ ? "outside [0, " + std::to_string(K_) + ")" :
                        "masked out", "; env option invalid_action=stop treats it as stop)"));
    }
  throw Error(cat("smac:", map_.def->name, ": an action was found unavailable but none is named (internal error)"));
}

void CombatSim::step(const int32_t* actions, const StepOut& out) {
  check_out(out);
  const int64_t blocks = (E_ + kBlock - 1) / kBlock;
  if (pool_ && pool_->size() > 1) return step_in_one_region(actions, blocks, out);
  if (opt_.invalid_is_error) validate_actions(actions);
  for (int64_t k = 0; k < blocks; ++k) {
    const int b0 = static_cast<int>(k) * kBlock;
    step_block(*scratch_[0], b0, std::min(E_, b0 + kBlock), actions, out);
    _mm_sfence();  // streaming stores are visible before the caller reads the outputs
  }
  write_graph(out);
}

// With a pool, a step is one pool region in three phases. (1) Worker w checks the actions of its
// static chunk of blocks, the chunk parallel_for_balanced starts it on, whose avail rows it wrote
// last step (a check on the calling thread read the other worker's lines and their next writes
// took them back, session 18). (2) If every chunk passed (so a bad action leaves the batch as it
// was), the blocks, balanced: a worker that finishes its share takes the others' last blocks (a
// block's results do not depend on the worker: its Scratch holds only temporaries). (3) Each
// worker writes the graph CSR rows of the blocks it stepped, whose bits are in its own cache.
// Three regions a step (check, blocks, the CSR) cost 3m at 2 threads ~4 % (session 19).
void CombatSim::step_in_one_region(const int32_t* actions, int64_t blocks, const StepOut& out) {
  const int W = pool_->size();
  auto check = [&](int w) {
    Scratch& s = *scratch_[w];
    s.n_stepped = 0;
    if (!opt_.invalid_is_error) return true;
    const auto [b0, b1] = static_chunk(blocks, W, w);
    return actions_valid(actions, b0 * kBlock * A_, std::min<int64_t>(E_, b1 * kBlock) * A_);
  };
  auto block = [&](int w, int64_t k) {
    Scratch& s = *scratch_[w];
    const int b0 = static_cast<int>(k) * kBlock, b1 = std::min(E_, b0 + kBlock);
    step_block(s, b0, b1, actions, out);
    if (out.graph.row_ptr) block_nnz_[k] = std::accumulate(&env_nnz_[b0], &env_nnz_[b0] + (b1 - b0), int32_t{0});
    s.stepped[s.n_stepped++] = static_cast<int32_t>(k);
    _mm_sfence();  // streaming stores are visible before the region's barrier
  };
  auto csr = [&](int w) { graph_rows_stepped(*scratch_[w], w == 0, out); };
  if (!pool_->parallel_for_balanced_phased(blocks, check, block, csr)) name_invalid_action(actions);
  if (!out.graph.row_ptr) return;
  // the CSR's checks, as write_graph makes them (a worker skips the CSR when either fails)
  MATGAT_CHECK(out.graph.n_rows == static_cast<int64_t>(E_) * A_, "graph.n_rows ", out.graph.n_rows, " != E*A ",
               static_cast<int64_t>(E_) * A_);
  const int64_t nnz = std::accumulate(&block_nnz_[0], &block_nnz_[0] + blocks, int64_t{0});
  MATGAT_CHECK(nnz <= out.graph.capacity, "graph capacity ", out.graph.capacity, " < nnz ", nnz);
}

void CombatSim::step_block(Scratch& s, int b0, int b1, const int32_t* actions, const StepOut& out) {
  // remember the enemies' hp + shield for the reward, then issue the agents' commands
  for (int e = b0; e < b1; ++e) {
    const int r = e - b0;
    const size_t o = static_cast<size_t>(e) * U_ + A_;
    for (int k = 0; k < N_; ++k) {
      s.prev_hs[r * N_ + k] = unit_hp_[o + k] + unit_shield_[o + k];
      s.prev_alive[r * N_ + k] = unit_alive_[o + k];
    }
    apply_commands(s, e, actions);
  }
  // 8 game loops
  for (int loop = 0; loop < kLoopsPerStep; ++loop) game_loop_block(s, b0, b1);
  // reward, termination, auto-reset, outputs
  for (int e = b0; e < b1; ++e) {
    const int r = e - b0;
    finish_step(s, e, &s.prev_hs[r * N_], &s.prev_alive[r * N_], out);
    write_outputs(s, e, out);
  }
}

// SMAC's commands (spec §3): stop, move 2 cells, attack enemy j / heal ally j; queue replaced.
void CombatSim::apply_commands(Scratch&, int e, const int32_t* actions) {
  const size_t o = static_cast<size_t>(e) * U_;
  for (int i = 0; i < A_; ++i) {
    int32_t a = actions[static_cast<size_t>(e) * A_ + i];
    const bool ok = a >= 0 && a < K_ && agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_ + a];
    if (!ok) {
      env_invalid_[e]++;
      a = unit_alive_[o + i] ? 1 : 0;
    }
    agent_last_action_[static_cast<size_t>(e) * A_ + i] = a;
    if (!unit_alive_[o + i] || a == 0) continue;
    const UnitStats& st = *map_.slot_stats[i];
    uint8_t& order = unit_order_[o + i];
    if (a == 1) {
      order = kOrderIdle;
    } else if (a <= 5) {
      const float dx = a == 4 ? kMoveAmount : a == 5 ? -kMoveAmount : 0;
      const float dy = a == 2 ? kMoveAmount : a == 3 ? -kMoveAmount : 0;
      order = kOrderMove;
      unit_goal_x_[o + i] = unit_x_[o + i] + dx;
      unit_goal_y_[o + i] = unit_y_[o + i] + dy;
    } else if (st.healer) {
      order = kOrderHeal;
      unit_target_[o + i] = static_cast<int16_t>(a - 6);
    } else {
      const int t = A_ + (a - 6);
      const bool air = map_.slot_stats[t]->layer == kLayerAir;
      // SC2 rejects an attack on a unit the weapon cannot hit: the unit then just stops.
      if (air ? st.hits_air : st.hits_ground) {
        order = kOrderAttack;
        unit_target_[o + i] = static_cast<int16_t>(t);
      } else {
        order = kOrderIdle;
      }
    }
  }
}

void CombatSim::game_loop_block(Scratch& s, int b0, int b1) {
  // decide every unit's intent from the positions at the start of the loop
  if (decide_wide_) decide_block(s, b0, b1);
  else
    for (int e = b0; e < b1; ++e) decide(s, e, e - b0);
  // volleys and heals land, in unit order
  fire_and_heal_block(s, b0, b1);
  deaths(b0, b1);
  // movement, blocked by the terrain
  displace_block(s, b0, b1);
  // bodies push apart
  if (sep_avx512_)
    separation_envs_avx512(b1 - b0, U_, A_, &unit_x_[static_cast<size_t>(b0) * U_], &unit_y_[static_cast<size_t>(b0) * U_],
                           &unit_alive_[static_cast<size_t>(b0) * U_], sep_pairs_.data(), sep_runs_.data(),
                           static_cast<int>(sep_runs_.size()), sep_cross_, s.mv_x.data(), s.mv_y.data());
  else
    separation_envs(s, b0, b1);
  displace_block(s, b0, b1);
  regenerate(b0, b1);
}

// The unit u responds to (the last one that hit it, while u is not yet calm), -1 none.
int CombatSim::responds_to(size_t o, int u) const {
  return unit_calm_[o + u] < kRespondLoops ? unit_hit_by_[o + u] : -1;
}

// u keeps its target tgt: alive, seen (or the unit u responds to) and still in weapon range.
bool CombatSim::keeps_target(size_t o, int u, int tgt, int attacker, float sight2) const {
  const float dx = unit_x_[o + tgt] - unit_x_[o + u], dy = unit_y_[o + tgt] - unit_y_[o + u];
  const float d2 = std::fma(dy, dy, dx * dx);
  return unit_alive_[o + tgt] && (d2 < sight2 || tgt == attacker) && d2 <= slot_reach2_[static_cast<size_t>(u) * U_ + tgt];
}

// Stock enemy AI target choice (spec §6 after PYSC2's auto-targeting; the exact rule is in
// docs/combat.md). Candidates: living allies the weapon can hit within sight, and for one second
// the ally that last hit the unit (it responds to attacks). A target still in weapon range is
// kept; otherwise the best candidate by (armed or healing, in weapon range, nearest, lowest slot).
// The medivac takes the nearest injured biological friend.
void CombatSim::acquire_target(Scratch& s, int e, int r, int u) {
  const size_t o = static_cast<size_t>(e) * U_;
  const UnitStats& st = *map_.slot_stats[u];
  const float x = unit_x_[o + u], y = unit_y_[o + u], sight2 = st.sight * st.sight;
  int16_t& tgt = unit_target_[o + u];
  if (st.healer) {
    if (tgt >= 0) {
      const float dx = unit_x_[o + tgt] - x, dy = unit_y_[o + tgt] - y;
      if (!unit_alive_[o + tgt] || !(unit_hp_[o + tgt] < slot_hp_max_[tgt]) || std::fma(dy, dy, dx * dx) > sight2) tgt = -1;
    }
    if (tgt >= 0) return;
    float best = sight2;
    for (int v = A_; v < U_; ++v) {
      if (v == u || !unit_alive_[o + v] || !(map_.slot_stats[v]->attrs & kAttrBio)) continue;
      if (!(unit_hp_[o + v] < slot_hp_max_[v])) continue;
      const float dx = unit_x_[o + v] - x, dy = unit_y_[o + v] - y, d2 = std::fma(dy, dy, dx * dx);
      if (d2 <= best) {
        if (d2 < best || tgt < 0) tgt = static_cast<int16_t>(v);
        best = d2;
      }
    }
    return;
  }
  const int attacker = responds_to(o, u);
  if (tgt >= 0 && keeps_target(o, u, tgt, attacker, sight2)) return;
  const float* reach2 = &slot_reach2_[static_cast<size_t>(u) * U_];
  const float* ux = &unit_x_[o];
  const float* uy = &unit_y_[o];
  const uint8_t* alive = &unit_alive_[o];
  // few allies (>= 8: enemy_targets, the same rule 8 enemies at a time): one ally at a time
  int best = -1, best_rank = -1;
  float best_d2 = 0;
  for (int v = 0; v < A_; ++v) {
    if (!alive[v] || !(slot_layer_[v] == kLayerAir ? st.hits_air : st.hits_ground)) continue;
    const float dx = ux[v] - x, dy = uy[v] - y, d2 = std::fma(dy, dy, dx * dx);
    if (!(d2 < sight2) && v != attacker) continue;
    const bool threat = map_.slot_stats[v]->healer ? s.heal[r * U_ + v] >= 0 : true;
    const int rank = (threat ? 2 : 0) + (d2 <= reach2[v] ? 1 : 0);
    if (rank > best_rank || (rank == best_rank && d2 < best_d2)) {
      best = v;
      best_rank = rank;
      best_d2 = d2;
    }
  }
  tgt = static_cast<int16_t>(best);
}

// acquire_target for all non-healer enemies on attack-move at once: the kept targets first (one
// enemy at a time), then the scans of the others with 8 enemies per lane vector, allies in
// ascending slot order and the scalar rule's strict update (higher rank, or equal rank and
// smaller d2), so ties keep the lowest slot as in acquire_target's scan.
void CombatSim::enemy_targets(Scratch& s, int e, int r) {
  const size_t o = static_cast<size_t>(e) * U_;
  const int Npad = (N_ + 15) / 16 * 16;  // the tables' stride
  int32_t* scan = s.enemy_scan.data();     // (Npad) -1: enemy k needs a scan
  int32_t* att = s.enemy_attacker.data();  // (Npad) the ally it responds to, -1 none
  const float* ux = &unit_x_[o];
  const float* uy = &unit_y_[o];
  const uint8_t* alive = &unit_alive_[o];
  const __m256i minus1 = _mm256_set1_epi32(-1), two = _mm256_set1_epi32(2), zi = _mm256_setzero_si256();
  // 8 enemies at a time: the living armed ones on attack-move that do not keep their target
  // (keeps_target's test with gathers at the targets) need a scan; att = responds_to
  if (enemy_scan16_ && A_ <= 32) {  // the same test 16 enemies at a time, the targets by permutes
    if (!enemy_keep_avx512(A_, N_, U_, ux, uy, alive, &unit_order_[o], kOrderAttackMove, enemy_armed_.data(), &unit_calm_[o],
                           &unit_hit_by_[o], &unit_target_[o], kRespondLoops, enemy_sight2_.data(), slot_reach2_.data(), scan, att))
      return;
    return enemy_scan_avx512(A_, N_, Npad, ux, uy, alive, slot_healer_.data(), &s.heal[r * U_], enemy_sight2_.data(), scan, att,
                             ally_reach2_.data(), ally_hit_by_.data(), scan_threats_only_, scan_uniform_, &unit_target_[o + A_]);
  }
  const int* alive4 = reinterpret_cast<const int*>(alive);  // byte gathers (4 bytes read, padded)
  __m256i any = zi;
  for (int k0 = 0; k0 < N_; k0 += 8) {  // scan / att past N rounded up to 8 stay 0 (zeroed buffers)
    const int u0 = A_ + k0;
    const __m256i ord = _mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(&unit_order_[o + u0])));
    const __m256i live = _mm256_and_si256(_mm256_and_si256(lanes_below(N_ - k0), alive8(alive + u0)),
                                          _mm256_and_si256(_mm256_cmpeq_epi32(ord, _mm256_set1_epi32(kOrderAttackMove)),
                                                           _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&enemy_armed_[k0]))));
    const __m256i calm = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&unit_calm_[o + u0]));
    const __m256i hb = _mm256_cvtepi16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(&unit_hit_by_[o + u0])));
    const __m256i attacker = _mm256_blendv_epi8(minus1, hb, _mm256_cmpgt_epi32(_mm256_set1_epi32(kRespondLoops), calm));
    const __m256i tgt = _mm256_cvtepi16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(&unit_target_[o + u0])));
    const __m256i has = _mm256_and_si256(live, _mm256_cmpgt_epi32(tgt, minus1));
    const __m256 hm = _mm256_castsi256_ps(has), zero = _mm256_setzero_ps();
    const __m256 dx = _mm256_sub_ps(_mm256_mask_i32gather_ps(zero, ux, tgt, hm, 4), _mm256_loadu_ps(ux + u0));
    const __m256 dy = _mm256_sub_ps(_mm256_mask_i32gather_ps(zero, uy, tgt, hm, 4), _mm256_loadu_ps(uy + u0));
    const __m256 d2 = _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx));
    const __m256i seen = _mm256_or_si256(_mm256_castps_si256(_mm256_cmp_ps(d2, _mm256_loadu_ps(&enemy_sight2_[k0]), _CMP_LT_OQ)),
                                         _mm256_cmpeq_epi32(tgt, attacker));
    const __m256i ri = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_add_epi32(_mm256_set1_epi32(u0), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7)),
                                                           _mm256_set1_epi32(U_)), tgt);
    const __m256 reach = _mm256_mask_i32gather_ps(zero, slot_reach2_.data(), ri, hm, 4);
    const __m256i talive = _mm256_cmpgt_epi32(_mm256_and_si256(_mm256_mask_i32gather_epi32(zi, alive4, tgt, has, 1), _mm256_set1_epi32(0xFF)), zi);
    const __m256i keep = _mm256_and_si256(_mm256_and_si256(has, talive),
                                          _mm256_and_si256(seen, _mm256_castps_si256(_mm256_cmp_ps(d2, reach, _CMP_LE_OQ))));
    const __m256i need = _mm256_andnot_si256(keep, live);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(scan + k0), need);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(att + k0), attacker);
    any = _mm256_or_si256(any, need);
  }
  if (_mm256_testz_si256(any, any)) return;
  if (enemy_scan16_) {
    enemy_scan_avx512(A_, N_, Npad, ux, uy, alive, slot_healer_.data(), &s.heal[r * U_], enemy_sight2_.data(), scan, att,
                      ally_reach2_.data(), ally_hit_by_.data(), scan_threats_only_, scan_uniform_, &unit_target_[o + A_]);
    return;
  }
  for (int k0 = 0; k0 < N_; k0 += 8) {
    const __m256i need = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(scan + k0));
    if (_mm256_testz_si256(need, need)) continue;
    const __m256 ex = _mm256_loadu_ps(ux + A_ + k0), ey = _mm256_loadu_ps(uy + A_ + k0);
    const __m256 sight2 = _mm256_loadu_ps(&enemy_sight2_[k0]);
    const __m256i vatt = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(att + k0));
    __m256i best = minus1, best_rank = minus1;
    __m256 best_d2 = _mm256_setzero_ps();
    for (int v = 0; v < A_; ++v) {
      if (!alive[v]) continue;
      const bool threat = map_.slot_stats[v]->healer ? s.heal[r * U_ + v] >= 0 : true;
      const __m256 dx = _mm256_sub_ps(_mm256_set1_ps(ux[v]), ex), dy = _mm256_sub_ps(_mm256_set1_ps(uy[v]), ey);
      const __m256 d2 = _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx));
      const __m256i seen = _mm256_or_si256(_mm256_castps_si256(_mm256_cmp_ps(d2, sight2, _CMP_LT_OQ)),
                                           _mm256_cmpeq_epi32(vatt, _mm256_set1_epi32(v)));
      const __m256i cand = _mm256_and_si256(seen, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&ally_hit_by_[static_cast<size_t>(v) * Npad + k0])));
      const __m256i inr = _mm256_castps_si256(_mm256_cmp_ps(d2, _mm256_loadu_ps(&ally_reach2_[static_cast<size_t>(v) * Npad + k0]), _CMP_LE_OQ));
      // rank = 2 * threat + in range for candidates, -1 otherwise
      const __m256i rk = _mm256_blendv_epi8(minus1, _mm256_sub_epi32(threat ? two : _mm256_setzero_si256(), inr), cand);
      take_better(v, rk, d2, best, best_rank, best_d2);
    }
    alignas(32) int32_t lanes[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(lanes), best);
    for (unsigned bits = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(need))); bits; bits &= bits - 1) {
      const int l = std::countr_zero(bits);
      unit_target_[o + A_ + k0 + l] = static_cast<int16_t>(lanes[l]);
    }
  }
}

void CombatSim::decide(Scratch& s, int e, int r) {
  const size_t o = static_cast<size_t>(e) * U_;
  float* mvx = &s.mv_x[r * U_];
  float* mvy = &s.mv_y[r * U_];
  for (int u = 0; u < U_; ++u) {
    // the allies' intents (their heals) are final here: the enemies' target scans, 8 at a time
    if (u == A_ && enemy_batch_) enemy_targets(s, e, r);
    mvx[u] = 0;
    mvy[u] = 0;
    s.fire[r * U_ + u] = -1;
    s.heal[r * U_ + u] = -1;
    if (!unit_alive_[o + u]) continue;
    const UnitStats& st = *map_.slot_stats[u];
    uint8_t& order = unit_order_[o + u];
    if (order == kOrderAttackMove) {
      if (!enemy_batch_ || st.healer) acquire_target(s, e, r, u);
      const int t = unit_target_[o + u];
      if (t >= 0) {
        engage(s, e, r, u, t, st.healer);
        continue;
      }
      float gx = unit_goal_x_[o + u], gy = unit_goal_y_[o + u];
      if (map_.def->attack_colossi) {
        for (int v = 0; v < A_; ++v)
          if (unit_alive_[o + v]) {
            gx = unit_x_[o + v];
            gy = unit_y_[o + v];
            break;
          }
      }
      const float dx = gx - unit_x_[o + u], dy = gy - unit_y_[o + u];
      const float d = std::sqrt(std::fma(dy, dy, dx * dx));
      if (d > kAttackMoveArrive) walk_toward(s, e, r, u, gx, gy, d);
    } else if (order == kOrderMove) {
      const float dx = unit_goal_x_[o + u] - unit_x_[o + u], dy = unit_goal_y_[o + u] - unit_y_[o + u];
      const float d = std::sqrt(std::fma(dy, dy, dx * dx));
      if (d <= slot_speed_[u]) {
        mvx[u] = dx;
        mvy[u] = dy;
        order = kOrderIdle;
      } else {
        mvx[u] = dx / d * slot_speed_[u];
        mvy[u] = dy / d * slot_speed_[u];
      }
    } else if (order == kOrderAttack || order == kOrderHeal) {
      const int t = unit_target_[o + u];
      if (!unit_alive_[o + t]) {
        order = kOrderIdle;  // allies are Passive: they idle once the target is gone
        continue;
      }
      engage(s, e, r, u, t, order == kOrderHeal);
    }
  }
}

// decide for all (env, unit) slots of the block, 8 at a time (decide_wide_ maps): slot k is unit
// k % U of env b0 + k / U. The same formulas as decide, acquire_target, engage and walk_toward,
// their branches as lane masks; no unit's intent reads another's, so the order does not matter.
void CombatSim::decide_block(Scratch& s, int b0, int b1) {
  if (enemy_batch_)
    for (int e = b0; e < b1; ++e) enemy_targets(s, e, e - b0);
  const size_t o = static_cast<size_t>(b0) * U_;
  const int n = (b1 - b0) * U_;
  if (decide16_) {  // AVX-512: 16 slots per vector, the same operations (decide_block_avx512)
    DecideBlockArgs a{};
    a.n = n, a.U = U_, a.A = A_, a.window = decide_window_, a.scan_allies = !enemy_batch_;
    a.x = &unit_x_[o], a.y = &unit_y_[o], a.goal_x = &unit_goal_x_[o], a.goal_y = &unit_goal_y_[o], a.cooldown = &unit_cooldown_[o];
    a.alive = &unit_alive_[o], a.order = &unit_order_[o], a.target = &unit_target_[o], a.calm = &unit_calm_[o], a.hit_by = &unit_hit_by_[o];
    a.slot_unit = slot_unit_.data(), a.range_rep = slot_range_rep_.data(), a.radius_rep = slot_radius_rep_.data();
    a.speed_rep = slot_speed_rep_.data(), a.sight2_rep = slot_sight2_rep_.data(), a.radius = slot_radius_.data();
    a.radius_uniform = radius_uniform_;
    a.reach2 = slot_reach2_.data(), a.reach2_ally = slot_reach2_ally_.data(), a.reach2_ally_stride = kBlock * U_;
    a.range_slack = kRangeSlack, a.arrive = kAttackMoveArrive, a.respond_loops = kRespondLoops;
    a.order_move = kOrderMove, a.order_attack = kOrderAttack, a.order_attack_move = kOrderAttackMove;
    a.mv_x = s.mv_x.data(), a.mv_y = s.mv_y.data(), a.fire = s.fire.data(), a.heal = s.heal.data();
    decide_block_avx512(a);
    return;
  }
  const float* X = &unit_x_[o];  // gathers at (slot of unit 0 of the lane's env) + unit
  const float* Y = &unit_y_[o];
  const int* alive4 = reinterpret_cast<const int*>(&unit_alive_[o]);  // byte gathers (4 bytes read, padded)
  const __m256i minus1 = _mm256_set1_epi32(-1), two = _mm256_set1_epi32(2), byte = _mm256_set1_epi32(0xFF);
  const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), zi = _mm256_setzero_si256();
  const __m256 zero = _mm256_setzero_ps(), tiny = _mm256_set1_ps(1e-6f), arrive_d = _mm256_set1_ps(kAttackMoveArrive);
  const __m256 slack = _mm256_set1_ps(kRangeSlack);
  auto alive_at = [&](__m256i idx, __m256i m) {  // unit_alive_ of block slots idx as lane masks
    const __m256i b = _mm256_and_si256(_mm256_mask_i32gather_epi32(zi, alive4, idx, m, 1), byte);
    return _mm256_and_si256(m, _mm256_cmpgt_epi32(b, zi));
  };
  auto gather = [&](const float* base, __m256i idx, __m256i m) {
    return _mm256_mask_i32gather_ps(zero, base, idx, _mm256_castsi256_ps(m), 4);
  };
  auto d2_of = [](__m256 dx, __m256 dy) { return _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx)); };
  // U <= 8: a unit t of the lane's env is lane t of an 8-wide window at its env's row (a permute
  // per env instead of a gather)
  const bool small = U_ <= 8;
  const __m256 radius8 = _mm256_loadu_ps(slot_radius_.data());
  alignas(32) int32_t lanes[8];
  for (int k0 = 0; k0 < n; k0 += 8) {
    const int r0 = k0 - slot_unit_[k0], r1 = r0 + U_ < n ? r0 + U_ : r0;  // rows of the (at most) two envs of the lanes
    const __m256i live = _mm256_and_si256(lanes_below(n - k0), alive8(&unit_alive_[o + k0]));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(&s.heal[k0]), _mm_set1_epi16(-1));
    if (_mm256_testz_si256(live, live)) {
      _mm256_storeu_ps(&s.mv_x[k0], zero);
      _mm256_storeu_ps(&s.mv_y[k0], zero);
      _mm_storeu_si128(reinterpret_cast<__m128i*>(&s.fire[k0]), _mm_set1_epi16(-1));
      continue;
    }
    const __m256i ord = _mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(&unit_order_[o + k0])));
    __m256i tgt = _mm256_cvtepi16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(&unit_target_[o + k0])));
    const __m256i unit = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&slot_unit_[k0]));
    const __m256i row = _mm256_sub_epi32(_mm256_add_epi32(_mm256_set1_epi32(k0), lane), unit);  // (8) slot of unit 0
    const __m256i reach_row = _mm256_mullo_epi32(unit, _mm256_set1_epi32(U_));  // (8) u * U into slot_reach2_
    const __m256 x = _mm256_loadu_ps(X + k0), y = _mm256_loadu_ps(Y + k0);
    const __m256 second = _mm256_castsi256_ps(_mm256_cmpgt_epi32(row, _mm256_set1_epi32(r0)));  // lanes of the second env
    // unit t of each lane's env: x / y, alive (as masks under m), radius
    auto coord_of = [&](const float* a, __m256i ti, __m256i t, __m256i m) {
      if (!small) return gather(a, ti, m);
      return _mm256_blendv_ps(_mm256_permutevar8x32_ps(_mm256_loadu_ps(a + r0), t),
                              _mm256_permutevar8x32_ps(_mm256_loadu_ps(a + r1), t), second);
    };
    auto alive_of = [&](__m256i ti, __m256i t, __m256i m) {
      if (!small) return alive_at(ti, m);
      const __m256i a0 = _mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(&unit_alive_[o + r0])));
      const __m256i a1 = _mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(&unit_alive_[o + r1])));
      const __m256i a = _mm256_blendv_epi8(_mm256_permutevar8x32_epi32(a0, t), _mm256_permutevar8x32_epi32(a1, t),
                                           _mm256_castps_si256(second));
      return _mm256_and_si256(m, _mm256_cmpgt_epi32(a, zi));
    };
    auto radius_of = [&](__m256i t, __m256i m) {
      return small ? _mm256_permutevar8x32_ps(radius8, t) : gather(slot_radius_.data(), t, m);
    };
    const __m256i am = _mm256_and_si256(live, _mm256_cmpeq_epi32(ord, _mm256_set1_epi32(kOrderAttackMove)));
    // acquire_target (enemies on attack-move, few allies): keep the target, else scan the allies
    if (!enemy_batch_ && !_mm256_testz_si256(am, am)) {
      const __m256i calm = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&unit_calm_[o + k0]));
      const __m256i hb = _mm256_cvtepi16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(&unit_hit_by_[o + k0])));
      const __m256i attacker = _mm256_blendv_epi8(minus1, hb, _mm256_cmpgt_epi32(_mm256_set1_epi32(kRespondLoops), calm));
      const __m256 sight2 = _mm256_loadu_ps(&slot_sight2_rep_[k0]);
      const __m256i has = _mm256_and_si256(am, _mm256_cmpgt_epi32(tgt, minus1));
      const __m256i ti = _mm256_add_epi32(row, tgt);
      const __m256 d2 = d2_of(_mm256_sub_ps(coord_of(X, ti, tgt, has), x), _mm256_sub_ps(coord_of(Y, ti, tgt, has), y));
      const __m256i seen = _mm256_or_si256(_mm256_castps_si256(_mm256_cmp_ps(d2, sight2, _CMP_LT_OQ)), _mm256_cmpeq_epi32(tgt, attacker));
      __m256 reach;
      if (small) {  // slot_reach2_'s formula: (range_u + slack + r_u + r_t)^2, the same additions in order
        reach = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(_mm256_loadu_ps(&slot_range_rep_[k0]), slack),
                                            _mm256_loadu_ps(&slot_radius_rep_[k0])), radius_of(tgt, has));
        reach = _mm256_mul_ps(reach, reach);
      } else {
        reach = gather(slot_reach2_.data(), _mm256_add_epi32(reach_row, tgt), has);
      }
      const __m256i keep = _mm256_and_si256(_mm256_and_si256(alive_of(ti, tgt, has), seen),
                                            _mm256_castps_si256(_mm256_cmp_ps(d2, reach, _CMP_LE_OQ)));
      const __m256i scan = _mm256_andnot_si256(keep, am);
      if (!_mm256_testz_si256(scan, scan)) {
        // allies v ascending, the scalar's strict update; non-candidates rank -1 (all are threats).
        // The 8 lanes span at most two envs (decide_wide_): ally v is one of two broadcasts.
        __m256i best = minus1, best_rank = minus1;
        __m256 best_d2 = zero;
        for (int v = 0; v < A_; ++v) {
          const __m256 vx = _mm256_blendv_ps(_mm256_set1_ps(X[r0 + v]), _mm256_set1_ps(X[r1 + v]), second);
          const __m256 vy = _mm256_blendv_ps(_mm256_set1_ps(Y[r0 + v]), _mm256_set1_ps(Y[r1 + v]), second);
          const __m256 valive = _mm256_blendv_ps(_mm256_castsi256_ps(_mm256_set1_epi32(unit_alive_[o + r0 + v] ? -1 : 0)),
                                                 _mm256_castsi256_ps(_mm256_set1_epi32(unit_alive_[o + r1 + v] ? -1 : 0)), second);
          const __m256 vd2 = d2_of(_mm256_sub_ps(vx, x), _mm256_sub_ps(vy, y));
          const __m256i vseen = _mm256_or_si256(_mm256_castps_si256(_mm256_cmp_ps(vd2, sight2, _CMP_LT_OQ)),
                                                _mm256_cmpeq_epi32(attacker, _mm256_set1_epi32(v)));
          const __m256i cand = _mm256_and_si256(_mm256_castps_si256(valive), vseen);
          const __m256 vreach = _mm256_loadu_ps(&slot_reach2_ally_[static_cast<size_t>(v) * kBlock * U_ + k0]);
          const __m256i inr = _mm256_castps_si256(_mm256_cmp_ps(vd2, vreach, _CMP_LE_OQ));
          const __m256i rk = _mm256_blendv_epi8(minus1, _mm256_sub_epi32(two, inr), cand);
          take_better(v, rk, vd2, best, best_rank, best_d2);
        }
        tgt = _mm256_blendv_epi8(tgt, best, scan);
        _mm256_store_si256(reinterpret_cast<__m256i*>(lanes), tgt);
        for (unsigned bits = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(scan))); bits; bits &= bits - 1) {
          const int l = std::countr_zero(bits);
          unit_target_[o + k0 + l] = static_cast<int16_t>(lanes[l]);
        }
      }
    }
    // engage: attack-move with a target, or an attack order on a living target
    const __m256i am_t = _mm256_and_si256(am, _mm256_cmpgt_epi32(tgt, minus1));
    const __m256i atk = _mm256_and_si256(live, _mm256_cmpeq_epi32(ord, _mm256_set1_epi32(kOrderAttack)));
    const __m256i ti = _mm256_add_epi32(row, tgt);
    const __m256i atk_live = alive_of(ti, tgt, atk);
    const __m256i eng = _mm256_or_si256(am_t, atk_live);
    const __m256 tx = coord_of(X, ti, tgt, eng), ty = coord_of(Y, ti, tgt, eng);
    // one point per lane: the target when engaging, else the goal of an attack-move without a
    // target or of a move order (no lane needs both), so one square root serves both distances
    const __m256 gx = _mm256_loadu_ps(&unit_goal_x_[o + k0]), gy = _mm256_loadu_ps(&unit_goal_y_[o + k0]);
    const __m256 wx = _mm256_blendv_ps(gx, tx, _mm256_castsi256_ps(eng));
    const __m256 wy = _mm256_blendv_ps(gy, ty, _mm256_castsi256_ps(eng));
    const __m256 wdx = _mm256_sub_ps(wx, x), wdy = _mm256_sub_ps(wy, y);
    const __m256 wd = _mm256_sqrt_ps(d2_of(wdx, wdy));  // engage's d on eng lanes, the goal's elsewhere
    const __m256 range = _mm256_loadu_ps(&slot_range_rep_[k0]);
    const __m256 edge = _mm256_sub_ps(_mm256_sub_ps(wd, _mm256_loadu_ps(&slot_radius_rep_[k0])), radius_of(tgt, eng));
    const __m256i in_range = _mm256_castps_si256(_mm256_cmp_ps(edge, _mm256_add_ps(range, slack), _CMP_LE_OQ));
    const __m256i ready = _mm256_castps_si256(_mm256_cmp_ps(_mm256_loadu_ps(&unit_cooldown_[o + k0]), zero, _CMP_LE_OQ));
    const __m256i fire = _mm256_blendv_epi8(minus1, tgt, _mm256_and_si256(_mm256_and_si256(eng, in_range), ready));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(&s.fire[k0]),
                     _mm_packs_epi32(_mm256_castsi256_si128(fire), _mm256_extracti128_si256(fire, 1)));
    // the goal: an attack-move without a target walks on unless within kAttackMoveArrive, a move
    // order arrives when within its speed
    const __m256 speed = _mm256_loadu_ps(&slot_speed_rep_[k0]);
    const __m256i walk_goal = _mm256_and_si256(_mm256_andnot_si256(am_t, am), _mm256_castps_si256(_mm256_cmp_ps(wd, arrive_d, _CMP_GT_OQ)));
    const __m256i mov = _mm256_and_si256(live, _mm256_cmpeq_epi32(ord, _mm256_set1_epi32(kOrderMove)));
    const __m256i arrive = _mm256_and_si256(mov, _mm256_castps_si256(_mm256_cmp_ps(wd, speed, _CMP_LE_OQ)));
    // walk_toward: into weapon range (edge - range), to the attack-move goal (its distance), a
    // move order's goal (speed)
    const __m256i walk_eng = _mm256_andnot_si256(in_range, eng);
    __m256 max_step = _mm256_blendv_ps(speed, wd, _mm256_castsi256_ps(walk_goal));
    max_step = _mm256_blendv_ps(max_step, _mm256_sub_ps(edge, range), _mm256_castsi256_ps(walk_eng));
    const __m256i walk = _mm256_or_si256(_mm256_or_si256(walk_eng, walk_goal), _mm256_andnot_si256(arrive, mov));
    __m256 step = _mm256_blendv_ps(speed, max_step, _mm256_cmp_ps(max_step, speed, _CMP_LT_OQ));  // std::min(speed, max_step)
    const __m256 go = _mm256_and_ps(_mm256_castsi256_ps(walk), _mm256_and_ps(_mm256_cmp_ps(wd, tiny, _CMP_GT_OQ), _mm256_cmp_ps(step, zero, _CMP_GT_OQ)));
    step = _mm256_blendv_ps(step, wd, _mm256_cmp_ps(wd, step, _CMP_LT_OQ));  // std::min(step, d)
    __m256 mx = _mm256_and_ps(go, _mm256_mul_ps(_mm256_div_ps(wdx, wd), step));
    __m256 my = _mm256_and_ps(go, _mm256_mul_ps(_mm256_div_ps(wdy, wd), step));
    mx = _mm256_blendv_ps(mx, wdx, _mm256_castsi256_ps(arrive));  // an arriving move takes the rest of the way
    my = _mm256_blendv_ps(my, wdy, _mm256_castsi256_ps(arrive));
    _mm256_storeu_ps(&s.mv_x[k0], mx);
    _mm256_storeu_ps(&s.mv_y[k0], my);
    // orders that end: a move that arrives, an attack whose target is gone (allies are Passive)
    const __m256i idle = _mm256_or_si256(arrive, _mm256_andnot_si256(atk_live, atk));
    for (unsigned bits = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(idle))); bits; bits &= bits - 1)
      unit_order_[o + k0 + std::countr_zero(bits)] = kOrderIdle;
  }
}

// Attack (or heal) t: in range -> volley when the cooldown allows; else walk into range.
void CombatSim::engage(Scratch& s, int e, int r, int u, int t, bool heal) {
  const size_t o = static_cast<size_t>(e) * U_;
  const float dx = unit_x_[o + t] - unit_x_[o + u], dy = unit_y_[o + t] - unit_y_[o + u];
  const float d = std::sqrt(std::fma(dy, dy, dx * dx));
  const float edge = d - slot_radius_[u] - slot_radius_[t];
  if (edge <= slot_range_[u] + kRangeSlack) {
    if (heal) {
      if (unit_hp_[o + t] < slot_hp_max_[t] && unit_energy_[o + u] > 0) s.heal[r * U_ + u] = static_cast<int16_t>(t);
    } else if (unit_cooldown_[o + u] <= 0) {
      s.fire[r * U_ + u] = static_cast<int16_t>(t);
    }
    return;
  }
  walk_toward(s, e, r, u, unit_x_[o + t], unit_y_[o + t], edge - slot_range_[u]);
}

// Displacement of u toward (tx, ty), at most max_step and its speed. Ground units that cannot
// walk cliffs follow the terrain's BFS path when the straight way is longer than the grid path.
void CombatSim::walk_toward(Scratch& s, int e, int r, int u, float tx, float ty, float max_step) {
  const size_t o = static_cast<size_t>(e) * U_;
  const UnitStats& st = *map_.slot_stats[u];
  const float x = unit_x_[o + u], y = unit_y_[o + u];
  float ax = tx, ay = ty, step = std::min(slot_speed_[u], max_step);
  if (terrain_->has_cliffs() && st.layer == kLayerGround && !st.cliff_walker) {
    const int c0 = Terrain::cell(x, y), cg = Terrain::cell(tx, ty);
    const int steps = terrain_->path_steps(cg, c0);
    if (c0 != cg && steps < 255 && steps > chebyshev(c0, cg)) {
      const int n = terrain_->path_next(cg, c0);
      ax = static_cast<float>(n % 32) + 0.5f;
      ay = static_cast<float>(n / 32) + 0.5f;
      step = slot_speed_[u];
    }
  }
  const float dx = ax - x, dy = ay - y;
  const float d = std::sqrt(std::fma(dy, dy, dx * dx));
  if (!(d > 1e-6f) || !(step > 0)) return;
  step = std::min(step, d);
  s.mv_x[r * U_ + u] = dx / d * step;
  s.mv_y[r * U_ + u] = dy / d * step;
}

// One attack of `damage` (bonus included) on t: shields first (shield armour 0), then hp minus
// armour, at least 0.5 when the attack reaches hp directly.
void CombatSim::hit(int e, int t, float damage, int by) {
  const size_t o = static_cast<size_t>(e) * U_;
  float& sh = unit_shield_[o + t];
  float& hp = unit_hp_[o + t];
  unit_calm_[o + t] = 0;
  unit_hit_by_[o + t] = static_cast<int16_t>(by);
  if (sh >= damage) {
    sh -= damage;
    return;
  }
  const bool had_shield = sh > 0;
  const float rest = damage - sh;
  sh = 0;
  const float armor = map_.slot_stats[t]->armor;
  hp -= std::max(rest - armor, had_shield ? 0.0f : kMinDamage);
}

// The volleys and heals of the block's (env, unit) slots in slot order (envs ascending, units in
// order, a unit's volley before its heal), visiting only the slots with one: 16 slots' fire / heal
// entries are tested per vector. An env's Philox stream is loaded at its first volley of the loop
// and saved when the next env's is loaded.
void CombatSim::fire_and_heal_block(Scratch& s, int b0, int b1) {
  const int n = (b1 - b0) * U_;
  const __m256i none = _mm256_set1_epi16(-1);
  Rng rng;
  int rng_env = -1;  // the env whose stream rng holds
  for (int k0 = 0; k0 < n; k0 += 16) {
    const __m256i f = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&s.fire[k0]));
    const __m256i h = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&s.heal[k0]));
    const __m256i act = _mm256_or_si256(_mm256_cmpgt_epi16(f, none), _mm256_cmpgt_epi16(h, none));
    uint32_t bits = static_cast<uint32_t>(_mm256_movemask_epi8(act)) & 0x55555555u;  // bit 2l: slot k0 + l
    if (n - k0 < 16) bits &= (1u << (2 * (n - k0))) - 1u;
    for (; bits; bits &= bits - 1) {
      const int k = k0 + std::countr_zero(bits) / 2;
      const int r = k / U_, u = k - r * U_, e = b0 + r;
      if (s.fire[k] >= 0) {
        if (rng_env != e) {
          if (rng_env >= 0) env_rng_[rng_env] = rng.state();
          rng.restore(env_rng_[e]);
          rng_env = e;
        }
        volley(e, u, s.fire[k], rng);
      }
      const int hh = s.heal[k];
      if (hh >= 0) heal_once(e, u, hh);
    }
  }
  if (rng_env >= 0) env_rng_[rng_env] = rng.state();
}

// u's volley on t: every attack of the weapon (colossus: with its line splash), then the
// cooldown with its jitter drawn from rng.
void CombatSim::volley(int e, int u, int t, Rng& rng) {
  const size_t o = static_cast<size_t>(e) * U_;
  const UnitStats& st = *map_.slot_stats[u];
  const float dmg = st.damage + ((map_.slot_stats[t]->attrs & st.bonus_attr) ? st.bonus : 0.0f);
  const bool splash = st.kind == kColossus;
  float ux = 0, uy = 0;
  if (splash) {
    const float dx = unit_x_[o + t] - unit_x_[o + u], dy = unit_y_[o + t] - unit_y_[o + u];
    const float d = std::sqrt(std::fma(dy, dy, dx * dx));
    ux = d > 1e-6f ? dx / d : 1.0f;
    uy = d > 1e-6f ? dy / d : 0.0f;
  }
  for (int k = 0; k < st.attacks; ++k) {
    hit(e, t, dmg, u);
    if (!splash) continue;
    // Thermal Lances: every other ground unit of the target's side on the line through the
    // target, perpendicular to the shot, within kSplashHalfWidth of it.
    const int v0 = t < A_ ? 0 : A_, v1 = t < A_ ? A_ : U_;
    for (int v = v0; v < v1; ++v) {
      if (v == t || !unit_alive_[o + v] || map_.slot_stats[v]->layer == kLayerAir) continue;
      const float rx = unit_x_[o + v] - unit_x_[o + t], ry = unit_y_[o + v] - unit_y_[o + t];
      const float along = -uy * rx + ux * ry, across = ux * rx + uy * ry;
      if (std::fabs(along) <= kSplashHalfWidth && std::fabs(across) <= slot_radius_[v])
        hit(e, v, st.damage + ((map_.slot_stats[v]->attrs & st.bonus_attr) ? st.bonus : 0.0f), u);
    }
  }
  // SC2 weapon randomness: -1..+2 loops on every cooldown (PYSC2 docs)
  unit_cooldown_[o + u] = st.cooldown + static_cast<float>(static_cast<int>(rng.below(4)) - 1);
}

// The medivac u heals h by one loop's amount, limited by h's missing hp and u's energy.
void CombatSim::heal_once(int e, int u, int h) {
  const size_t o = static_cast<size_t>(e) * U_;
  const float amount = std::min({kHealPerLoop, slot_hp_max_[h] - unit_hp_[o + h], unit_energy_[o + u] * 3.0f});
  unit_hp_[o + h] += amount;
  unit_energy_[o + u] = std::max(0.0f, unit_energy_[o + u] - amount * kEnergyPerHp);
}

// Units of envs b0..b1-1 whose hp ran out, 8 (env, unit) slots at a time across the block.
void CombatSim::deaths(int b0, int b1) {
  const size_t o = static_cast<size_t>(b0) * U_;
  const int n = (b1 - b0) * U_;
  for (int u0 = 0; u0 < n; u0 += 8) {
    // living units whose hp is not above 0 (8 at a time; NaN counts as dead, as !(hp > 0))
    const __m256 gone = _mm256_cmp_ps(_mm256_loadu_ps(&unit_hp_[o + u0]), _mm256_setzero_ps(), _CMP_NGT_UQ);
    const __m256i m = _mm256_and_si256(_mm256_and_si256(lanes_below(n - u0), alive8(&unit_alive_[o + u0])), _mm256_castps_si256(gone));
    for (unsigned bits = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(m))); bits; bits &= bits - 1) {
      const size_t k = o + u0 + std::countr_zero(bits);
      unit_alive_[k] = 0;
      unit_hp_[k] = 0;
      unit_shield_[k] = 0;
      unit_order_[k] = kOrderIdle;
      unit_target_[k] = -1;
      unit_hit_by_[k] = -1;
    }
  }
}

// Soft bodies: every overlapping pair of one layer (ground, colossi, air) is pushed apart by half
// the overlap each, from the positions at the start of the pass (order independent).
// separation with 8 envs of the block per lane vector (the AVX2 path, every map): every
// same-layer pair (i < j, row-major as in the reference) is one vector over the envs, so each
// unit adds its pushes in ascending partner order (pairs (v, u) for v < u, then (u, j)) with the
// reference's IEEE operations; a pair vector with no overlapping lane is skipped. d2 < R^2
// implies the reference's box test (|dx| < R and |dy| < R: squares and their fused sum round
// monotonically), so it is not repeated. A dead unit's x enters as NaN, so every d2 with it is
// NaN and fails d2 < R^2 (no alive mask per pair). The pushes go to mv_x / mv_y.
void CombatSim::separation_envs(Scratch& s, int b0, int b1) {
  const int n = b1 - b0;
  const int C = (U_ + 7) / 8;  // 8-unit chunks of a row
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f), half = _mm256_set1_ps(0.5f);
  const __m256 tiny = _mm256_set1_ps(1e-6f), nan = _mm256_set1_ps(std::numeric_limits<float>::quiet_NaN());
  const __m256i zi = _mm256_setzero_si256();
  __m256 x[kSepEnvsUnits], y[kSepEnvsUnits], px[kSepEnvsUnits], py[kSepEnvsUnits];  // (C * 8) unit u of the 8 envs
  for (int g = 0; g < n; g += 8) {
    const int envs = std::min(8, n - g);
    const size_t o = static_cast<size_t>(b0 + g) * U_;
    // unit u of envs b0 + g .. + 7 by 8 x 8 register transposes of the env rows' 8-unit chunks
    // (lanes past a row read the next row's units, never paired; envs past the block are all NaN)
    for (int c = 0; c < C; ++c) {
      __m256* xc = x + 8 * c;
      __m256* yc = y + 8 * c;
      for (int l = 0; l < 8; ++l) {
        const size_t k = o + static_cast<size_t>(l < envs ? l : 0) * U_ + 8 * c;
        const __m256i live = l < envs ? alive8(&unit_alive_[k]) : zi;
        xc[l] = _mm256_blendv_ps(nan, _mm256_loadu_ps(&unit_x_[k]), _mm256_castsi256_ps(live));
        yc[l] = _mm256_loadu_ps(&unit_y_[k]);
        px[8 * c + l] = zero;
        py[8 * c + l] = zero;
      }
      transpose8(xc);
      transpose8(yc);
    }
    // per env, the box of the living units A..U-1 (+inf / -inf where none lives)
    const __m256 inf = _mm256_set1_ps(std::numeric_limits<float>::infinity());
    __m256 bx0 = inf, by0 = inf, bx1 = _mm256_sub_ps(zero, inf), by1 = bx1;
    for (int u = sep_cross_ ? A_ : U_; u < U_; ++u) {
      const __m256 live = _mm256_cmp_ps(x[u], x[u], _CMP_ORD_Q);
      bx0 = _mm256_blendv_ps(bx0, _mm256_min_ps(bx0, x[u]), live);
      bx1 = _mm256_blendv_ps(bx1, _mm256_max_ps(bx1, x[u]), live);
      by0 = _mm256_blendv_ps(by0, _mm256_min_ps(by0, y[u]), live);
      by1 = _mm256_blendv_ps(by1, _mm256_max_ps(by1, y[u]), live);
    }
    __m256 touched = zero;
    auto pair_push = [&](const SepPair& p) {
      const __m256 dx = _mm256_sub_ps(x[p.j], x[p.i]), dy = _mm256_sub_ps(y[p.j], y[p.i]);
      const __m256 d2 = _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx));
      const __m256 m = _mm256_cmp_ps(d2, _mm256_set1_ps(p.R2), _CMP_LT_OQ);
      if (_mm256_testz_ps(m, m)) return;
      touched = _mm256_or_ps(touched, m);
      const __m256 d = _mm256_sqrt_ps(d2);
      const __m256 far = _mm256_cmp_ps(d, tiny, _CMP_GT_OQ);
      const __m256 nx = _mm256_blendv_ps(one, _mm256_div_ps(dx, d), far);
      const __m256 ny = _mm256_and_ps(_mm256_div_ps(dy, d), far);
      const __m256 push = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(p.R), d), half);
      // i gets -n * push, j gets +n * push
      px[p.i] = _mm256_blendv_ps(px[p.i], _mm256_fnmadd_ps(nx, push, px[p.i]), m);
      py[p.i] = _mm256_blendv_ps(py[p.i], _mm256_fnmadd_ps(ny, push, py[p.i]), m);
      px[p.j] = _mm256_blendv_ps(px[p.j], _mm256_fmadd_ps(nx, push, px[p.j]), m);
      py[p.j] = _mm256_blendv_ps(py[p.j], _mm256_fmadd_ps(ny, push, py[p.j]), m);
    };
    if (!sep_cross_)  // no cross tails (< 4 enemies): the pairs in one loop
      for (const SepPair& p : sep_pairs_) pair_push(p);
    else
      for (const SepRun& run : sep_runs_) {
        // an ally's cross tail (j >= A) only where, in some env, the ally is within Rc of the
        // box in both axes. Exact: elsewhere one axis, say x, has fl(bx0 - xi) >= Rc (or xi -
        // bx1), so every living partner j has |fl(xj - xi)| >= Rc by monotone rounding, fl(dx
        // dx) >= fl(Rc Rc) >= R2 and d2 = fma(dy, dy, dx dx) >= R2: the pair fails d2 < R2
        // anyway (a dead i or j: NaN)
        int q1 = run.q1;
        if (run.qc < q1) {
          const __m256 rc = _mm256_set1_ps(run.Rc), xi = x[run.i], yi = y[run.i];
          const __m256 near = _mm256_and_ps(
              _mm256_and_ps(_mm256_cmp_ps(_mm256_sub_ps(bx0, xi), rc, _CMP_LT_OQ), _mm256_cmp_ps(_mm256_sub_ps(xi, bx1), rc, _CMP_LT_OQ)),
              _mm256_and_ps(_mm256_cmp_ps(_mm256_sub_ps(by0, yi), rc, _CMP_LT_OQ), _mm256_cmp_ps(_mm256_sub_ps(yi, by1), rc, _CMP_LT_OQ)));
          if (_mm256_testz_ps(near, near)) q1 = run.qc;
        }
        for (int q = run.q0; q < q1; ++q) pair_push(sep_pairs_[q]);
      }
    float* mx = &s.mv_x[static_cast<size_t>(g) * U_];
    float* my = &s.mv_y[static_cast<size_t>(g) * U_];
    if (_mm256_testz_ps(touched, touched)) {
      // no pushes: the pass's (env, unit) slots are zero (8-slot vectors; the last may run into
      // the next pass's rows, written after, or the + 16 padding)
      for (int k = 0; k < envs * U_; k += 8) {
        _mm256_storeu_ps(mx + k, zero);
        _mm256_storeu_ps(my + k, zero);
      }
      continue;
    }
    // back to the (kBlock, U) displacement rows by the inverse transposes; a row's last chunk
    // spills into the next row's first chunk, so chunks go last to first and rows ascending
    for (int c = C - 1; c >= 0; --c) {
      transpose8(px + 8 * c);
      transpose8(py + 8 * c);
      for (int l = 0; l < envs; ++l) {
        _mm256_storeu_ps(mx + l * U_ + 8 * c, px[8 * c + l]);
        _mm256_storeu_ps(my + l * U_ + 8 * c, py[8 * c + l]);
      }
    }
  }
}

// Applies mv_x/mv_y of every living unit of the block; ground moves that would cross a wall of
// their scene are retried as x only, then y only, else dropped (rays batched over the block).
void CombatSim::displace_block(Scratch& s, int b0, int b1) {
  s.n_pending[0] = s.n_pending[1] = 0;
  s.block_e0 = b0;
  const __m256 zero = _mm256_setzero_ps(), top = _mm256_set1_ps(kMapMax);
  const __m256i cell_max = _mm256_set1_epi32(kMapSize - 1);
  const size_t o = static_cast<size_t>(b0) * U_;
  const int n = (b1 - b0) * U_;
  const float* mx = s.mv_x.data();  // (kBlock, U) contiguous like the block's units
  const float* my = s.mv_y.data();
  if (displace16_) {  // AVX-512: the vector pass 16 slots at a time, then the rays in slot order
    uint16_t* rays = s.ray_bits.data();
    displace_avx512(n, mx, my, &unit_alive_[o], slot_ground_.data(), slot_scene_off_.data(), clear_tab_.data(), clear_rows_.data(), kMapMax,
                    &unit_x_[o], &unit_y_[o], rays);
    for (int g = 0; g < (n + 15) / 16; ++g)
      for (unsigned bits = rays[g]; bits; bits &= bits - 1) {
        const int k = 16 * g + std::countr_zero(bits);
        const int r = k / U_, u = k - r * U_;
        const int scene = slot_scene_off_[k] ? 1 : 0;
        s.pending[scene][s.n_pending[scene]++] = PendingRay{static_cast<int16_t>(r), static_cast<int16_t>(u), 0, mx[k], my[k]};
      }
    for (int scene = 0; scene < 2; ++scene)
      while (s.n_pending[scene] > 0) flush_rays(s, static_cast<SceneKind>(scene));
    return;
  }
  // 8 (env, unit) slots of the block at a time: living movers; ground moves longer than their
  // cell's clearance need a ray (queued in (env, unit) order)
  for (int u0 = 0; u0 < n; u0 += 8) {
    const __m256 dx = _mm256_loadu_ps(mx + u0), dy = _mm256_loadu_ps(my + u0);
    const __m256 still = _mm256_and_ps(_mm256_cmp_ps(dx, zero, _CMP_EQ_OQ), _mm256_cmp_ps(dy, zero, _CMP_EQ_OQ));
    const __m256i move = _mm256_andnot_si256(_mm256_castps_si256(still),
                                             _mm256_and_si256(lanes_below(n - u0), alive8(&unit_alive_[o + u0])));
    if (_mm256_testz_si256(move, move)) continue;
    float* px = &unit_x_[o + u0];
    float* py = &unit_y_[o + u0];
    const __m256 x = _mm256_loadu_ps(px), y = _mm256_loadu_ps(py);
    const __m256i ground = _mm256_and_si256(move, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&slot_ground_[u0])));
    const __m256i ci = _mm256_min_epi32(_mm256_max_epi32(_mm256_cvttps_epi32(x), _mm256_setzero_si256()), cell_max);
    const __m256i cj = _mm256_min_epi32(_mm256_max_epi32(_mm256_cvttps_epi32(y), _mm256_setzero_si256()), cell_max);
    const __m256i idx = _mm256_add_epi32(_mm256_add_epi32(_mm256_slli_epi32(cj, 5), ci),
                                         _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&slot_scene_off_[u0])));
    const __m256 clear = _mm256_mask_i32gather_ps(zero, clear_tab_.data(), idx, _mm256_castsi256_ps(ground), 4);
    const __m256 len2 = _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx));
    const __m256i ray = _mm256_andnot_si256(_mm256_castps_si256(_mm256_cmp_ps(len2, _mm256_mul_ps(clear, clear), _CMP_LT_OQ)), ground);
    const __m256i free = _mm256_andnot_si256(ray, move);
    const bool whole = n - u0 >= 8;  // the block's own slots only (the next block may be another worker's)
    store_lanes(px, x, clamp_map8(_mm256_add_ps(x, dx), zero, top), free, whole);
    store_lanes(py, y, clamp_map8(_mm256_add_ps(y, dy), zero, top), free, whole);
    for (unsigned bits = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(ray))); bits; bits &= bits - 1) {
      const int k = u0 + std::countr_zero(bits);
      const int r = k / U_, u = k - r * U_;
      const int scene = slot_scene_off_[k] ? 1 : 0;
      s.pending[scene][s.n_pending[scene]++] = PendingRay{static_cast<int16_t>(r), static_cast<int16_t>(u), 0, mx[k], my[k]};
    }
  }
  for (int scene = 0; scene < 2; ++scene)
    while (s.n_pending[scene] > 0) flush_rays(s, static_cast<SceneKind>(scene));
}

void CombatSim::flush_rays(Scratch& s, SceneKind scene) {
  // rays of this round, in packets of 16; the retries go to the next round
  int n_next = 0;
  const int n = s.n_pending[scene];
  PendingRay* pend = s.pending[scene].data();
  PendingRay* next = s.next[scene].data();
  RayPacket& p = s.packet;
  for (int b = 0; b < n; b += 16) {
    p.n = std::min(16, n - b);
    for (int k = 0; k < p.n; ++k) {
      const PendingRay& q = pend[b + k];
      const size_t o = static_cast<size_t>(s.block_e0 + q.r) * U_;
      p.x0[k] = unit_x_[o + q.u];
      p.y0[k] = unit_y_[o + q.u];
      p.z[k] = 0.5f;
      p.dx[k] = q.stage == 2 ? 0.0f : q.dx;
      p.dy[k] = q.stage == 1 ? 0.0f : q.dy;
    }
    if (opt_.profile) {
      const auto t0 = std::chrono::steady_clock::now();
      terrain_->blocked16(scene, p);
      s.stats.embree_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } else {
      terrain_->blocked16(scene, p);
    }
    s.stats.rays += p.n;
    s.stats.ray_packets += 1;
    for (int k = 0; k < p.n; ++k) {
      const PendingRay& q = pend[b + k];
      const size_t o = static_cast<size_t>(s.block_e0 + q.r) * U_;
      if (!p.hit[k]) {
        unit_x_[o + q.u] = clamp_map(unit_x_[o + q.u] + p.dx[k]);
        unit_y_[o + q.u] = clamp_map(unit_y_[o + q.u] + p.dy[k]);
        continue;
      }
      PendingRay retry = q;
      retry.stage = static_cast<int8_t>(q.stage + 1);
      if (retry.stage == 1 && q.dx == 0) retry.stage = 2;
      if (retry.stage == 2 && q.dy == 0) retry.stage = 3;
      if (retry.stage <= 2) next[n_next++] = retry;
    }
  }
  std::swap(s.pending[scene], s.next[scene]);
  s.n_pending[scene] = n_next;
}

// Per loop, 8 (env, unit) slots of the block at a time (living units of envs b0..b1-1 only;
// store_lanes leaves the others): cooldown - 1, calm + 1, shield regen after the delay, zerg hp
// regen, medivac energy.
void CombatSim::regenerate(int b0, int b1) {
  const size_t o = static_cast<size_t>(b0) * U_;
  const int n = (b1 - b0) * U_;
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
  const __m256 shield_regen = _mm256_set1_ps(kShieldRegen), energy_regen = _mm256_set1_ps(kEnergyRegen);
  const __m256 energy_max = _mm256_set1_ps(kEnergyMax);
  const __m256i calm_cap = _mm256_set1_epi32(1 << 20), delay = _mm256_set1_epi32(kShieldDelayLoops - 1);
  for (int u0 = 0; u0 < n; u0 += 8) {
    const __m256i m = _mm256_and_si256(lanes_below(n - u0), alive8(&unit_alive_[o + u0]));
    if (_mm256_testz_si256(m, m)) continue;
    const bool whole = n - u0 >= 8;  // the block's own slots only (the next block may be another worker's)
    float* cd = &unit_cooldown_[o + u0];
    const __m256 c = _mm256_loadu_ps(cd);
    store_lanes(cd, c, _mm256_blendv_ps(c, _mm256_sub_ps(c, one), _mm256_cmp_ps(c, zero, _CMP_GT_OQ)), m, whole);
    int32_t* cl = &unit_calm_[o + u0];
    const __m256i calm0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(cl));
    const __m256i calm = _mm256_sub_epi32(calm0, _mm256_cmpgt_epi32(calm_cap, calm0));
    store_lanes(cl, calm0, calm, m, whole);
    const __m256 shmax = _mm256_loadu_ps(&slot_shield_max_[u0]);
    float* sh = &unit_shield_[o + u0];
    const __m256 sv = _mm256_loadu_ps(sh);
    const __m256 regen_sh = _mm256_and_ps(_mm256_and_ps(_mm256_cmp_ps(shmax, zero, _CMP_GT_OQ), _mm256_cmp_ps(sv, shmax, _CMP_LT_OQ)),
                                          _mm256_castsi256_ps(_mm256_cmpgt_epi32(calm, delay)));
    store_lanes(sh, sv, _mm256_blendv_ps(sv, _mm256_min_ps(_mm256_add_ps(sv, shield_regen), shmax), regen_sh), m, whole);
    const __m256 hpmax = _mm256_loadu_ps(&slot_hp_max_[u0]), hr = _mm256_loadu_ps(&slot_hp_regen_[u0]);
    float* hp = &unit_hp_[o + u0];
    const __m256 hv = _mm256_loadu_ps(hp);
    const __m256 regen_hp = _mm256_and_ps(_mm256_cmp_ps(hr, zero, _CMP_GT_OQ), _mm256_cmp_ps(hv, hpmax, _CMP_LT_OQ));
    store_lanes(hp, hv, _mm256_blendv_ps(hv, _mm256_min_ps(_mm256_add_ps(hv, hr), hpmax), regen_hp), m, whole);
    const __m256i heal = _mm256_and_si256(m, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&slot_healer_[u0])));
    if (_mm256_testz_si256(heal, heal)) continue;
    float* en = &unit_energy_[o + u0];
    const __m256 ev = _mm256_loadu_ps(en);
    store_lanes(en, ev, _mm256_min_ps(_mm256_add_ps(ev, energy_regen), energy_max), heal, whole);
  }
}

// ---- reward, termination (spec §5) -------------------------------------------------------------

void CombatSim::finish_step(Scratch&, int e, const float* prev_hs, const uint8_t* prev_alive, const StepOut& out) {
  const size_t o = static_cast<size_t>(e) * U_;
  float delta_enemy = 0, delta_deaths = 0;
  int enemies_alive = 0, allies_alive = 0, dead_allies = 0, dead_enemies = 0, last_enemy = -1;
  for (int k = 0; k < N_; ++k) {
    const int u = A_ + k;
    if (unit_alive_[o + u]) {
      enemies_alive++;
      last_enemy = u;
    } else {
      dead_enemies++;
    }
    if (!prev_alive[k]) continue;
    if (!unit_alive_[o + u]) {
      delta_enemy += prev_hs[k];
      delta_deaths += 10.0f;
    } else {
      delta_enemy += prev_hs[k] - (unit_hp_[o + u] + unit_shield_[o + u]);
    }
  }
  for (int i = 0; i < A_; ++i) {
    if (!unit_alive_[o + i]) {
      dead_allies++;
      continue;
    }
    if (!(map_.mmm && map_.slot_kind[i] == kMedivac)) allies_alive++;  // MMM: medivacs do not count
  }
  if (map_.mmm && enemies_alive == 1 && map_.slot_kind[last_enemy] == kMedivac) enemies_alive = 0;
  float reward = std::fabs(delta_enemy + delta_deaths);
  env_steps_[e]++;
  bool terminated = false, won = false, timeout = false;
  if (allies_alive == 0 || enemies_alive == 0) {
    terminated = true;
    won = allies_alive > 0 && enemies_alive == 0;
    if (won) reward += 200.0f;
  } else if (env_steps_[e] >= map_.def->episode_limit) {
    timeout = true;
  }
  reward = reward / (map_.max_reward / 20.0f);
  env_return_[e] += reward;
  out.reward[e] = reward;
  out.terminated[e] = terminated;
  out.truncated[e] = timeout;
  EpisodeInfo& info = out.info[e];
  info = EpisodeInfo{};
  if (!terminated && !timeout) return;
  info.finished = 1;
  info.won = won;
  info.timeout = timeout;
  info.episode_return = env_return_[e];
  info.episode_length = env_steps_[e];
  info.dead_allies = dead_allies;
  info.dead_enemies = dead_enemies;
  info.invalid_actions = env_invalid_[e];
  if (auto_reset_) reset_env(e);
}

// ---- outputs (spec §4) -------------------------------------------------------------------------

// The observations in exactly one form (dense obs, or the nonzeros form obs_rows).
void CombatSim::check_out(const StepOut& out) const {
  const bool rows = out.obs_rows.row_ptr != nullptr;
  if (rows == (out.obs != nullptr))
    throw Error(cat("smac:", map_.def->name, ": StepOut needs the observations in exactly one form, obs (dense) or obs_rows (nonzeros); ",
                    rows ? "both are" : "neither is", " set"));
  if (rows && !(out.obs_rows.col && out.obs_rows.val))
    throw Error(cat("smac:", map_.def->name, ": StepOut::obs_rows needs row_ptr, col and val"));
}

// The outputs of env e: the observations (dense or as their nonzeros), avail, active, state and
// the graph bits; every row is composed in the worker's cache and then moved out whole.
void CombatSim::write_outputs(Scratch& s, int e, const StepOut& out) {
  const size_t o = static_cast<size_t>(e) * U_;
  unit_fractions(s, e);
  agent_geometry(s, e);
  write_avail(s, e);
  for (int i = 0; i < A_; ++i) out.active[static_cast<size_t>(e) * A_ + i] = unit_alive_[o + i];
  if (out.obs) write_obs_dense(s, e, out.obs + static_cast<size_t>(e) * A_ * obs_dim());
  else write_obs_rows(s, e, out.obs_rows);
  if (out.avail)
    std::memcpy(out.avail + static_cast<size_t>(e) * A_ * K_, &agent_avail_[static_cast<size_t>(e) * A_ * K_],
                static_cast<size_t>(A_) * K_);
  if (out.state) {
    write_state(e, s.state_row.data());
    move_out(out.state + static_cast<size_t>(e) * map_.state_dim, s.state_row.data(), map_.state_dim, true);
  }
  if (out.graph.row_ptr) env_nnz_[e] = write_graph_bits(s, e);
}

// Env e's A dense rows (A, O) at dst. An observation row's writes cover every entry except the
// one-hots (type, last action, agent id), whose entries vary between agents: those are listed as
// written and zeroed after the copy, so the row is never cleared whole. A dead agent's
// observation is copied from zero_row (in MAT's layout with its agent id set for the copy).
void CombatSim::write_obs_dense(Scratch& s, int e, float* dst) {
  const size_t o = static_cast<size_t>(e) * U_;
  const int O = obs_dim();
  float* row = s.obs_row.data();  // (O) zero but for the entries every row write sets
  for (int i = 0; i < A_; ++i, dst += O) {
    if (!unit_alive_[o + i]) {
      // SMAC: all zero; MAT: all zero but the agent id, which MAT's get_obs_agent appends outside
      // its alive block (PKU-MARL/Multi-Agent-Transformer mat/envs/starcraft2/StarCraft2_Env.py)
      float* id = opt_.obs == kObsSmac ? nullptr : s.zero_row.data() + O - A_ + i;
      if (id) *id = 1;
      move_out(dst, s.zero_row.data(), O, false);
      if (id) *id = 0;
      continue;
    }
    if (opt_.obs == kObsSmac) write_obs_smac(s, e, i, row);
    else write_obs_mat(s, e, i, row);
    move_out(dst, row, O, false);
    for (int k = 0; k < s.n_hot; ++k) row[s.hot[k]] = 0;
    s.n_hot = 0;
  }
}

// rows_writer auto: the pairs from runs of units where a row has >= 16 other units (a run's
// transpose mostly full) and >= 8 floats per unit (wide blocks: type bits, shields or MAT's
// last-action one-hots, which the compress pays for). Measured units / compress, 3 rounds each
// alternated at 1 thread (00:59-01:10 UTC): MAT MMM2 (21 units, 370 floats) 1.06, MMM 1.07,
// 1c3s5z (17, 310) 1.08, 3s5z_vs_3s6z 1.07, SMAC MMM2 (21, 176) 1.04, SMAC 1c3s5z 1.04; SMAC
// 10m_vs_11m (20, 105) 0.99, SMAC 27m_vs_30m (56, 285) 1.02, MAT 6h_vs_8z (13) 0.99, 5m_vs_6m
// (10) 0.98, 3m (5) 0.92.
bool CombatSim::units_beat_compress() const {
  const int units = A_ - 1 + N_;
  return units >= 16 && obs_dim() >= 8 * units;
}

// Env e's A rows as their nonzeros (StepOut::obs_rows): composed in the worker's scratch - from
// the unit data straight as (column, value) pairs where rows_units_ allows, else the dense row
// composed as write_obs_dense does and compressed - then moved out as the env's block. Exactly
// compress_rows' entries of the dense rows (kernels/sparse_rows.h): +-0 dropped, NaN kept.
void CombatSim::write_obs_rows(Scratch& s, int e, const ObsRowsOut& rows) {
  const size_t o = static_cast<size_t>(e) * U_;
  const int O = obs_dim();
  float* row = s.obs_row.data();  // (O) zero but for the entries every row write sets
  int32_t* col = s.rows_col.data();
  float* val = s.rows_val.data();
  int nz = 0;
  for (int i = 0; i < A_; ++i) {
    s.rows_ptr[i] = nz;
    int n = 0;
    if (!unit_alive_[o + i]) {
      // SMAC: no entry; MAT: the agent id alone (write_obs_dense)
      if (opt_.obs == kObsMat) col[nz] = O - A_ + i, val[nz] = 1, n = 1;
    } else if (rows_units_) {
      n = opt_.obs == kObsSmac ? compose_smac_units(s, e, i, col + nz, val + nz) : compose_mat_units(s, e, i, col + nz, val + nz);
    } else {
      if (opt_.obs == kObsSmac) write_obs_smac(s, e, i, row);
      else write_obs_mat(s, e, i, row);
      int32_t rp[2];  // the row's offsets
      n = static_cast<int>(compress_rows(rp, col + nz, val + nz, row, 1, O));  // kCompressRowsSlack <= the scratch's 32
      for (int k = 0; k < s.n_hot; ++k) row[s.hot[k]] = 0;
      s.n_hot = 0;
    }
    // more would overrun the env's block into the next env's
    MATGAT_CHECK(n <= row_nnz_, "smac:", map_.def->name, ": env ", e, " agent ", i, "'s observation has ", n,
                 " nonzeros, more than obs_row_nnz ", row_nnz_);
    nz += n;
  }
  s.rows_ptr[A_] = nz;
  move_out_rows(s, e, nz, rows);
}

// Env e's composed nonzeros (nz entries, row offsets rows_ptr) to its block of the rows form: the
// entries as whole 64-byte lines of the block (the last line's unused entries zero), by
// streaming stores where rows_stream_ says so; the A + 1 offsets by plain stores.
void CombatSim::move_out_rows(Scratch& s, int e, int nz, const ObsRowsOut& rows) const {
  const int whole = (nz + 15) / 16 * 16;  // <= env_cap_, a multiple of 16
  for (int k = nz; k < whole; ++k) s.rows_col[k] = 0, s.rows_val[k] = 0;
  const size_t at = static_cast<size_t>(e) * env_cap_;
  move_out_words(rows.val + at, s.rows_val.data(), whole);
  move_out_words(rows.col + at, s.rows_col.data(), whole);
  std::memcpy(rows.row_ptr + static_cast<size_t>(e) * (A_ + 1), s.rows_ptr.data(), sizeof(int32_t) * (A_ + 1));
}

// n floats of the composed row to dst, and with `clear` the row zeroed behind for the next
// output (the state row: its writes skip dead units); streaming stores when the outputs exceed
// the caches: 64-byte ones on AVX-512 (stream_row_avx512; on Zen 5 the 32-byte ones wrote
// 27m_vs_30m's obs ~12 % slower), else 32-byte.
void CombatSim::move_out(float* dst, float* row, int n, bool clear) const {
  const __m256 zero = _mm256_setzero_ps();
  int k = 0;
  if (stream_outputs_ && wide_stream_) return stream_row_avx512(dst, row, n, clear);
  if (stream_outputs_) {
    for (; k < n && (reinterpret_cast<uintptr_t>(dst + k) & 31u) != 0; ++k) dst[k] = row[k], row[k] = clear ? 0 : row[k];
    for (; k + 8 <= n; k += 8) {
      _mm256_stream_ps(dst + k, _mm256_loadu_ps(row + k));
      if (clear) _mm256_storeu_ps(row + k, zero);
    }
  } else {
    for (; k + 8 <= n; k += 8) {
      _mm256_storeu_ps(dst + k, _mm256_loadu_ps(row + k));
      if (clear) _mm256_storeu_ps(row + k, zero);
    }
  }
  for (; k < n; ++k) dst[k] = row[k], row[k] = clear ? 0 : row[k];
}

// n 32-bit words from src to dst (the rows form's blocks): by streaming stores where rows_stream_
// says so (64-byte ones on AVX-512), the words of dst's partial lines by memcpy.
void CombatSim::move_out_words(void* dst, const void* src, int n) const {
  if (!rows_stream_) return static_cast<void>(std::memcpy(dst, src, sizeof(int32_t) * n));
  if (wide_stream_) return stream_words_avx512(dst, src, n);
  char* d = static_cast<char*>(dst);
  const char* p = static_cast<const char*>(src);
  const int head = std::min(n, static_cast<int>((32 - reinterpret_cast<uintptr_t>(d) % 32) % 32 / 4));
  std::memcpy(d, p, sizeof(int32_t) * head);
  int k = head;
  for (; k + 8 <= n; k += 8)
    _mm256_stream_si256(reinterpret_cast<__m256i*>(d + 4 * k), _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + 4 * k)));
  std::memcpy(d + 4 * k, p + 4 * k, sizeof(int32_t) * (n - k));
}

// hp / max and shield / max of every unit of env e (U), divided once for all observers.
void CombatSim::unit_fractions(Scratch& s, int e) {
  const size_t o = static_cast<size_t>(e) * U_;
  // 8 units at a time (the last vector's lanes past U divide padding: hp_max of slot k % U of
  // the block table, never zero; shield 0 / 0 lanes are selected away)
  const __m256 zero = _mm256_setzero_ps();
  for (int u = 0; u < U_; u += 8) {
    const __m256 hmax = _mm256_loadu_ps(&slot_hp_max_[u]), smax = _mm256_loadu_ps(&slot_shield_max_[u]);
    _mm256_storeu_ps(&s.hp_frac[u], _mm256_div_ps(_mm256_loadu_ps(&unit_hp_[o + u]), hmax));
    const __m256 has = _mm256_cmp_ps(smax, zero, _CMP_GT_OQ);
    _mm256_storeu_ps(&s.sh_frac[u], _mm256_and_ps(_mm256_div_ps(_mm256_loadu_ps(&unit_shield_[o + u]), smax), has));
  }
}

// Agent-unit geometry (A, U): distance, and distance, dx, dy divided by the sight range 9; the
// rows of living agents only (a dead agent's avail, observation and graph row read none).
void CombatSim::agent_geometry(Scratch& s, int e) {
  const size_t o = static_cast<size_t>(e) * U_;
  const float* x = &unit_x_[o];
  const float* y = &unit_y_[o];
  if (geometry16_)
    return agent_geometry_avx512(A_, U_, x, y, &unit_alive_[o], kSightRange, geometry_dist_only_, s.dist.data(), s.dist_n.data(), s.dx_n.data(),
                                 s.dy_n.data());
  const __m256 nine = _mm256_set1_ps(kSightRange);
  for (int i = 0; i < A_; ++i) {
    if (!unit_alive_[o + i]) continue;
    float* d = &s.dist[i * U_];
    float* dn = &s.dist_n[i * U_];
    float* dxn = &s.dx_n[i * U_];
    float* dyn = &s.dy_n[i * U_];
    const float xi = x[i], yi = y[i];
    const __m256 vx = _mm256_set1_ps(xi), vy = _mm256_set1_ps(yi);
    // whole vectors, the last U % 8 units too: that vector's lanes past U spill into row i + 1,
    // which is written next (the last row into the + 8 padding)
    for (int u = 0; u < U_; u += 8) {
      const __m256 dx = _mm256_sub_ps(_mm256_loadu_ps(x + u), vx), dy = _mm256_sub_ps(_mm256_loadu_ps(y + u), vy);
      const __m256 dd = _mm256_sqrt_ps(_mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx)));
      _mm256_storeu_ps(d + u, dd);
      _mm256_storeu_ps(dn + u, _mm256_div_ps(dd, nine));
      _mm256_storeu_ps(dxn + u, _mm256_div_ps(dx, nine));
      _mm256_storeu_ps(dyn + u, _mm256_div_ps(dy, nine));
    }
  }
}

void CombatSim::write_avail(Scratch& s, int e) {
  const size_t o = static_cast<size_t>(e) * U_;
  for (int i = 0; i < A_; ++i) {
    uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
    std::memset(av, 0, K_);
    if (!unit_alive_[o + i]) {
      av[0] = 1;
      continue;
    }
    const float x = unit_x_[o + i], y = unit_y_[o + i];
    av[1] = 1;
    av[2] = terrain_->pathable_at(x, y + 1);
    av[3] = terrain_->pathable_at(x, y - 1);
    av[4] = terrain_->pathable_at(x + 1, y);
    av[5] = terrain_->pathable_at(x - 1, y);
    const float* d = &s.dist[i * U_];
    if (map_.slot_stats[i]->healer) {
      for (int j = 0; j < A_; ++j)
        av[6 + j] = unit_alive_[o + j] && map_.slot_kind[j] != kMedivac && d[j] <= kShootRange;
    } else if (geometry16_) {  // AVX-512 and U > 8
      enemy_avail_avx512(N_, &unit_alive_[o + A_], d + A_, kShootRange, av + 6);
    } else {
      for (int k = 0; k < N_; ++k) av[6 + k] = unit_alive_[o + A_ + k] && d[A_ + k] <= kShootRange;
    }
  }
}

namespace {
// v where the mask is all ones, +0 where it is zero
float keep(float v, uint32_t m) { return std::bit_cast<float>(std::bit_cast<uint32_t>(v) & m); }

// The one-hot entries written into an observation row (offsets from row), for zeroing after it
// is copied out; every other entry of a row is written by every row write.
struct HotList {
  float* row;
  int32_t* at;
  int n;
  void set(float* p, float v) {
    *p = v;
    at[n++] = static_cast<int32_t>(p - row);
  }
};

// One unit's row: [lead, dist/9, dx/9, dy/9, hp/max, (shield/max), (type one-hot)], written
// whole (m = ~0u) or as zeros (m = 0: the unit is dead or out of sight) without a branch.
float* unit_row(HotList& hot, float* p, uint32_t m, float lead, float dn, float dxn, float dyn, float hp_frac,
                int shield_bits, float sh_frac, int utb, int type_id) {
  p[0] = keep(lead, m);
  p[1] = keep(dn, m);
  p[2] = keep(dxn, m);
  p[3] = keep(dyn, m);
  p[4] = keep(hp_frac, m);
  p += 5;
  if (shield_bits) *p++ = keep(sh_frac, m);
  if (utb) hot.set(p + type_id, keep(1.0f, m));
  return p + utb;
}
// all ones when unit u of the env is alive and strictly within sight (distance d)
uint32_t seen_mask(uint8_t alive, float d) { return (alive != 0) & (d < kSightRange) ? ~0u : 0u; }
}  // namespace

namespace {
// (column, value) pairs appended without a branch: every entry is stored, counted when not +-0
// (NaN != 0: kept, as compress_rows keeps it)
struct Pairs {
  int32_t* col;
  float* val;
  int n;
  void put(int k, float v) {
    col[n] = k;
    val[n] = v;
    n += v != 0.0f;
  }
};

}  // namespace

// A run of n units of env e from unit u0 (agent i's rows of them, geometry in s) as UnitRunIn.
UnitRunIn CombatSim::unit_run(Scratch& s, int e, int i, int u0, int n, int w, int col0, int sh_bits) const {
  const size_t o = static_cast<size_t>(e) * U_;
  UnitRunIn r;
  r.n = n;
  r.w = w;
  r.col0 = col0;
  r.alive = &unit_alive_[o + u0];
  r.dist = &s.dist[i * U_ + u0];
  r.dn = &s.dist_n[i * U_ + u0];
  r.dxn = &s.dx_n[i * U_ + u0];
  r.dyn = &s.dy_n[i * U_ + u0];
  r.hp = &s.hp_frac[u0];
  r.sh = sh_bits ? &s.sh_frac[u0] : nullptr;
  r.type = &map_.slot_type_id[u0];
  r.utb = map_.utb;
  r.sight = kSightRange;
  return r;
}

// Agent i's enemy rows from column c as pairs (write_enemy_rows' values, zeros dropped): the
// 16-wide enemy_pairs5_avx512 where enemy_rows16_, else the unit run's. Returns the count.
int CombatSim::enemy_units_pairs(Scratch& s, int e, int i, int c, int32_t* col, float* val) const {
  const size_t o = static_cast<size_t>(e) * U_;
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  if (enemy_rows16_)
    return enemy_pairs5_avx512(N_, av + 6, &unit_alive_[o + A_], &s.dist[i * U_ + A_], &unit_x_[o + A_], &unit_y_[o + A_],
                               unit_x_[o + i], unit_y_[o + i], kSightRange, s.hp_frac.data() + A_, c, col, val);
  UnitRunIn r = unit_run(s, e, i, A_, N_, 5 + map_.utb + map_.sh_e, c, map_.sh_e);
  r.lead = av + 6;
  return unit_run_pairs_avx512(r, col, val);
}

// Agent i's MAT row as pairs straight from the unit fields (rows_units_; the 16-wide ally and
// enemy writers where the map has them), columns ascending: write_obs_mat's values, zeros dropped,
// no dense row composed. Returns the count (col, val writable 16 past it).
int CombatSim::compose_mat_units(Scratch& s, int e, int i, int32_t* col, float* val) const {
  const size_t o = static_cast<size_t>(e) * U_;
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  const int32_t* last = &agent_last_action_[static_cast<size_t>(e) * A_];
  const float *hp = s.hp_frac.data(), *sh = s.sh_frac.data();
  const int aw = 5 + map_.utb + map_.sh_a + K_;
  Pairs q{col, val, 0};
  if (ally_rows16_) {
    q.n = ally_pairs5_avx512(A_, i, aw, &unit_alive_[o], &s.dist[i * U_], &unit_x_[o], &unit_y_[o], kSightRange, hp, last, col, val);
  } else {
    UnitRunIn r = unit_run(s, e, i, 0, A_, aw, 0, map_.sh_a);
    r.self = i;
    r.last = last;
    q.n = unit_run_pairs_avx512(r, col, val);
  }
  int c = (A_ - 1) * aw;  // the enemy rows' first column
  q.n += enemy_units_pairs(s, e, i, c, col + q.n, val + q.n);
  c += (5 + map_.utb + map_.sh_e) * N_;
  for (int m = 0; m < 4; ++m) q.put(c + m, av[2 + m]);
  c += 4;
  // own row: lead 1, three zeros, hp, (shield), (type), last action, agent id
  q.put(c, 1);
  q.put(c + 4, hp[i]);
  c += 5;
  if (map_.sh_a) q.put(c++, sh[i]);
  if (map_.utb) q.put(c + map_.slot_type_id[i], 1);
  c += map_.utb;
  if (last[i] >= 0) q.put(c + last[i], 1);
  q.put(c + K_ + i, 1);
  return q.n;
}

// Agent i's SMAC row as pairs straight from the unit fields, columns ascending: write_obs_smac's
// values, zeros dropped. Returns the count (col, val writable 16 past it).
int CombatSim::compose_smac_units(Scratch& s, int e, int i, int32_t* col, float* val) const {
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  const float *hp = s.hp_frac.data(), *sh = s.sh_frac.data();
  Pairs q{col, val, 0};
  for (int m = 0; m < 4; ++m) q.put(m, av[2 + m]);
  q.n += enemy_units_pairs(s, e, i, 4, col + q.n, val + q.n);
  int c = 4 + (5 + map_.utb + map_.sh_e) * N_;
  UnitRunIn r = unit_run(s, e, i, 0, A_, 5 + map_.utb + map_.sh_a, c, map_.sh_a);
  r.self = i;
  q.n += unit_run_pairs_avx512(r, col + q.n, val + q.n);
  c += (A_ - 1) * (5 + map_.utb + map_.sh_a);
  q.put(c, hp[i]);
  if (map_.sh_a) q.put(c + 1, sh[i]);
  if (map_.utb) q.put(c + 1 + map_.sh_a + map_.slot_type_id[i], 1);
  return q.n;
}

// Agent i's enemy rows (both layouts share them) from p, one-hots appended to ob's hot list of
// n_hot entries; returns the position after them. The 16-wide AVX-512 rows where the map allows.
float* CombatSim::write_enemy_rows(Scratch& s, int e, int i, float* ob, int& n_hot, float* p) const {
  const size_t o = static_cast<size_t>(e) * U_;
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  const float *d = &s.dist[i * U_], *dn = &s.dist_n[i * U_], *dxn = &s.dx_n[i * U_], *dyn = &s.dy_n[i * U_];
  const float *hp = s.hp_frac.data(), *sh = s.sh_frac.data();
  if (enemy_rows16_) {
    enemy_rows5_avx512(N_, av + 6, &unit_alive_[o + A_], d + A_, &unit_x_[o + A_], &unit_y_[o + A_], unit_x_[o + i], unit_y_[o + i],
                       kSightRange, hp + A_, p);
    return p + 5 * N_;
  }
  HotList hot{ob, s.hot.data(), n_hot};
  const int ew = 5 + map_.utb + map_.sh_e;
  for (int k = 0; k < N_; ++k, p += ew) {
    const int u = A_ + k;
    unit_row(hot, p, seen_mask(unit_alive_[o + u], d[u]), av[6 + k], dn[u], dxn[u], dyn[u], hp[u], map_.sh_e, sh[u],
             map_.utb, map_.slot_type_id[u]);
  }
  n_hot = hot.n;
  return p;
}

void CombatSim::write_obs_smac(Scratch& s, int e, int i, float* ob) const {
  const size_t o = static_cast<size_t>(e) * U_;
  HotList hot{ob, s.hot.data(), 0};
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  const float *d = &s.dist[i * U_], *dn = &s.dist_n[i * U_], *dxn = &s.dx_n[i * U_], *dyn = &s.dy_n[i * U_];
  const float *hp = s.hp_frac.data(), *sh = s.sh_frac.data();
  const int aw = 5 + map_.utb + map_.sh_a;
  for (int m = 0; m < 4; ++m) ob[m] = av[2 + m];
  float* p = ob + 4;
  p = write_enemy_rows(s, e, i, ob, hot.n, p);
  for (int j = 0; j < A_; ++j) {
    if (j == i) continue;
    unit_row(hot, p, seen_mask(unit_alive_[o + j], d[j]), 1, dn[j], dxn[j], dyn[j], hp[j], map_.sh_a, sh[j], map_.utb,
             map_.slot_type_id[j]);
    p += aw;
  }
  p[0] = hp[i];
  if (map_.sh_a) p[1] = sh[i];
  if (map_.utb) hot.set(p + 1 + map_.sh_a + map_.slot_type_id[i], 1);
  s.n_hot = hot.n;
}

void CombatSim::write_obs_mat(Scratch& s, int e, int i, float* ob) const {
  const size_t o = static_cast<size_t>(e) * U_;
  HotList hot{ob, s.hot.data(), 0};
  const uint8_t* av = &agent_avail_[(static_cast<size_t>(e) * A_ + i) * K_];
  const int32_t* last = &agent_last_action_[static_cast<size_t>(e) * A_];
  const float *d = &s.dist[i * U_], *dn = &s.dist_n[i * U_], *dxn = &s.dx_n[i * U_], *dyn = &s.dy_n[i * U_];
  const float *hp = s.hp_frac.data(), *sh = s.sh_frac.data();
  const int aw = 5 + map_.utb + map_.sh_a + K_;
  float* p = ob;
  if (ally_rows16_) {
    // the 5-wide fields 16 allies at a time, then the last actions' one-hots in ally order
    hot.n += ally_rows5_avx512(A_, i, aw, &unit_alive_[o], d, &unit_x_[o], &unit_y_[o], kSightRange, hp, last, ob, 0, hot.at + hot.n);
    p += static_cast<size_t>(A_ - 1) * aw;
  } else {
    for (int j = 0; j < A_; ++j) {
      if (j == i) continue;
      const uint32_t m = seen_mask(unit_alive_[o + j], d[j]);
      float* q = unit_row(hot, p, m, 1, dn[j], dxn[j], dyn[j], hp[j], map_.sh_a, sh[j], map_.utb, map_.slot_type_id[j]);
      if (last[j] >= 0) hot.set(q + last[j], keep(1.0f, m));
      p += aw;
    }
  }
  p = write_enemy_rows(s, e, i, ob, hot.n, p);
  for (int m = 0; m < 4; ++m) p[m] = av[2 + m];
  p += 4;
  float* q = unit_row(hot, p, ~0u, 1, 0, 0, 0, hp[i], map_.sh_a, sh[i], map_.utb, map_.slot_type_id[i]);
  if (last[i] >= 0) hot.set(q + last[i], 1);
  hot.set(q + K_ + i, 1);  // agent id one-hot
  s.n_hot = hot.n;
}

// write_state's unit rows one unit at a time (dead units' entries stay zero).
void CombatSim::write_state_units(int e, float* st) const {
  const size_t o = static_cast<size_t>(e) * U_;
  const int aw = 4 + map_.sh_a + map_.utb, ew = 3 + map_.sh_e + map_.utb;
  float* p = st;
  for (int i = 0; i < A_; ++i, p += aw) {
    if (!unit_alive_[o + i]) continue;
    const UnitStats& s = *map_.slot_stats[i];
    p[0] = unit_hp_[o + i] / s.hp_max;
    p[1] = s.healer ? unit_energy_[o + i] / s.max_cooldown_norm : std::max(0.0f, unit_cooldown_[o + i]) / s.max_cooldown_norm;
    p[2] = (unit_x_[o + i] - 16.0f) / 32.0f;
    p[3] = (unit_y_[o + i] - 16.0f) / 32.0f;
    if (map_.sh_a) p[4] = unit_shield_[o + i] / s.shield_max;
    if (map_.utb) p[aw - map_.utb + map_.slot_type_id[i]] = 1;
  }
  for (int k = 0; k < N_; ++k, p += ew) {
    const int u = A_ + k;
    if (!unit_alive_[o + u]) continue;
    const UnitStats& s = *map_.slot_stats[u];
    p[0] = unit_hp_[o + u] / s.hp_max;
    p[1] = (unit_x_[o + u] - 16.0f) / 32.0f;
    p[2] = (unit_y_[o + u] - 16.0f) / 32.0f;
    if (map_.sh_e) p[3] = unit_shield_[o + u] / s.shield_max;
    if (map_.utb) p[ew - map_.utb + map_.slot_type_id[u]] = 1;
  }
}

void CombatSim::write_state(int e, float* st) const {
  const size_t o = static_cast<size_t>(e) * U_;
  const int aw = 4 + map_.sh_a + map_.utb, ew = 3 + map_.sh_e + map_.utb;  // st is all zero here
  // the unit rows: 16 units at a time where the map allows (the same divisions), else one by one
  if (state16_)
    state_rows43_avx512(A_, N_, &unit_alive_[o], &unit_hp_[o], &unit_cooldown_[o], &unit_x_[o], &unit_y_[o], slot_hp_max_.data(),
                        slot_cd_norm_.data(), st);
  else
    write_state_units(e, st);
  float* p = st + static_cast<size_t>(A_) * aw + static_cast<size_t>(N_) * ew;
  const int32_t* last = &agent_last_action_[static_cast<size_t>(e) * A_];
  for (int i = 0; i < A_; ++i, p += K_)
    if (last[i] >= 0) p[last[i]] = 1;
}

// ---- agent graph (spec §10.1, DESIGN.md "Graph") ----------------------------------------------

// Env e's graph rows as neighbour bits (E, A); returns the env's edge count.
int32_t CombatSim::write_graph_bits(Scratch& s, int e) {
  const size_t o = static_cast<size_t>(e) * U_;
  uint32_t* bits = &agent_graph_bits_[static_cast<size_t>(e) * A_];
  const uint32_t all = A_ == 32 ? 0xFFFFFFFFu : ((1u << A_) - 1u);
  for (int i = 0; i < A_; ++i) {
    if (opt_.graph == kGraphFull) {
      bits[i] = all;
      continue;
    }
    uint32_t b = 1u << i;
    // 8 allies j at a time: alive and strictly within sight (j = i sets the self-loop bit again)
    if (unit_alive_[o + i])
      for (int j0 = 0; j0 < A_; j0 += 8) {
        const __m256i near = _mm256_castps_si256(_mm256_cmp_ps(_mm256_loadu_ps(&s.dist[i * U_ + j0]), _mm256_set1_ps(kSightRange), _CMP_LT_OQ));
        const __m256i m = _mm256_and_si256(_mm256_and_si256(lanes_below(A_ - j0), alive8(&unit_alive_[o + j0])), near);
        b |= static_cast<uint32_t>(_mm256_movemask_ps(_mm256_castsi256_ps(m))) << j0;
      }
    bits[i] = b;
  }
  auto edges = [&] {
    int32_t n = 0;
    for (int i = 0; i < A_; ++i) n += std::popcount(bits[i]);
    return n;
  };
  if (opt_.graph != kGraphLos) return edges();
  // los: drop the edges whose terrain line of sight is blocked (rays at the observer's height)
  RayPacket& p = s.packet;
  int16_t pi[16], pj[16];
  p.n = 0;
  auto flush = [&]() {
    if (p.n == 0) return;
    if (opt_.profile) {
      const auto t0 = std::chrono::steady_clock::now();
      terrain_->blocked16(kSceneSight, p);
      s.stats.embree_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } else {
      terrain_->blocked16(kSceneSight, p);
    }
    s.stats.rays += p.n;
    s.stats.ray_packets += 1;
    for (int k = 0; k < p.n; ++k)
      if (p.hit[k]) bits[pi[k]] &= ~(1u << pj[k]);
    p.n = 0;
  };
  for (int i = 0; i < A_; ++i) {
    if (!unit_alive_[o + i] || map_.slot_stats[i]->layer == kLayerAir) continue;
    const int li = terrain_->level(Terrain::cell(unit_x_[o + i], unit_y_[o + i]));
    if (li >= terrain_->max_level()) continue;  // nothing on this map rises above the observer
    for (int j = 0; j < A_; ++j) {
      if (j == i || !(bits[i] >> j & 1u)) continue;
      p.x0[p.n] = unit_x_[o + i];
      p.y0[p.n] = unit_y_[o + i];
      p.z[p.n] = static_cast<float>(li) + 0.5f;
      p.dx[p.n] = unit_x_[o + j] - unit_x_[o + i];
      p.dy[p.n] = unit_y_[o + j] - unit_y_[o + i];
      pi[p.n] = static_cast<int16_t>(i);
      pj[p.n] = static_cast<int16_t>(j);
      if (++p.n == 16) flush();
    }
  }
  flush();
  return edges();
}

// The CSR over E x A nodes: each block's first edge from the envs' counts (env_nnz_, a serial
// pass over the blocks), then the blocks' row offsets and columns in parallel.
void CombatSim::write_graph(const StepOut& out) {
  if (!out.graph.row_ptr) return;
  const int64_t rows = static_cast<int64_t>(E_) * A_;
  MATGAT_CHECK(out.graph.n_rows == rows, "graph.n_rows ", out.graph.n_rows, " != E*A ", rows);
  const int blocks = (E_ + kBlock - 1) / kBlock;
  int64_t nnz = 0;
  for (int k = 0; k < blocks; ++k) {
    block_off_[k] = static_cast<int32_t>(nnz);  // nnz <= E * A * A < 2^31 (checked at construction)
    for (int e = k * kBlock; e < std::min(E_, (k + 1) * kBlock); ++e) nnz += env_nnz_[e];
  }
  MATGAT_CHECK(nnz <= out.graph.capacity, "graph capacity ", out.graph.capacity, " < nnz ", nnz);
  out.graph.row_ptr[rows] = static_cast<int32_t>(nnz);
  auto body = [&](int, int64_t k0, int64_t k1) {
    for (int64_t k = k0; k < k1; ++k)
      graph_rows(static_cast<int>(k) * kBlock, std::min(E_, static_cast<int>(k + 1) * kBlock), block_off_[k], out);
  };
  if (pool_) pool_->parallel_for(blocks, body);
  else body(0, 0, blocks);
}

// The CSR rows of the blocks this worker stepped: every block's first edge from the blocks' edge
// counts (block_nnz_, a pass over the blocks on every worker), and with `last_row` the end offset.
// Writes nothing when n_rows or the capacity is wrong (the caller then names the error).
void CombatSim::graph_rows_stepped(Scratch& s, bool last_row, const StepOut& out) {
  const int64_t rows = static_cast<int64_t>(E_) * A_;
  if (!out.graph.row_ptr || out.graph.n_rows != rows) return;
  const int blocks = (E_ + kBlock - 1) / kBlock;
  int64_t nnz = 0;
  for (int k = 0; k < blocks; ++k) {
    s.block_off[k] = static_cast<int32_t>(nnz);  // nnz <= E * A * A < 2^31 (checked at construction)
    nnz += block_nnz_[k];
  }
  if (nnz > out.graph.capacity) return;
  if (last_row) out.graph.row_ptr[rows] = static_cast<int32_t>(nnz);
  for (int j = 0; j < s.n_stepped; ++j) {
    const int k = s.stepped[j];
    graph_rows(k * kBlock, std::min(E_, (k + 1) * kBlock), s.block_off[k], out);
  }
}

// Row offsets and columns of envs [e0, e1)'s rows, their first edge at off.
void CombatSim::graph_rows(int e0, int e1, int32_t off, const StepOut& out) const {
  const size_t r0 = static_cast<size_t>(e0) * A_;
  const uint32_t* bits = &agent_graph_bits_[r0];
  int32_t* rp = out.graph.row_ptr + r0;
  if (graph16_) return graph_rows_avx512(e1 - e0, A_, bits, static_cast<int32_t>(r0), off, rp, out.graph.col_idx);
  for (int r = 0; r < (e1 - e0) * A_; ++r) {
    const int32_t base = static_cast<int32_t>(r0) + r / A_ * A_;
    rp[r] = off;
    for (uint32_t b = bits[r]; b; b &= b - 1) out.graph.col_idx[off++] = base + std::countr_zero(b);
  }
}

}  // namespace matgat::combat
