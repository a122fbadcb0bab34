// Wide (AVX-512) twins of combat_sim.cpp's AVX2 loops, chosen at run time (core/cpu.h). Same
// IEEE operations in the same order, so the results are bit-identical to the AVX2 path.
#pragma once

#include <cstdint>

namespace matgat::combat {

// A separation pair: units i < j of one layer, R = sep_i + sep_j, R2 = R * R.
struct SepPair {
  int32_t i, j;
  float R, R2;
};

// Unit i's pairs in a row-major SepPair list: [q0, q1), of which [qc, q1) are its partners on the
// other side (i an ally, j >= A; a run's tail, j ascending), Rc their largest R (0 when none).
struct SepRun {
  int32_t i, q0, qc, q1;
  float Rc;
};

inline constexpr int kSepEnvs16Units = 80;  // separation_envs_avx512's register tiles (5 chunks of 16; the maps have <= 66 units)

// CombatSim::separation_envs with the 16 envs of a block per lane vector: the pushes of every
// overlapping pair (pairs in row-major order, so each unit sums in ascending partner order) of
// envs 0..envs-1 (envs <= 16) of the (envs, U) rows at x / y / alive (readable up to envs * U
// + 16), into the (16, U) rows mx / my (+ 16 writable padding). A dead unit enters as x = NaN.
// The pairs by runs (runs[0..n_runs), ascending i); a run's cross tail (j >= A) is skipped where,
// in every env, ally i lies at least Rc outside the box of the living units A..U-1 (no such pair
// can overlap: the skip is exact, see CombatSim::separation_envs); `cross`: some run has a tail.
void separation_envs_avx512(int envs, int U, int A, const float* x, const float* y, const uint8_t* alive, const SepPair* pairs,
                            const SepRun* runs, int n_runs, bool cross, float* mx, float* my);

// CombatSim::enemy_targets' scans with 16 enemies per vector: for every enemy k < N with
// scan[k] = -1, the best ally by the scalar rule's strict update over allies v ascending (rank
// 2 * threat + in weapon range for candidates, -1 otherwise; higher rank, or equal rank and
// smaller d2), written to target[k]. ux / uy / alive: the env's units (A allies, then the
// enemies; readable up to A + Npad); healer (A) -1 for a medivac, whose threat is heal[v] >= 0;
// sight2, scan, att (Npad); reach2, hit_by (A, Npad) as CombatSim's ally_reach2_ / ally_hit_by_.
// Two enemy vectors share one pass over the allies (two independent update chains).
// threats_only: no ally is a healer (the update by one key compare); uniform: every hit_by entry
// is -1 and reach2's rows are equal (row 0 read once). Both only select faster code, same results.
void enemy_scan_avx512(int A, int N, int Npad, const float* ux, const float* uy, const uint8_t* alive, const int32_t* healer,
                       const int16_t* heal, const float* sight2, const int32_t* scan, const int32_t* att,
                       const float* reach2, const int32_t* hit_by, bool threats_only, bool uniform, int16_t* target);

// enemy_targets' pre-pass with 16 enemies per vector, for A <= 32 allies: enemy k < N (unit A + k
// of the env's rows ux, uy, alive, order, calm, hit_by, target; readable up to A + Npad, ux / uy /
// alive from 0 up to 32) needs a scan (scan[k] = -1, else 0) when it is alive, armed (armed[k] =
// -1), on attack-move (order == order_am) and does not keep its target by keeps_target's test
// (target an ally, alive, seen: d2 < sight2[k] or the ally it responds to, and d2 <=
// reach2[(A + k) U + target]); att[k] = the ally it responds to (hit_by while calm < respond),
// -1 none. The target's x / y / alive by permutes of the 32-slot ally window, not gathers.
// Returns whether any enemy needs a scan.
bool enemy_keep_avx512(int A, int N, int U, const float* ux, const float* uy, const uint8_t* alive, const uint8_t* order,
                       int order_am, const int32_t* armed, const int32_t* calm, const int16_t* hit_by, const int16_t* target,
                       int respond, const float* sight2, const float* reach2, int32_t* scan, int32_t* att);

// CombatSim::agent_geometry 16 units per vector: for the living agents i < A (alive (A)), (A, U)
// rows of the distance to unit u and distance, dx, dy over `sight` (x / y readable up to U + 16;
// each row's last vector spills into the next row, the last into 16 floats of padding); a dead
// agent's rows are left as they are (nothing reads them).
// dist_only: the distance rows only (the MAT rows compute the rest from x / y, enemy_rows5_avx512).
void agent_geometry_avx512(int A, int U, const float* x, const float* y, const uint8_t* alive, float sight, bool dist_only, float* dist,
                           float* dist_n, float* dx_n, float* dy_n);

// CombatSim::write_avail's attack entries of a living non-healer agent: av[k] = 1 where enemy k
// < N is alive and at distance <= range, else 0 (alive, dist readable up to N rounded up to 16).
void enemy_avail_avx512(int N, const uint8_t* alive, const float* dist, float range, uint8_t* av);

// The enemy rows of an observation on maps whose enemy rows are 5 wide (no shield, no type):
// enemy k's [avail, dist/9, dx/9, dy/9, hp/max] at p + 5k where it is alive and strictly within
// sight (dist < 9), else +0 (unit_row's result); dist/9, dx/9 = (x - xi)/9, dy/9 computed here as
// agent_geometry does (the agent at xi, yi; sight = 9). av: the agent's enemy attack availability
// (N); alive, dist, x, y, hp: the enemies' entries (readable up to N rounded up to 16). Writes
// exactly the 5 N floats at p.
void enemy_rows5_avx512(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* x, const float* y, float xi,
                        float yi, float sight, const float* hp, float* p);

// A run of unit blocks of an observation row (unit_row's layout: [lead, dist/9, dx/9, dy/9,
// hp/max, (shield/max), (type one-hot), (last action one-hot)], w floats from col0, unit `self`
// skipped and the blocks after it closed up), all fields +0 where the unit is dead or not strictly
// within sight (dist < sight). Every array holds the run's n units (read masked, no padding).
struct UnitRunIn {
  int n = 0, self = -1, w = 0, col0 = 0;
  const uint8_t* lead = nullptr;  // (n) the lead field (enemies: the attack's availability); nullptr: 1
  const uint8_t* alive = nullptr;
  const float *dist = nullptr, *dn = nullptr, *dxn = nullptr, *dyn = nullptr, *hp = nullptr;
  const float* sh = nullptr;       // (n) shield / max; nullptr: no shield field
  const uint8_t* type = nullptr;   // (n) the type one-hot's index; utb 0: no type field
  int utb = 0;
  const int32_t* last = nullptr;   // (n) last actions (< 0: none); nullptr: no last-action field
  float sight = 9;
};

// The run's entries that are not +-0 (NaN kept) as (column, value) pairs in column order,
// appended to col / val (16 writable past the count): 16 units at a time, each unit's up to 8
// entries in 8 lanes (a transpose), two units per compress. Returns the count.
int unit_run_pairs_avx512(const UnitRunIn& r, int32_t* col, float* val);

// enemy_rows5_avx512's rows as their nonzeros: the entries that are not +-0 (NaN kept) of the
// 5 N floats, their columns col0 + offset, appended in column order to col / val (16 writable
// past the count). Returns the count.
int enemy_pairs5_avx512(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* x, const float* y, float xi,
                        float yi, float sight, const float* hp, int col0, int32_t* col, float* val);

// CombatSim::write_state's unit rows on maps without shields, type bits or ally healers: ally i <
// A at st + 4 i [hp / hp_max, max(0, cooldown) / cd_norm, (x - 16) / 32, (y - 16) / 32], enemy k
// < N at st + 4 A + 3 k [hp / hp_max, (x - 16) / 32, (y - 16) / 32], +0 for dead units (A, N <=
// 32). alive, hp, cd, x, y: the env's units (readable up to U + 16); hp_max, cd_norm per slot
// (U + 16). Writes exactly those 4 A + 3 N floats.
void state_rows43_avx512(int A, int N, const uint8_t* alive, const float* hp, const float* cd, const float* x, const float* y,
                         const float* hp_max, const float* cd_norm, float* st);

// write_obs_mat's ally rows 16 at a time, for maps with 5-wide ally fields (no shield, no type
// bits): ally j != i gets [1, dist_n, dx_n, dy_n, hp] where alive and within sight (dist < 9),
// else +0 (unit_row's result), at ob + p0 + (j - (j > i)) aw, +0 to the row's floats 5..7 (aw >=
// 8: one-hot slots, zero before), then float 5 + last[j] of the row set to the lead (1 or +0)
// where last[j] >= 0, its offset from ob appended to hot (ally order; 16 writable past the
// count). dist_n, dx_n, dy_n computed here from dist, x, y as agent_geometry does (sight = 9).
// alive, dist, x, y, hp, last: the allies' entries (A). Returns the number of offsets appended.
int ally_rows5_avx512(int A, int i, int aw, const uint8_t* alive, const float* dist, const float* x, const float* y, float sight,
                      const float* hp, const int32_t* last, float* ob, int p0, int32_t* hot);

// ally_rows5_avx512's rows of agent i as their nonzeros, columns ascending from 0 (the first
// ally row): per ally j != i, seen (alive, dist < 9), the nonzero fields of [1, dist_n, dx_n,
// dy_n, hp] at (j - (j > i)) aw + 0..4 and its last action's 1 at + 5 + last[j] (last[j] >= 0).
// The values are ally_rows5_avx512's; two allies per compress (8 lanes each: 6 entries, 2 zeros).
// col / val writable 16 past the count. Returns the count.
int ally_pairs5_avx512(int A, int i, int aw, const uint8_t* alive, const float* dist, const float* x, const float* y, float sight,
                       const float* hp, const int32_t* last, int32_t* col, float* val);

// n 32-bit words of src to dst: dst's whole 64-byte lines by streaming stores, the words of its
// partial first and last lines by memcpy. The caller fences (_mm_sfence).
void stream_words_avx512(void* dst, const void* src, int n);

// CombatSim::decide_block's arguments: a block's n = envs * U (env, unit) slots, slot k = unit k % U
// of the block's env k / U; unit arrays from the block's first slot (readable up to n + 128).
struct DecideBlockArgs {
  int n, U, A;
  int window;       // 2 / 3 / 8: every 16-slot vector's envs lie in the 32 / 48 / 128 slots from its first env's row (permutes, not gathers); 0 gathers
  bool scan_allies; // enemies on attack-move scan the allies here (< 8 allies, window > 0; else enemy_targets did)
  const float *x, *y, *goal_x, *goal_y, *cooldown;  // (n)
  const uint8_t* alive;                             // (n)
  uint8_t* order;                                   // (n) Order; ended orders become idle (0)
  int16_t* target;                                  // (n) new targets of the scan
  const int32_t* calm;                              // (n)
  const int16_t* hit_by;                            // (n)
  const int32_t* slot_unit;                         // (n + 16) k % U
  const float *range_rep, *radius_rep, *speed_rep, *sight2_rep;  // (n + 16) per block slot
  const float* radius;                              // (max(U, 48)) per unit, zero padded
  bool radius_uniform;                              // every unit has radius[0] (window 0: no radius gathers)
  const float* reach2;                              // (U, U) CombatSim::slot_reach2_
  const float* reach2_ally;                         // (A, reach2_ally_stride) slot_reach2_ of slot k's unit on ally v
  int reach2_ally_stride;
  float range_slack, arrive;                         // kRangeSlack, kAttackMoveArrive
  int respond_loops;                                 // kRespondLoops
  int order_move, order_attack, order_attack_move;   // Order values
  float *mv_x, *mv_y;                               // (n + 16) out
  int16_t *fire, *heal;                             // (n + 16) out
};

// CombatSim::decide_block with 16 slots per vector: the same IEEE operations and selects, so the
// intents, orders and targets are bit-identical to the AVX2 loop's.
void decide_block_avx512(const DecideBlockArgs& a);

// CombatSim::displace_block's vector pass, 16 (env, unit) slots at a time: the n slots' living
// movers (mx / my not both zero) that need no terrain ray are moved and clamped to [0, map_max]
// in x_rows / y_rows (masked stores: only those slots are written); the slots that need one
// (ground moves at least as long as their cell's clearance, clear_tab[scene_off + 32 cj + ci])
// are left and set in rays[k / 16] bit k % 16. ground, scene_off: CombatSim's per-slot tables
// (n + 16); alive, mx, my readable up to n + 16. clear_rows (64): bit ci of word scene_off / 32
// + cj set where clear_tab[scene_off + 32 cj + ci] >= 1 (moves shorter than 1 from those cells
// need no ray and no gather).
void displace_avx512(int n, const float* mx, const float* my, const uint8_t* alive, const int32_t* ground, const int32_t* scene_off,
                     const float* clear_tab, const uint32_t* clear_rows, float map_max, float* x_rows, float* y_rows, uint16_t* rays);

// CombatSim::graph_rows: the rows of `envs` envs of A agents (bits (envs, A), the first node
// node0, the first edge off): row_ptr[r] and the row's columns (ascending neighbour nodes) at
// col + row_ptr[r], each row by one compress and one masked store per 16 agents (A <= 32).
void graph_rows_avx512(int envs, int A, const uint32_t* bits, int32_t node0, int32_t off, int32_t* row_ptr, int32_t* col);

// CombatSim::move_out's streaming path with 64-byte stores: n floats of row to dst (whole 64-byte
// lines of dst by streaming stores; the row's floats in the lines it shares with its neighbours,
// before the first and after the last whole line, by scalar plain stores: one masked store per
// such line measured 0.85-0.87, session 16), with `clear` row zeroed behind. The caller fences
// (_mm_sfence).
void stream_row_avx512(float* dst, float* row, int n, bool clear);

}  // namespace matgat::combat
