// AVX-512 separation pass over 16 envs (combat_simd.h); the AVX2 path is CombatSim::separation_envs (8 envs, same results).
#include <immintrin.h>

#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <limits>

#include "vecenv/combat/combat_simd.h"

namespace matgat::combat {
namespace {

// lanes [0, n) of a 16-lane vector (all 16 for n >= 16)
inline __mmask16 first_lanes(int n) { return static_cast<__mmask16>(n >= 16 ? 0xFFFFu : (1u << n) - 1u); }

// 16 x 16 transpose in registers: r[i] lane j becomes r[j] lane i
inline void transpose16(__m512* r) {
  __m512 t[16], u[16];
  for (int k = 0; k < 16; k += 2) {
    t[k] = _mm512_unpacklo_ps(r[k], r[k + 1]);      // per 128-bit lane q: r[k] 4q, r[k+1] 4q, r[k] 4q+1, r[k+1] 4q+1
    t[k + 1] = _mm512_unpackhi_ps(r[k], r[k + 1]);  // elements 4q+2, 4q+3
  }
  for (int k = 0; k < 16; k += 4) {  // u[k + m] lane q: element 4q + m of rows k..k+3
    u[k + 0] = _mm512_shuffle_ps(t[k], t[k + 2], 0x44);
    u[k + 1] = _mm512_shuffle_ps(t[k], t[k + 2], 0xEE);
    u[k + 2] = _mm512_shuffle_ps(t[k + 1], t[k + 3], 0x44);
    u[k + 3] = _mm512_shuffle_ps(t[k + 1], t[k + 3], 0xEE);
  }
  for (int m = 0; m < 4; ++m) {  // gather the 128-bit lanes q of u[m], u[4+m], u[8+m], u[12+m] into row 4q + m
    const __m512 v0 = _mm512_shuffle_f32x4(u[m], u[4 + m], 0x44), v1 = _mm512_shuffle_f32x4(u[m], u[4 + m], 0xEE);
    const __m512 w0 = _mm512_shuffle_f32x4(u[8 + m], u[12 + m], 0x44), w1 = _mm512_shuffle_f32x4(u[8 + m], u[12 + m], 0xEE);
    r[m] = _mm512_shuffle_f32x4(v0, w0, 0x88);
    r[4 + m] = _mm512_shuffle_f32x4(v0, w0, 0xDD);
    r[8 + m] = _mm512_shuffle_f32x4(v1, w1, 0x88);
    r[12 + m] = _mm512_shuffle_f32x4(v1, w1, 0xDD);
  }
}

// The interleave of F-float unit rows into vectors (enemy_rows5_avx512: F = 5; state_rows43_avx512's
// enemies: F = 3): float l of output vector q is field (16q + l) % F of unit (16q + l) / F
template <int F>
struct RowsOf {
  alignas(64) int32_t enemy[F][16];
  __mmask16 field[F][F];
};
template <int F>
constexpr RowsOf<F> make_rows() {
  RowsOf<F> t{};
  for (int q = 0; q < F; ++q)
    for (int l = 0; l < 16; ++l) {
      t.enemy[q][l] = (16 * q + l) / F;
      t.field[q][(16 * q + l) % F] = static_cast<__mmask16>(t.field[q][(16 * q + l) % F] | (1u << l));
    }
  return t;
}
constexpr RowsOf<5> kRows5 = make_rows<5>();
constexpr RowsOf<3> kRows3 = make_rows<3>();

}  // namespace

void separation_envs_avx512(int envs, int U, int A, const float* x_rows, const float* y_rows, const uint8_t* alive,
                            const SepPair* pairs, const SepRun* runs, int n_runs, bool cross, float* mx, float* my) {
  const int C = (U + 15) / 16;  // 16-unit chunks of a row
  const __m512 zero = _mm512_setzero_ps(), one = _mm512_set1_ps(1.0f), half = _mm512_set1_ps(0.5f);
  const __m512 tiny = _mm512_set1_ps(1e-6f), nan = _mm512_set1_ps(std::numeric_limits<float>::quiet_NaN());
  __m512 x[kSepEnvs16Units], y[kSepEnvs16Units], px[kSepEnvs16Units], py[kSepEnvs16Units];  // (C * 16) unit u of the 16 envs
  // unit u of the envs by 16 x 16 register transposes of the env rows' 16-unit chunks (lanes past
  // a row read the next row's units, never paired; envs past `envs` are all NaN)
  for (int c = 0; c < C; ++c) {
    __m512* xc = x + 16 * c;
    __m512* yc = y + 16 * c;
    for (int l = 0; l < 16; ++l) {
      const int k = (l < envs ? l : 0) * U + 16 * c;
      const __mmask16 live = l < envs ? _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + k)),
                                                          _mm_set1_epi8(-1)) : 0;
      xc[l] = _mm512_mask_loadu_ps(nan, live, x_rows + k);
      yc[l] = _mm512_loadu_ps(y_rows + k);
      px[16 * c + l] = zero;
      py[16 * c + l] = zero;
    }
    transpose16(xc);
    transpose16(yc);
  }
  // per env, the box of the living units A..U-1 (+inf / -inf where none lives)
  __m512 bx0 = _mm512_set1_ps(std::numeric_limits<float>::infinity()), by0 = bx0;
  __m512 bx1 = _mm512_set1_ps(-std::numeric_limits<float>::infinity()), by1 = bx1;
  for (int u = cross ? A : U; u < U; ++u) {
    const __mmask16 live = _mm512_cmp_ps_mask(x[u], x[u], _CMP_ORD_Q);
    bx0 = _mm512_mask_min_ps(bx0, live, bx0, x[u]);
    bx1 = _mm512_mask_max_ps(bx1, live, bx1, x[u]);
    by0 = _mm512_mask_min_ps(by0, live, by0, y[u]);
    by1 = _mm512_mask_max_ps(by1, live, by1, y[u]);
  }
  __mmask16 touched = 0;
  // the pairs of one unit i are consecutive (row-major): i's position and pushes stay in
  // registers over its partners j, which are read and updated in memory
  for (int r = 0; r < n_runs; ++r) {
    const SepRun& run = runs[r];
    const int i = run.i;
    const __m512 xi = x[i], yi = y[i];
    __m512 pxi = px[i], pyi = py[i];
    int q1 = run.q1;
    if (run.qc < q1) {
      // the cross tail only where, in some env, i is within Rc of the box in both axes (false
      // for a dead i: NaN; exact, CombatSim::separation_envs)
      const __m512 rc = _mm512_set1_ps(run.Rc);
      const __mmask16 near = _mm512_cmp_ps_mask(_mm512_sub_ps(bx0, xi), rc, _CMP_LT_OQ) &
                             _mm512_cmp_ps_mask(_mm512_sub_ps(xi, bx1), rc, _CMP_LT_OQ) &
                             _mm512_cmp_ps_mask(_mm512_sub_ps(by0, yi), rc, _CMP_LT_OQ) &
                             _mm512_cmp_ps_mask(_mm512_sub_ps(yi, by1), rc, _CMP_LT_OQ);
      if (near == 0) q1 = run.qc;
    }
    for (int q = run.q0; q < q1; ++q) {
      const SepPair& p = pairs[q];
      const __m512 dx = _mm512_sub_ps(x[p.j], xi), dy = _mm512_sub_ps(y[p.j], yi);
      const __m512 d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
      const __mmask16 m = _mm512_cmp_ps_mask(d2, _mm512_set1_ps(p.R2), _CMP_LT_OQ);
      if (m == 0) continue;
      touched |= m;
      const __m512 d = _mm512_sqrt_ps(d2);
      const __mmask16 far = _mm512_cmp_ps_mask(d, tiny, _CMP_GT_OQ);
      const __m512 nx = _mm512_mask_div_ps(one, far, dx, d);
      const __m512 ny = _mm512_maskz_div_ps(far, dy, d);
      const __m512 push = _mm512_mul_ps(_mm512_sub_ps(_mm512_set1_ps(p.R), d), half);
      // i gets -n * push, j gets +n * push (lanes of m only)
      pxi = _mm512_mask3_fnmadd_ps(nx, push, pxi, m);
      pyi = _mm512_mask3_fnmadd_ps(ny, push, pyi, m);
      px[p.j] = _mm512_mask3_fmadd_ps(nx, push, px[p.j], m);
      py[p.j] = _mm512_mask3_fmadd_ps(ny, push, py[p.j], m);
    }
    px[i] = pxi;
    py[i] = pyi;
  }
  if (touched == 0) {
    // no pushes: the (env, unit) slots are zero (16-slot vectors; the last runs into the padding)
    for (int k = 0; k < envs * U; k += 16) {
      _mm512_storeu_ps(mx + k, zero);
      _mm512_storeu_ps(my + k, zero);
    }
    return;
  }
  // back to the (16, U) rows by the inverse transposes; a row's last chunk spills into the next
  // row's first chunk, so chunks go last to first and rows ascending
  for (int c = C - 1; c >= 0; --c) {
    transpose16(px + 16 * c);
    transpose16(py + 16 * c);
    for (int l = 0; l < envs; ++l) {
      _mm512_storeu_ps(mx + l * U + 16 * c, px[16 * c + l]);
      _mm512_storeu_ps(my + l * U + 16 * c, py[16 * c + l]);
    }
  }
}

namespace {
// enemy_scan_avx512's body. kKey (every ally a threat, so a candidate ranks 2 or 3): the strict
// update as one unsigned compare of a key, d2's bits with the top bit set out of weapon range,
// all ones for a non-candidate (non-negative floats order as their bits, so key < best ==
// higher rank, or the same rank and a smaller d2; the best key by vpminud, a one-cycle chain).
// kUniform (hit_by all -1, reach2's rows equal): the per-ally table loads are left out.
template <bool kKey, bool kUniform>
void enemy_scan16(int A, int N, int Npad, const float* ux, const float* uy, const uint8_t* alive, const int32_t* healer,
                  const int16_t* heal, const float* sight2, const int32_t* scan, const int32_t* att, const float* reach2,
                  const int32_t* hit_by, int16_t* target) {
  const __m512i minus1 = _mm512_set1_epi32(-1), two = _mm512_set1_epi32(2), one = _mm512_set1_epi32(1);
  const __m512i top = _mm512_set1_epi32(static_cast<int32_t>(0x80000000u));
  // one 16-enemy vector's scan state: its enemies, and the best ally so far
  struct Scan {
    __mmask16 need;
    __m512 ex, ey, vs2;
    __m512i vatt, best, best_rank;  // best_rank: the best key with kKey
    __m512 best_d2, reach;          // reach: kUniform's reach2 row
  };
  auto start = [&](int k0) {
    Scan c;
    c.need = _mm512_test_epi32_mask(_mm512_loadu_si512(scan + k0), _mm512_loadu_si512(scan + k0));
    c.ex = _mm512_loadu_ps(ux + A + k0), c.ey = _mm512_loadu_ps(uy + A + k0);
    c.vs2 = _mm512_loadu_ps(sight2 + k0);
    c.vatt = _mm512_loadu_si512(att + k0);
    c.best = minus1, c.best_rank = minus1, c.best_d2 = _mm512_setzero_ps();
    c.reach = kUniform ? _mm512_loadu_ps(reach2 + k0) : _mm512_setzero_ps();
    return c;
  };
  // ally v (at vx, vy; a threat or not) against the vector's enemies k0..k0+15
  auto step = [&](Scan& c, int k0, int v, __m512 vx, __m512 vy, bool threat) {
    const __m512 dx = _mm512_sub_ps(vx, c.ex), dy = _mm512_sub_ps(vy, c.ey);
    const __m512 d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
    const __mmask16 seen = _mm512_cmp_ps_mask(d2, c.vs2, _CMP_LT_OQ) | _mm512_cmpeq_epi32_mask(c.vatt, _mm512_set1_epi32(v));
    __mmask16 cand = seen;
    if (!kUniform) {
      const __m512i hb = _mm512_loadu_si512(hit_by + static_cast<size_t>(v) * Npad + k0);
      cand &= _mm512_test_epi32_mask(hb, hb);
    }
    const __m512 rch = kUniform ? c.reach : _mm512_loadu_ps(reach2 + static_cast<size_t>(v) * Npad + k0);
    const __mmask16 inr = _mm512_cmp_ps_mask(d2, rch, _CMP_LE_OQ);
    if (kKey) {
      const __m512i bits = _mm512_castps_si512(d2);
      const __m512i key = _mm512_mask_blend_epi32(cand, minus1, _mm512_mask_or_epi32(bits, static_cast<__mmask16>(~inr), bits, top));
      c.best = _mm512_mask_mov_epi32(c.best, _mm512_cmplt_epu32_mask(key, c.best_rank), _mm512_set1_epi32(v));
      c.best_rank = _mm512_min_epu32(c.best_rank, key);
      return;
    }
    // rank = 2 * threat + in range for candidates, -1 otherwise
    const __m512i base = threat ? two : _mm512_setzero_si512();
    const __m512i rk = _mm512_mask_blend_epi32(cand, minus1, _mm512_mask_add_epi32(base, inr, base, one));
    // the strict update: a higher rank, or the same rank and a smaller d2 (ties keep the lower slot)
    const __mmask16 better = _mm512_cmpgt_epi32_mask(rk, c.best_rank) |
                             (_mm512_cmpeq_epi32_mask(rk, c.best_rank) & _mm512_cmp_ps_mask(d2, c.best_d2, _CMP_LT_OQ));
    c.best = _mm512_mask_mov_epi32(c.best, better, _mm512_set1_epi32(v));
    c.best_rank = _mm512_mask_mov_epi32(c.best_rank, better, rk);
    c.best_d2 = _mm512_mask_mov_ps(c.best_d2, better, d2);
  };
  // the need lanes' best allies to target (a masked truncating store: only those entries written)
  auto finish = [&](const Scan& c, int k0) { _mm512_mask_cvtepi32_storeu_epi16(target + k0, c.need, c.best); };
  auto threat_of = [&](int v) { return kKey || (healer[v] ? heal[v] >= 0 : true); };
  // two enemy vectors per pass over the allies: two independent update chains
  int k0 = 0;
  for (; k0 + 16 < N; k0 += 32) {
    Scan c0 = start(k0), c1 = start(k0 + 16);
    if (c0.need == 0 && c1.need == 0) continue;
    for (int v = 0; v < A; ++v) {
      if (!alive[v]) continue;
      const __m512 vx = _mm512_set1_ps(ux[v]), vy = _mm512_set1_ps(uy[v]);
      if (c0.need) step(c0, k0, v, vx, vy, threat_of(v));
      if (c1.need) step(c1, k0 + 16, v, vx, vy, threat_of(v));
    }
    if (c0.need) finish(c0, k0);
    if (c1.need) finish(c1, k0 + 16);
  }
  if (k0 >= N) return;
  // a last single vector
  Scan c = start(k0);
  if (c.need == 0) return;
  for (int v = 0; v < A; ++v)
    if (alive[v]) step(c, k0, v, _mm512_set1_ps(ux[v]), _mm512_set1_ps(uy[v]), threat_of(v));
  finish(c, k0);
}

}  // namespace

void enemy_scan_avx512(int A, int N, int Npad, const float* ux, const float* uy, const uint8_t* alive, const int32_t* healer,
                       const int16_t* heal, const float* sight2, const int32_t* scan, const int32_t* att,
                       const float* reach2, const int32_t* hit_by, bool threats_only, bool uniform, int16_t* target) {
  auto* f = threats_only ? (uniform ? enemy_scan16<true, true> : enemy_scan16<true, false>)
                         : (uniform ? enemy_scan16<false, true> : enemy_scan16<false, false>);
  f(A, N, Npad, ux, uy, alive, healer, heal, sight2, scan, att, reach2, hit_by, target);
}

void agent_geometry_avx512(int A, int U, const float* x, const float* y, const uint8_t* alive, float sight, bool dist_only, float* dist,
                           float* dist_n, float* dx_n, float* dy_n) {
  const __m512 vsight = _mm512_set1_ps(sight);
  for (int i = 0; i < A; ++i) {
    if (!alive[i]) continue;
    const size_t row = static_cast<size_t>(i) * U;
    const __m512 vx = _mm512_set1_ps(x[i]), vy = _mm512_set1_ps(y[i]);
    for (int u = 0; u < U; u += 16) {
      const __m512 dx = _mm512_sub_ps(_mm512_loadu_ps(x + u), vx), dy = _mm512_sub_ps(_mm512_loadu_ps(y + u), vy);
      const __m512 dd = _mm512_sqrt_ps(_mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx)));
      _mm512_storeu_ps(dist + row + u, dd);
      if (dist_only) continue;
      _mm512_storeu_ps(dist_n + row + u, _mm512_div_ps(dd, vsight));
      _mm512_storeu_ps(dx_n + row + u, _mm512_div_ps(dx, vsight));
      _mm512_storeu_ps(dy_n + row + u, _mm512_div_ps(dy, vsight));
    }
  }
}

bool enemy_keep_avx512(int A, int N, int U, const float* ux, const float* uy, const uint8_t* alive, const uint8_t* order,
                       int order_am, const int32_t* armed, const int32_t* calm, const int16_t* hit_by, const int16_t* target,
                       int respond, const float* sight2, const float* reach2, int32_t* scan, int32_t* att) {
  const __m512i minus1 = _mm512_set1_epi32(-1), iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  // the allies 0..31 (the window the targets index)
  const __m512 x0 = _mm512_loadu_ps(ux), x1 = _mm512_loadu_ps(ux + 16), y0 = _mm512_loadu_ps(uy), y1 = _mm512_loadu_ps(uy + 16);
  const __m512i a0 = _mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive)));
  const __m512i a1 = _mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + 16)));
  __mmask16 any = 0;
  for (int k0 = 0; k0 < N; k0 += 16) {
    const int u0 = A + k0, n = N - k0 < 16 ? N - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 live = in & _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + u0)), _mm_set1_epi8(-1)) &
                           _mm_cmpeq_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(order + u0)), _mm_set1_epi8(static_cast<char>(order_am))) &
                           _mm512_test_epi32_mask(_mm512_loadu_si512(armed + k0), minus1);
    const __m512i hb = _mm512_cvtepi16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(hit_by + u0)));
    const __m512i attacker = _mm512_mask_mov_epi32(minus1, _mm512_cmpgt_epi32_mask(_mm512_set1_epi32(respond), _mm512_loadu_si512(calm + u0)), hb);
    const __m512i tgt = _mm512_cvtepi16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(target + u0)));
    const __mmask16 has = live & _mm512_cmpgt_epi32_mask(tgt, minus1);
    const __m512 dx = _mm512_sub_ps(_mm512_permutex2var_ps(x0, tgt, x1), _mm512_loadu_ps(ux + u0));
    const __m512 dy = _mm512_sub_ps(_mm512_permutex2var_ps(y0, tgt, y1), _mm512_loadu_ps(uy + u0));
    const __m512 d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
    const __mmask16 seen = _mm512_cmp_ps_mask(d2, _mm512_loadu_ps(sight2 + k0), _CMP_LT_OQ) | _mm512_cmpeq_epi32_mask(tgt, attacker);
    const __m512i ri = _mm512_add_epi32(_mm512_mullo_epi32(_mm512_add_epi32(_mm512_set1_epi32(u0), iota), _mm512_set1_epi32(U)), tgt);
    const __m512 reach = _mm512_mask_i32gather_ps(_mm512_setzero_ps(), has, ri, reach2, 4);
    const __mmask16 talive = _mm512_test_epi32_mask(_mm512_permutex2var_epi32(a0, tgt, a1), minus1);
    const __mmask16 keep = has & talive & seen & _mm512_cmp_ps_mask(d2, reach, _CMP_LE_OQ);
    const __mmask16 need = live & static_cast<__mmask16>(~keep);
    _mm512_storeu_si512(scan + k0, _mm512_maskz_mov_epi32(need, minus1));
    _mm512_mask_storeu_epi32(att + k0, in, attacker);
    any = any | need;
  }
  return any != 0;
}

void enemy_avail_avx512(int N, const uint8_t* alive, const float* dist, float range, uint8_t* av) {
  for (int k0 = 0; k0 < N; k0 += 16) {
    const int n = N - k0 < 16 ? N - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 ok = _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + k0)), _mm_set1_epi8(-1)) &
                         _mm512_cmp_ps_mask(_mm512_loadu_ps(dist + k0), _mm512_set1_ps(range), _CMP_LE_OQ);
    _mm_mask_storeu_epi8(av + k0, in, _mm_maskz_mov_epi8(ok, _mm_set1_epi8(1)));
  }
}

namespace {

// enemy_rows5_avx512's vectors: the interleaved rows of 16 enemies at a time, each vector handed
// to sink(at, v, left) with its position at (floats from the first enemy row) and its floats
// (left: the first min(16, left) lanes are rows, the rest zero).
template <class Sink>
void enemy_rows5(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* x, const float* y, float xi, float yi,
                 float sight, const float* hp, Sink&& sink) {
  const __m512 vx = _mm512_set1_ps(xi), vy = _mm512_set1_ps(yi), vsight = _mm512_set1_ps(sight);
  for (int k0 = 0; k0 < N; k0 += 16) {
    const int n = N - k0 < 16 ? N - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 seen = in & _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + k0)), _mm_set1_epi8(-1)) &
                           _mm512_cmp_ps_mask(_mm512_loadu_ps(dist + k0), _mm512_set1_ps(9.0f), _CMP_LT_OQ);
    // the five fields of 16 enemies, +0 where unseen
    const __m512 f[5] = {
        _mm512_maskz_mov_ps(seen, _mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(av + k0))))),
        _mm512_maskz_div_ps(seen, _mm512_loadu_ps(dist + k0), vsight),
        _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_loadu_ps(x + k0), vx), vsight),
        _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_loadu_ps(y + k0), vy), vsight), _mm512_maskz_loadu_ps(seen, hp + k0)};
    // interleaved by permutes into 5 n floats
    for (int q = 0; q < 5 && 16 * q < 5 * n; ++q) {
      const __m512i idx = _mm512_load_si512(kRows5.enemy[q]);
      __m512 out = _mm512_setzero_ps();
      for (int c = 0; c < 5; ++c) out = _mm512_mask_permutexvar_ps(out, kRows5.field[q][c], idx, f[c]);
      sink(5 * k0 + 16 * q, out, 5 * n - 16 * q);
    }
  }
}

// The lanes of v (columns c0 + 0..15) that are not +-0 (NaN kept) among `in`, appended to col /
// val at c (16 writable past it); returns the new count.
inline int append_nonzeros(__mmask16 in, __m512 v, __m512i cols, int32_t* col, float* val, int c) {
  const __mmask16 m = in & _mm512_cmp_ps_mask(v, _mm512_setzero_ps(), _CMP_NEQ_UQ);
  _mm512_storeu_ps(val + c, _mm512_maskz_compress_ps(m, v));
  _mm512_storeu_si512(col + c, _mm512_maskz_compress_epi32(m, cols));
  return c + std::popcount(static_cast<unsigned>(m));
}

// lanes 0..15 (a function: a namespace-scope vector would run AVX-512 code at static initialisation)
inline __m512i iota16() { return _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15); }

// 16 units' 8 lanes (f[l]: lane l of every unit) as 8 vectors of two units each, in unit order:
// P[p] holds unit 2p's 8 lanes, then unit 2p + 1's (the pairs writers' compress input)
inline void units_to_pairs(const __m512 f[8], __m512 P[8]) {
  // 128-bit blocks (a0, b0, a1, b1) and (a2, b2, a3, b3) of a pair of vectors
  const __m512i lo = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 4, 5, 6, 7, 20, 21, 22, 23);
  const __m512i hi = _mm512_add_epi32(lo, _mm512_set1_epi32(8));
  // transposed in 128-bit blocks: block q of u[m] is lanes 0..3 of unit 4q + m, of v[m] lanes 4..7
  const __m512 t0 = _mm512_unpacklo_ps(f[0], f[1]), t1 = _mm512_unpackhi_ps(f[0], f[1]);
  const __m512 t2 = _mm512_unpacklo_ps(f[2], f[3]), t3 = _mm512_unpackhi_ps(f[2], f[3]);
  const __m512 t4 = _mm512_unpacklo_ps(f[4], f[5]), t5 = _mm512_unpackhi_ps(f[4], f[5]);
  const __m512 t6 = _mm512_unpacklo_ps(f[6], f[7]), t7 = _mm512_unpackhi_ps(f[6], f[7]);
  const __m512 u[4] = {_mm512_shuffle_ps(t0, t2, 0x44), _mm512_shuffle_ps(t0, t2, 0xEE), _mm512_shuffle_ps(t1, t3, 0x44),
                       _mm512_shuffle_ps(t1, t3, 0xEE)};
  const __m512 v[4] = {_mm512_shuffle_ps(t4, t6, 0x44), _mm512_shuffle_ps(t4, t6, 0xEE), _mm512_shuffle_ps(t5, t7, 0x44),
                       _mm512_shuffle_ps(t5, t7, 0xEE)};
  // w0[m]: units m and 4 + m (8 lanes each), w1[m]: units 8 + m and 12 + m
  __m512 w0[4], w1[4];
  for (int m = 0; m < 4; ++m) {
    w0[m] = _mm512_permutex2var_ps(u[m], lo, v[m]);
    w1[m] = _mm512_permutex2var_ps(u[m], hi, v[m]);
  }
  P[0] = _mm512_shuffle_f32x4(w0[0], w0[1], 0x44), P[1] = _mm512_shuffle_f32x4(w0[2], w0[3], 0x44);
  P[2] = _mm512_shuffle_f32x4(w0[0], w0[1], 0xEE), P[3] = _mm512_shuffle_f32x4(w0[2], w0[3], 0xEE);
  P[4] = _mm512_shuffle_f32x4(w1[0], w1[1], 0x44), P[5] = _mm512_shuffle_f32x4(w1[2], w1[3], 0x44);
  P[6] = _mm512_shuffle_f32x4(w1[0], w1[1], 0xEE), P[7] = _mm512_shuffle_f32x4(w1[2], w1[3], 0xEE);
}

}  // namespace

void enemy_rows5_avx512(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* x, const float* y, float xi,
                        float yi, float sight, const float* hp, float* p) {
  enemy_rows5(N, av, alive, dist, x, y, xi, yi, sight, hp,
              [&](int at, __m512 v, int left) { _mm512_mask_storeu_ps(p + at, first_lanes(left), v); });
}

int enemy_pairs5_avx512(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* x, const float* y, float xi,
                        float yi, float sight, const float* hp, int col0, int32_t* col, float* val) {
  int c = 0;
  const __m512i iota = iota16();
  enemy_rows5(N, av, alive, dist, x, y, xi, yi, sight, hp, [&](int at, __m512 v, int left) {
    c = append_nonzeros(first_lanes(left), v, _mm512_add_epi32(iota, _mm512_set1_epi32(col0 + at)), col, val, c);
  });
  return c;
}

int ally_pairs5_avx512(int A, int i, int aw, const uint8_t* alive, const float* dist, const float* x, const float* y, float sight,
                       const float* hp, const int32_t* last, int32_t* col, float* val) {
  const __m512 one = _mm512_set1_ps(1.0f), z = _mm512_setzero_ps();
  const __m512 vx = _mm512_set1_ps(x[i]), vy = _mm512_set1_ps(y[i]), vsight = _mm512_set1_ps(sight);
  const __m512i lane = iota16();
  // a pair's two allies (lanes 0-7: the first, 8-15: the second) and their 8 column offsets
  const __m512i pair = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1);
  const __m512i offs = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3, 4, 5, 6, 7);
  int c = 0;
  for (int k0 = 0; k0 < A; k0 += 16) {
    const int n = A - k0 < 16 ? A - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 self = i >= k0 && i < k0 + 16 ? static_cast<__mmask16>(1u << (i - k0)) : 0;
    const __mmask16 seen = in & ~self & _mm_test_epi8_mask(_mm_maskz_loadu_epi8(in, alive + k0), _mm_set1_epi8(-1)) &
                           _mm512_cmp_ps_mask(_mm512_maskz_loadu_ps(in, dist + k0), _mm512_set1_ps(9.0f), _CMP_LT_OQ);
    // the five fields of 16 allies (lead 1) and the last action's 1, +0 where unseen (as ally_rows5_avx512)
    const __m512i a = _mm512_maskz_loadu_epi32(in, last + k0);
    const __m512 f0 = _mm512_maskz_mov_ps(seen, one), f1 = _mm512_maskz_div_ps(seen, _mm512_maskz_loadu_ps(in, dist + k0), vsight);
    const __m512 f2 = _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_maskz_loadu_ps(in, x + k0), vx), vsight);
    const __m512 f3 = _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_maskz_loadu_ps(in, y + k0), vy), vsight);
    const __m512 f4 = _mm512_maskz_loadu_ps(seen, hp + k0);
    const __m512 f5 = _mm512_maskz_mov_ps(seen & _mm512_cmpge_epi32_mask(a, _mm512_setzero_si512()), one);
    // columns: ally j's row at (j - (j > i)) aw, its last action's one-hot at + 5 + last[j]
    const __m512i j = _mm512_add_epi32(_mm512_set1_epi32(k0), lane);
    const __m512i slot = _mm512_mask_sub_epi32(j, _mm512_cmpgt_epi32_mask(j, _mm512_set1_epi32(i)), j, _mm512_set1_epi32(1));
    const __m512i base = _mm512_mullo_epi32(slot, _mm512_set1_epi32(aw));
    const __m512i hot = _mm512_add_epi32(base, _mm512_add_epi32(a, _mm512_set1_epi32(5)));
    // allies 2p and 2p + 1 in one vector, in ally order (lanes 6, 7 zero)
    const __m512 f[8] = {f0, f1, f2, f3, f4, f5, z, z};
    __m512 P[8];
    units_to_pairs(f, P);
    for (int p = 0; 2 * p < n; ++p) {
      const __m512i idx = _mm512_add_epi32(pair, _mm512_set1_epi32(2 * p));
      const __m512i cols = _mm512_mask_permutexvar_epi32(_mm512_add_epi32(_mm512_permutexvar_epi32(idx, base), offs), 0x2020, idx, hot);
      c = append_nonzeros(0xFFFF, P[p], cols, col, val, c);
    }
  }
  return c;
}

void stream_words_avx512(void* dst, const void* src, int n) {
  char* d = static_cast<char*>(dst);
  const char* p = static_cast<const char*>(src);
  const int head = std::min(n, static_cast<int>((64 - reinterpret_cast<uintptr_t>(d) % 64) % 64 / 4));
  std::memcpy(d, p, 4 * static_cast<size_t>(head));
  int k = head;
  for (; k + 16 <= n; k += 16) _mm512_stream_si512(reinterpret_cast<__m512i*>(d + 4 * k), _mm512_loadu_si512(p + 4 * k));
  std::memcpy(d + 4 * k, p + 4 * k, 4 * static_cast<size_t>(n - k));
}

void state_rows43_avx512(int A, int N, const uint8_t* alive, const float* hp, const float* cd, const float* x, const float* y,
                         const float* hp_max, const float* cd_norm, float* st) {
  const __m512 zero = _mm512_setzero_ps(), c16 = _mm512_set1_ps(16.0f), c32 = _mm512_set1_ps(32.0f);
  auto live_of = [&](int u0, __mmask16 in) {
    return in & _mm_test_epi8_mask(_mm_maskz_loadu_epi8(in, alive + u0), _mm_set1_epi8(-1));
  };
  // allies: [hp / max, max(0, cooldown) / norm, (x - 16) / 32, (y - 16) / 32], +0 where dead
  for (int k0 = 0; k0 < A; k0 += 16) {
    const int n = A - k0 < 16 ? A - k0 : 16;
    const __mmask16 live = live_of(k0, first_lanes(n));
    const __m512 f0 = _mm512_maskz_div_ps(live, _mm512_loadu_ps(hp + k0), _mm512_loadu_ps(hp_max + k0));
    const __m512 f1 = _mm512_maskz_div_ps(live, _mm512_max_ps(_mm512_loadu_ps(cd + k0), zero), _mm512_loadu_ps(cd_norm + k0));
    const __m512 f2 = _mm512_maskz_div_ps(live, _mm512_sub_ps(_mm512_loadu_ps(x + k0), c16), c32);
    const __m512 f3 = _mm512_maskz_div_ps(live, _mm512_sub_ps(_mm512_loadu_ps(y + k0), c16), c32);
    // 4 x 4 transposes per 128-bit block (u[m] block q: ally 4q + m), then of the blocks
    const __m512 t0 = _mm512_unpacklo_ps(f0, f1), t1 = _mm512_unpackhi_ps(f0, f1);
    const __m512 t2 = _mm512_unpacklo_ps(f2, f3), t3 = _mm512_unpackhi_ps(f2, f3);
    const __m512 u0 = _mm512_shuffle_ps(t0, t2, 0x44), u1 = _mm512_shuffle_ps(t0, t2, 0xEE);
    const __m512 u2 = _mm512_shuffle_ps(t1, t3, 0x44), u3 = _mm512_shuffle_ps(t1, t3, 0xEE);
    const __m512 v0 = _mm512_shuffle_f32x4(u0, u1, 0x44), v1 = _mm512_shuffle_f32x4(u2, u3, 0x44);
    const __m512 v2 = _mm512_shuffle_f32x4(u0, u1, 0xEE), v3 = _mm512_shuffle_f32x4(u2, u3, 0xEE);
    const __m512 out[4] = {_mm512_shuffle_f32x4(v0, v1, 0x88), _mm512_shuffle_f32x4(v0, v1, 0xDD), _mm512_shuffle_f32x4(v2, v3, 0x88),
                           _mm512_shuffle_f32x4(v2, v3, 0xDD)};
    for (int q = 0; q < 4 && 16 * q < 4 * n; ++q) _mm512_mask_storeu_ps(st + 4 * k0 + 16 * q, first_lanes(4 * n - 16 * q), out[q]);
  }
  // enemies: [hp / max, (x - 16) / 32, (y - 16) / 32], +0 where dead
  float* p = st + 4 * A;
  for (int k0 = 0; k0 < N; k0 += 16, p += 48) {
    const int n = N - k0 < 16 ? N - k0 : 16, u0 = A + k0;
    const __mmask16 live = live_of(u0, first_lanes(n));
    const __m512 f[3] = {_mm512_maskz_div_ps(live, _mm512_loadu_ps(hp + u0), _mm512_loadu_ps(hp_max + u0)),
                         _mm512_maskz_div_ps(live, _mm512_sub_ps(_mm512_loadu_ps(x + u0), c16), c32),
                         _mm512_maskz_div_ps(live, _mm512_sub_ps(_mm512_loadu_ps(y + u0), c16), c32)};
    for (int q = 0; q < 3 && 16 * q < 3 * n; ++q) {
      const __m512i idx = _mm512_load_si512(kRows3.enemy[q]);
      __m512 o = zero;
      for (int c = 0; c < 3; ++c) o = _mm512_mask_permutexvar_ps(o, kRows3.field[q][c], idx, f[c]);
      _mm512_mask_storeu_ps(p + 16 * q, first_lanes(3 * n - 16 * q), o);
    }
  }
}

int ally_rows5_avx512(int A, int i, int aw, const uint8_t* alive, const float* dist, const float* x, const float* y, float sight,
                      const float* hp, const int32_t* last, float* ob, int p0, int32_t* hot) {
  const __m512 one = _mm512_set1_ps(1.0f), z = _mm512_setzero_ps();
  const __m512 vx = _mm512_set1_ps(x[i]), vy = _mm512_set1_ps(y[i]), vsight = _mm512_set1_ps(sight);
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  float* p = ob + p0;
  int n_hot = 0;
  // 128-bit blocks (a0, b0, a1, b1) and (a2, b2, a3, b3) of a pair of vectors
  const __m512i lo = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 4, 5, 6, 7, 20, 21, 22, 23);
  const __m512i hi = _mm512_add_epi32(lo, _mm512_set1_epi32(8));
  for (int k0 = 0; k0 < A; k0 += 16) {
    const int n = A - k0 < 16 ? A - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 seen = in & _mm_test_epi8_mask(_mm_maskz_loadu_epi8(in, alive + k0), _mm_set1_epi8(-1)) &
                           _mm512_cmp_ps_mask(_mm512_maskz_loadu_ps(in, dist + k0), _mm512_set1_ps(9.0f), _CMP_LT_OQ);
    // the five fields of 16 allies (lead 1), +0 where unseen
    const __m512 f0 = _mm512_maskz_mov_ps(seen, one), f1 = _mm512_maskz_div_ps(seen, _mm512_maskz_loadu_ps(in, dist + k0), vsight);
    const __m512 f2 = _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_maskz_loadu_ps(in, x + k0), vx), vsight);
    const __m512 f3 = _mm512_maskz_div_ps(seen, _mm512_sub_ps(_mm512_maskz_loadu_ps(in, y + k0), vy), vsight);
    const __m512 f4 = _mm512_maskz_loadu_ps(seen, hp + k0);
    // transposed in 128-bit blocks: block q of u[m] is fields 0..3 of ally 4q + m, of v[m] field 4 and zeros
    const __m512 t0 = _mm512_unpacklo_ps(f0, f1), t1 = _mm512_unpackhi_ps(f0, f1);
    const __m512 t2 = _mm512_unpacklo_ps(f2, f3), t3 = _mm512_unpackhi_ps(f2, f3);
    const __m512 t4 = _mm512_unpacklo_ps(f4, z), t5 = _mm512_unpackhi_ps(f4, z);
    const __m512 u[4] = {_mm512_shuffle_ps(t0, t2, 0x44), _mm512_shuffle_ps(t0, t2, 0xEE), _mm512_shuffle_ps(t1, t3, 0x44),
                         _mm512_shuffle_ps(t1, t3, 0xEE)};
    const __m512 v[4] = {_mm512_shuffle_ps(t4, z, 0x44), _mm512_shuffle_ps(t4, z, 0xEE), _mm512_shuffle_ps(t5, z, 0x44),
                         _mm512_shuffle_ps(t5, z, 0xEE)};
    // ally l's 8 floats (its 5 fields, 3 zeros) as 256-bit half l / 4 % 2 of w[m][l / 8], m = l % 4
    __m256 row8[16];
    for (int m = 0; m < 4; ++m) {
      const __m512 w0 = _mm512_permutex2var_ps(u[m], lo, v[m]), w1 = _mm512_permutex2var_ps(u[m], hi, v[m]);
      row8[m] = _mm512_castps512_ps256(w0);
      row8[4 + m] = _mm512_extractf32x8_ps(w0, 1);
      row8[8 + m] = _mm512_castps512_ps256(w1);
      row8[12 + m] = _mm512_extractf32x8_ps(w1, 1);
    }
    // ally j's row: row j, less one past agent i
    for (int l = 0; l < n; ++l) {
      const int j = k0 + l;
      if (j != i) _mm256_storeu_ps(p + static_cast<size_t>(j - (j > i)) * aw, row8[l]);
    }
    // the last actions' one-hots (1 where seen, else +0) by a scatter after the rows, their
    // offsets in ally order onto the hot list
    const __m512i j = _mm512_add_epi32(_mm512_set1_epi32(k0), lane);
    const __m512i a = _mm512_maskz_loadu_epi32(in, last + k0);
    const __mmask16 act = in & _mm512_cmpneq_epi32_mask(j, _mm512_set1_epi32(i)) & _mm512_cmpge_epi32_mask(a, _mm512_setzero_si512());
    const __m512i slot = _mm512_mask_sub_epi32(j, _mm512_cmpgt_epi32_mask(j, _mm512_set1_epi32(i)), j, _mm512_set1_epi32(1));
    const __m512i off = _mm512_add_epi32(_mm512_add_epi32(_mm512_mullo_epi32(slot, _mm512_set1_epi32(aw)), a), _mm512_set1_epi32(p0 + 5));
    _mm512_mask_i32scatter_ps(ob, act, off, f0, 4);
    _mm512_storeu_si512(hot + n_hot, _mm512_maskz_compress_epi32(act, off));
    n_hot += std::popcount(static_cast<unsigned>(act));
  }
  return n_hot;
}

namespace {

// W: 0 other units by gathers, 2 / 3 / 8 by permutes of a 32 / 48 / 128-slot window from the row
// of the vector's first env (3: indices past 31 from the third register; 8: four register pairs
// chosen by index bits 5 and 6)
template <int W>
void decide_block16(const DecideBlockArgs& a) {
  const int n = a.n, U = a.U;
  const __m512i minus1 = _mm512_set1_epi32(-1), two = _mm512_set1_epi32(2), one = _mm512_set1_epi32(1);
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15), zi = _mm512_setzero_si512();
  const __m512 zero = _mm512_setzero_ps(), tiny = _mm512_set1_ps(1e-6f), arrive_d = _mm512_set1_ps(a.arrive);
  const __m512 slack = _mm512_set1_ps(a.range_slack);
  const int* alive4 = reinterpret_cast<const int*>(a.alive);  // byte gathers (4 bytes read, padded)
  const __m512 rad0 = _mm512_loadu_ps(a.radius), rad1 = _mm512_loadu_ps(a.radius + 16), rad2 = _mm512_loadu_ps(a.radius + 32);
  auto d2_of = [](__m512 dx, __m512 dy) { return _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx)); };
  constexpr int kRegs = W > 2 ? W : 2;
  auto pick = [](const __m512* w, __m512i idx) {  // lane l = window entry idx_l
    if (W == 8) {
      const __mmask16 b5 = _mm512_test_epi32_mask(idx, _mm512_set1_epi32(32)), b6 = _mm512_test_epi32_mask(idx, _mm512_set1_epi32(64));
      const __m512 lo = _mm512_mask_blend_ps(b5, _mm512_permutex2var_ps(w[0], idx, w[1]), _mm512_permutex2var_ps(w[2], idx, w[3]));
      const __m512 hi = _mm512_mask_blend_ps(b5, _mm512_permutex2var_ps(w[4], idx, w[5]), _mm512_permutex2var_ps(w[6], idx, w[7]));
      return _mm512_mask_blend_ps(b6, lo, hi);
    }
    const __m512 r = _mm512_permutex2var_ps(w[0], idx, w[1]);
    return W == 3 ? _mm512_mask_permutexvar_ps(r, _mm512_cmpgt_epi32_mask(idx, _mm512_set1_epi32(31)), idx, w[W == 3 ? 2 : 0]) : r;
  };
  const __m512 rad_all = _mm512_set1_ps(a.radius[0]);
  const __m512 rad[3] = {rad0, rad1, rad2};
  auto radius_of = [&](__m512i t, __mmask16 m) {
    if (W == 2 || W == 3) return pick(rad, t);  // units < 48
    return a.radius_uniform ? rad_all : _mm512_mask_i32gather_ps(zero, m, t, a.radius, 4);  // lanes off m: unused
  };
  for (int k0 = 0; k0 < n; k0 += 16) {
    const int base = k0 - a.slot_unit[k0];  // row of the first lane's env: the window's start
    const __mmask16 in = first_lanes(n - k0);
    const __mmask16 live = in & _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(a.alive + k0)), _mm_set1_epi8(-1));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(a.heal + k0), _mm256_set1_epi16(-1));
    if (live == 0) {
      _mm512_storeu_ps(a.mv_x + k0, zero);
      _mm512_storeu_ps(a.mv_y + k0, zero);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(a.fire + k0), _mm256_set1_epi16(-1));
      continue;
    }
    const __m512i ord = _mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(a.order + k0)));
    __m512i tgt = _mm512_cvtepi16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(a.target + k0)));
    const __m512i unit = _mm512_loadu_si512(a.slot_unit + k0);
    const __m512i row = _mm512_sub_epi32(_mm512_add_epi32(_mm512_set1_epi32(k0), lane), unit);  // (16) slot of unit 0
    const __m512i rel = _mm512_sub_epi32(row, _mm512_set1_epi32(base));                           // (16) its window index
    const __m512 x = _mm512_loadu_ps(a.x + k0), y = _mm512_loadu_ps(a.y + k0);
    // the window: 16 W slots of x, y, alive from base (W > 0)
    __m512 win_x[kRegs] = {}, win_y[kRegs] = {}, win_a[kRegs] = {};  // win_a: alive bytes as int lanes, in float registers for pick
    for (int q = 0; q < W; ++q) {
      win_x[q] = _mm512_loadu_ps(a.x + base + 16 * q);
      win_y[q] = _mm512_loadu_ps(a.y + base + 16 * q);
      win_a[q] = _mm512_castsi512_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(a.alive + base + 16 * q))));
    }
    // unit t of each lane's env (t a vector of units): x, y (under m; other lanes unspecified), alive as a mask under m
    auto x_of = [&](__m512i t, __mmask16 m) {
      return W ? pick(win_x, _mm512_add_epi32(rel, t)) : _mm512_mask_i32gather_ps(zero, m, _mm512_add_epi32(row, t), a.x, 4);
    };
    auto y_of = [&](__m512i t, __mmask16 m) {
      return W ? pick(win_y, _mm512_add_epi32(rel, t)) : _mm512_mask_i32gather_ps(zero, m, _mm512_add_epi32(row, t), a.y, 4);
    };
    auto alive_of = [&](__m512i t, __mmask16 m) -> __mmask16 {
      if (W) return _mm512_mask_test_epi32_mask(m, _mm512_castps_si512(pick(win_a, _mm512_add_epi32(rel, t))), _mm512_set1_epi32(0xFF));
      const __m512i b = _mm512_mask_i32gather_epi32(zi, m, _mm512_add_epi32(row, t), alive4, 1);
      return _mm512_mask_test_epi32_mask(m, b, _mm512_set1_epi32(0xFF));
    };
    const __mmask16 am = live & _mm512_cmpeq_epi32_mask(ord, _mm512_set1_epi32(a.order_attack_move));
    // acquire_target (enemies on attack-move, few allies): keep the target, else scan the allies
    if (a.scan_allies && am != 0) {
      const __m512i calm = _mm512_loadu_si512(a.calm + k0);
      const __m512i hb = _mm512_cvtepi16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(a.hit_by + k0)));
      const __m512i attacker = _mm512_mask_blend_epi32(_mm512_cmpgt_epi32_mask(_mm512_set1_epi32(a.respond_loops), calm), minus1, hb);
      const __m512 sight2 = _mm512_loadu_ps(a.sight2_rep + k0);
      const __mmask16 has = am & _mm512_cmpgt_epi32_mask(tgt, minus1);
      const __m512 d2 = d2_of(_mm512_sub_ps(x_of(tgt, has), x), _mm512_sub_ps(y_of(tgt, has), y));
      const __mmask16 seen = _mm512_cmp_ps_mask(d2, sight2, _CMP_LT_OQ) | _mm512_cmpeq_epi32_mask(tgt, attacker);
      __m512 reach;
      if (W) {  // slot_reach2_'s formula: (range_u + slack + r_u + r_t)^2, the same additions in order
        reach = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(_mm512_loadu_ps(a.range_rep + k0), slack), _mm512_loadu_ps(a.radius_rep + k0)),
                              radius_of(tgt, has));
        reach = _mm512_mul_ps(reach, reach);
      } else {
        reach = _mm512_mask_i32gather_ps(zero, has, _mm512_add_epi32(_mm512_mullo_epi32(unit, _mm512_set1_epi32(U)), tgt), a.reach2, 4);
      }
      const __mmask16 keep = alive_of(tgt, has) & seen & _mm512_cmp_ps_mask(d2, reach, _CMP_LE_OQ);
      const __mmask16 scan = am & static_cast<__mmask16>(~keep);
      if (scan != 0) {
        // allies v ascending, the scalar's strict update; non-candidates rank -1 (all are threats)
        __m512i best = minus1, best_rank = minus1;
        __m512 best_d2 = zero;
        for (int v = 0; v < a.A; ++v) {
          const __m512i vv = _mm512_set1_epi32(v);
          const __m512 vd2 = d2_of(_mm512_sub_ps(x_of(vv, scan), x), _mm512_sub_ps(y_of(vv, scan), y));
          const __mmask16 vseen = _mm512_cmp_ps_mask(vd2, sight2, _CMP_LT_OQ) | _mm512_cmpeq_epi32_mask(attacker, vv);
          const __mmask16 cand = alive_of(vv, scan) & vseen;
          const __m512 vreach = _mm512_loadu_ps(a.reach2_ally + static_cast<size_t>(v) * a.reach2_ally_stride + k0);
          const __mmask16 inr = _mm512_cmp_ps_mask(vd2, vreach, _CMP_LE_OQ);
          const __m512i rk = _mm512_mask_blend_epi32(cand, minus1, _mm512_mask_add_epi32(two, inr, two, one));
          const __mmask16 better = _mm512_cmpgt_epi32_mask(rk, best_rank) |
                                   (_mm512_cmpeq_epi32_mask(rk, best_rank) & _mm512_cmp_ps_mask(vd2, best_d2, _CMP_LT_OQ));
          best = _mm512_mask_mov_epi32(best, better, vv);
          best_rank = _mm512_mask_mov_epi32(best_rank, better, rk);
          best_d2 = _mm512_mask_mov_ps(best_d2, better, vd2);
        }
        tgt = _mm512_mask_mov_epi32(tgt, scan, best);
        _mm512_mask_cvtepi32_storeu_epi16(a.target + k0, scan, tgt);  // the scanned lanes' targets only
      }
    }
    // engage: attack-move with a target, or an attack order on a living target
    const __mmask16 am_t = am & _mm512_cmpgt_epi32_mask(tgt, minus1);
    const __mmask16 atk = live & _mm512_cmpeq_epi32_mask(ord, _mm512_set1_epi32(a.order_attack));
    const __mmask16 atk_live = alive_of(tgt, atk);
    const __mmask16 eng = am_t | atk_live;
    const __m512 tx = x_of(tgt, eng), ty = y_of(tgt, eng);
    // one point per lane: the target when engaging, else the goal (one square root for both)
    const __m512 wx = _mm512_mask_blend_ps(eng, _mm512_loadu_ps(a.goal_x + k0), tx);
    const __m512 wy = _mm512_mask_blend_ps(eng, _mm512_loadu_ps(a.goal_y + k0), ty);
    const __m512 wdx = _mm512_sub_ps(wx, x), wdy = _mm512_sub_ps(wy, y);
    const __m512 wd = _mm512_sqrt_ps(d2_of(wdx, wdy));
    const __m512 range = _mm512_loadu_ps(a.range_rep + k0);
    const __m512 edge = _mm512_sub_ps(_mm512_sub_ps(wd, _mm512_loadu_ps(a.radius_rep + k0)), radius_of(tgt, eng));
    const __mmask16 in_range = _mm512_cmp_ps_mask(edge, _mm512_add_ps(range, slack), _CMP_LE_OQ);
    const __mmask16 ready = _mm512_cmp_ps_mask(_mm512_loadu_ps(a.cooldown + k0), zero, _CMP_LE_OQ);
    const __m512i fire = _mm512_mask_blend_epi32(eng & in_range & ready, minus1, tgt);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(a.fire + k0), _mm512_cvtepi32_epi16(fire));
    // the goal: an attack-move without a target walks on unless within arrive, a move order
    // arrives when within its speed
    const __m512 speed = _mm512_loadu_ps(a.speed_rep + k0);
    const __mmask16 walk_goal = am & static_cast<__mmask16>(~am_t) & _mm512_cmp_ps_mask(wd, arrive_d, _CMP_GT_OQ);
    const __mmask16 mov = live & _mm512_cmpeq_epi32_mask(ord, _mm512_set1_epi32(a.order_move));
    const __mmask16 arrive = mov & _mm512_cmp_ps_mask(wd, speed, _CMP_LE_OQ);
    // walk_toward: into weapon range (edge - range), to the attack-move goal (its distance), a
    // move order's goal (speed)
    const __mmask16 walk_eng = eng & static_cast<__mmask16>(~in_range);
    __m512 max_step = _mm512_mask_blend_ps(walk_goal, speed, wd);
    max_step = _mm512_mask_blend_ps(walk_eng, max_step, _mm512_sub_ps(edge, range));
    const __mmask16 walk = walk_eng | walk_goal | (mov & static_cast<__mmask16>(~arrive));
    __m512 step = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(max_step, speed, _CMP_LT_OQ), speed, max_step);  // std::min(speed, max_step)
    const __mmask16 go = walk & _mm512_cmp_ps_mask(wd, tiny, _CMP_GT_OQ) & _mm512_cmp_ps_mask(step, zero, _CMP_GT_OQ);
    step = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(wd, step, _CMP_LT_OQ), step, wd);  // std::min(step, d)
    __m512 mx = _mm512_maskz_mul_ps(go, _mm512_div_ps(wdx, wd), step);
    __m512 my = _mm512_maskz_mul_ps(go, _mm512_div_ps(wdy, wd), step);
    mx = _mm512_mask_blend_ps(arrive, mx, wdx);  // an arriving move takes the rest of the way
    my = _mm512_mask_blend_ps(arrive, my, wdy);
    _mm512_storeu_ps(a.mv_x + k0, mx);
    _mm512_storeu_ps(a.mv_y + k0, my);
    // orders that end: a move that arrives, an attack whose target is gone (allies are Passive)
    _mm_mask_storeu_epi8(a.order + k0, arrive | (atk & static_cast<__mmask16>(~atk_live)), _mm_setzero_si128());
  }
}

}  // namespace

void decide_block_avx512(const DecideBlockArgs& a) {
  if (a.window == 8) decide_block16<8>(a);
  else if (a.window == 3) decide_block16<3>(a);
  else if (a.window == 2) decide_block16<2>(a);
  else decide_block16<0>(a);
}

void displace_avx512(int n, const float* mx, const float* my, const uint8_t* alive, const int32_t* ground, const int32_t* scene_off,
                     const float* clear_tab, const uint32_t* clear_rows, float map_max, float* x_rows, float* y_rows, uint16_t* rays) {
  const __m512 zero = _mm512_setzero_ps(), top = _mm512_set1_ps(map_max), one = _mm512_set1_ps(1.0f);
  const __m512i cell_max = _mm512_set1_epi32(static_cast<int>(map_max) - 1), zi = _mm512_setzero_si512();
  const __m512i bit0 = _mm512_set1_epi32(1), thirty_one = _mm512_set1_epi32(31);
  // the 64 clearance row words (scene, cj) in registers: a lane's word by permutes, not a gather
  const __m512i w0 = _mm512_loadu_si512(clear_rows), w1 = _mm512_loadu_si512(clear_rows + 16);
  const __m512i w2 = _mm512_loadu_si512(clear_rows + 32), w3 = _mm512_loadu_si512(clear_rows + 48);
  for (int u0 = 0; u0 < n; u0 += 16) {
    const __m512 dx = _mm512_loadu_ps(mx + u0), dy = _mm512_loadu_ps(my + u0);
    const __mmask16 in = first_lanes(n - u0);
    const __mmask16 still = _mm512_cmp_ps_mask(dx, zero, _CMP_EQ_OQ) & _mm512_cmp_ps_mask(dy, zero, _CMP_EQ_OQ);
    const __mmask16 move = in & static_cast<__mmask16>(~still) &
                           _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + u0)), _mm_set1_epi8(-1));
    rays[u0 / 16] = 0;
    if (move == 0) continue;
    float* px = x_rows + u0;
    float* py = y_rows + u0;
    const __m512 x = _mm512_loadu_ps(px), y = _mm512_loadu_ps(py);
    const __mmask16 gr = _mm512_mask_test_epi32_mask(move, _mm512_loadu_si512(ground + u0), _mm512_loadu_si512(ground + u0));
    const __m512i ci = _mm512_min_epi32(_mm512_max_epi32(_mm512_cvttps_epi32(x), zi), cell_max);
    const __m512i cj = _mm512_min_epi32(_mm512_max_epi32(_mm512_cvttps_epi32(y), zi), cell_max);
    const __m512i idx = _mm512_add_epi32(_mm512_add_epi32(_mm512_slli_epi32(cj, 5), ci), _mm512_loadu_si512(scene_off + u0));
    const __m512 len2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
    // moves shorter than 1 from a cell of clearance >= 1 need no ray (len2 < 1 <= fl(clear^2));
    // the other ground lanes test their gathered clearance
    const __m512i word = _mm512_srli_epi32(idx, 5);
    const __m512i row = _mm512_mask_blend_epi32(_mm512_test_epi32_mask(word, _mm512_set1_epi32(32)), _mm512_permutex2var_epi32(w0, word, w1),
                                                _mm512_permutex2var_epi32(w2, word, w3));
    const __mmask16 wide = _mm512_test_epi32_mask(_mm512_srlv_epi32(row, _mm512_and_si512(idx, thirty_one)), bit0);
    const __mmask16 check = gr & static_cast<__mmask16>(~(wide & _mm512_cmp_ps_mask(len2, one, _CMP_LT_OQ)));
    __mmask16 ray = 0;
    if (check) {
      const __m512 clear = _mm512_mask_i32gather_ps(zero, check, idx, clear_tab, 4);
      ray = check & static_cast<__mmask16>(~_mm512_cmp_ps_mask(len2, _mm512_mul_ps(clear, clear), _CMP_LT_OQ));
    }
    const __mmask16 free = move & static_cast<__mmask16>(~ray);
    // clamp_map's selects (v < 0 -> 0, v > max -> max, else v; keeps -0.0), masked stores
    __m512 nx = _mm512_add_ps(x, dx), ny = _mm512_add_ps(y, dy);
    nx = _mm512_mask_mov_ps(nx, _mm512_cmp_ps_mask(nx, zero, _CMP_LT_OQ), zero);
    nx = _mm512_mask_mov_ps(nx, _mm512_cmp_ps_mask(nx, top, _CMP_GT_OQ), top);
    ny = _mm512_mask_mov_ps(ny, _mm512_cmp_ps_mask(ny, zero, _CMP_LT_OQ), zero);
    ny = _mm512_mask_mov_ps(ny, _mm512_cmp_ps_mask(ny, top, _CMP_GT_OQ), top);
    _mm512_mask_storeu_ps(px, free, nx);
    _mm512_mask_storeu_ps(py, free, ny);
    rays[u0 / 16] = ray;
  }
}

void stream_row_avx512(float* dst, float* row, int n, bool clear) {
  const __m512 zero = _mm512_setzero_ps();
  int k = 0;
  // the parts of dst's first and last lines that the row shares with its neighbours: plain stores
  for (; k < n && (reinterpret_cast<uintptr_t>(dst + k) & 63u) != 0; ++k) dst[k] = row[k], row[k] = clear ? 0 : row[k];
  for (; k + 16 <= n; k += 16) {
    _mm512_stream_ps(dst + k, _mm512_loadu_ps(row + k));
    if (clear) _mm512_storeu_ps(row + k, zero);
  }
  for (; k < n; ++k) dst[k] = row[k], row[k] = clear ? 0 : row[k];
}

void graph_rows_avx512(int envs, int A, const uint32_t* bits, int32_t node0, int32_t off, int32_t* row_ptr, int32_t* col) {
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15), sixteen = _mm512_set1_epi32(16);
  for (int e = 0; e < envs; ++e) {
    // the env's nodes 0..15 and 16..31; a row's neighbours compressed to its first lanes
    const __m512i lo = _mm512_add_epi32(iota, _mm512_set1_epi32(node0 + e * A)), hi = _mm512_add_epi32(lo, sixteen);
    for (int i = 0; i < A; ++i) {
      const uint32_t b = bits[e * A + i];
      row_ptr[e * A + i] = off;
      const int n0 = std::popcount(b & 0xFFFFu);
      _mm512_mask_storeu_epi32(col + off, static_cast<__mmask16>((1u << n0) - 1u), _mm512_maskz_compress_epi32(static_cast<__mmask16>(b), lo));
      off += n0;
      if (A > 16) {
        const int n1 = std::popcount(b >> 16);
        _mm512_mask_storeu_epi32(col + off, static_cast<__mmask16>((1u << n1) - 1u),
                                 _mm512_maskz_compress_epi32(static_cast<__mmask16>(b >> 16), hi));
        off += n1;
      }
    }
  }
}

int unit_run_pairs_avx512(const UnitRunIn& r, int32_t* col, float* val) {
  const __m512 one = _mm512_set1_ps(1.0f), z = _mm512_setzero_ps();
  const __m512i lane = iota16(), zi = _mm512_setzero_si512();
  const __m512i pair = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1);
  const __m512i offs = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3, 4, 5, 6, 7);
  const int self = r.self < 0 ? 1 << 30 : r.self, sh = r.sh ? 1 : 0;
  int c = 0;
  for (int k0 = 0; k0 < r.n; k0 += 16) {
    const int n = r.n - k0 < 16 ? r.n - k0 : 16;
    const __mmask16 in = first_lanes(n);
    const __mmask16 me = self >= k0 && self < k0 + 16 ? static_cast<__mmask16>(1u << (self - k0)) : 0;
    const __mmask16 seen = in & ~me & _mm_test_epi8_mask(_mm_maskz_loadu_epi8(in, r.alive + k0), _mm_set1_epi8(-1)) &
                           _mm512_cmp_ps_mask(_mm512_maskz_loadu_ps(in, r.dist + k0), _mm512_set1_ps(r.sight), _CMP_LT_OQ);
    // the unit's 8 lanes: the five fields, shield, type's 1, last action's 1 (+0 where absent or unseen)
    const __m512 f0 = r.lead ? _mm512_maskz_cvtepi32_ps(seen, _mm512_cvtepu8_epi32(_mm_maskz_loadu_epi8(in, r.lead + k0)))
                             : _mm512_maskz_mov_ps(seen, one);
    const __m512 f1 = _mm512_maskz_loadu_ps(seen, r.dn + k0), f2 = _mm512_maskz_loadu_ps(seen, r.dxn + k0);
    const __m512 f3 = _mm512_maskz_loadu_ps(seen, r.dyn + k0), f4 = _mm512_maskz_loadu_ps(seen, r.hp + k0);
    const __m512 f5 = sh ? _mm512_maskz_loadu_ps(seen, r.sh + k0) : z;
    const __m512 f6 = r.utb ? _mm512_maskz_mov_ps(seen, one) : z;
    const __m512i a = r.last ? _mm512_maskz_loadu_epi32(in, r.last + k0) : _mm512_set1_epi32(-1);
    const __m512 f7 = _mm512_maskz_mov_ps(seen & _mm512_cmpge_epi32_mask(a, zi), one);
    // columns: unit j's block at col0 + (j - (j > self)) w, its type's 1 at + 5 + sh + type, its last action's at + 5 + sh + utb + last
    const __m512i j = _mm512_add_epi32(_mm512_set1_epi32(k0), lane);
    const __m512i slot = _mm512_mask_sub_epi32(j, _mm512_cmpgt_epi32_mask(j, _mm512_set1_epi32(self)), j, _mm512_set1_epi32(1));
    const __m512i base = _mm512_add_epi32(_mm512_mullo_epi32(slot, _mm512_set1_epi32(r.w)), _mm512_set1_epi32(r.col0));
    const __m512i ty = r.utb ? _mm512_cvtepu8_epi32(_mm_maskz_loadu_epi8(in, r.type + k0)) : zi;
    const __m512i c6 = _mm512_add_epi32(base, _mm512_add_epi32(ty, _mm512_set1_epi32(5 + sh)));
    const __m512i c7 = _mm512_add_epi32(base, _mm512_add_epi32(a, _mm512_set1_epi32(5 + sh + r.utb)));
    // units 2p and 2p + 1 in one vector, in unit order
    const __m512 f[8] = {f0, f1, f2, f3, f4, f5, f6, f7};
    __m512 P[8];
    units_to_pairs(f, P);
    for (int p = 0; 2 * p < n; ++p) {
      const __m512i idx = _mm512_add_epi32(pair, _mm512_set1_epi32(2 * p));
      __m512i cols = _mm512_add_epi32(_mm512_permutexvar_epi32(idx, base), offs);
      cols = _mm512_mask_permutexvar_epi32(cols, 0x4040, idx, c6);
      cols = _mm512_mask_permutexvar_epi32(cols, 0x8080, idx, c7);
      c = append_nonzeros(0xFFFF, P[p], cols, col, val, c);
    }
  }
  return c;
}

}  // namespace matgat::combat
