// AVX-512 separation pass over 16 envs (combat_simd.h); the AVX2 path is CombatSim::separation_envs (8 envs, same results).
#include <immintrin.h>

#include <bit>
#include <cstdint>
#include <limits>

#include "vecenv/combat/combat_simd.h"

namespace matgat::combat {
namespace {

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

// enemy_rows5_avx512's interleave: float l of output vector q is field (16q + l) % 5 of enemy (16q + l) / 5
struct Rows5 {
  alignas(64) int32_t enemy[5][16];
  __mmask16 field[5][5];
};
constexpr Rows5 make_rows5() {
  Rows5 t{};
  for (int q = 0; q < 5; ++q)
    for (int l = 0; l < 16; ++l) {
      t.enemy[q][l] = (16 * q + l) / 5;
      t.field[q][(16 * q + l) % 5] = static_cast<__mmask16>(t.field[q][(16 * q + l) % 5] | (1u << l));
    }
  return t;
}
constexpr Rows5 kRows5 = make_rows5();

}  // namespace

void separation_envs_avx512(int envs, int U, const float* x_rows, const float* y_rows, const uint8_t* alive,
                            const SepPair* pairs, int n_pairs, float* mx, float* my) {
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
  __mmask16 touched = 0;
  // the pairs of one unit i are consecutive (row-major): i's position and pushes stay in
  // registers over its partners j, which are read and updated in memory
  for (int q = 0; q < n_pairs;) {
    const int i = pairs[q].i;
    const __m512 xi = x[i], yi = y[i];
    __m512 pxi = px[i], pyi = py[i];
    for (; q < n_pairs && pairs[q].i == i; ++q) {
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

void enemy_scan_avx512(int A, int N, int Npad, const float* ux, const float* uy, const uint8_t* alive, const int32_t* healer,
                       const int16_t* heal, const float* sight2, const int32_t* scan, const int32_t* att,
                       const float* reach2, const int32_t* hit_by, int16_t* target) {
  const __m512i minus1 = _mm512_set1_epi32(-1), two = _mm512_set1_epi32(2), one = _mm512_set1_epi32(1);
  for (int k0 = 0; k0 < N; k0 += 16) {
    const __mmask16 need = _mm512_test_epi32_mask(_mm512_loadu_si512(scan + k0), _mm512_loadu_si512(scan + k0));
    if (need == 0) continue;
    const __m512 ex = _mm512_loadu_ps(ux + A + k0), ey = _mm512_loadu_ps(uy + A + k0);
    const __m512 vs2 = _mm512_loadu_ps(sight2 + k0);
    const __m512i vatt = _mm512_loadu_si512(att + k0);
    __m512i best = minus1, best_rank = minus1;
    __m512 best_d2 = _mm512_setzero_ps();
    for (int v = 0; v < A; ++v) {
      if (!alive[v]) continue;
      const bool threat = healer[v] ? heal[v] >= 0 : true;
      const __m512 dx = _mm512_sub_ps(_mm512_set1_ps(ux[v]), ex), dy = _mm512_sub_ps(_mm512_set1_ps(uy[v]), ey);
      const __m512 d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
      const __mmask16 seen = _mm512_cmp_ps_mask(d2, vs2, _CMP_LT_OQ) | _mm512_cmpeq_epi32_mask(vatt, _mm512_set1_epi32(v));
      const __m512i hb = _mm512_loadu_si512(hit_by + static_cast<size_t>(v) * Npad + k0);
      const __mmask16 cand = seen & _mm512_test_epi32_mask(hb, hb);
      const __mmask16 inr = _mm512_cmp_ps_mask(d2, _mm512_loadu_ps(reach2 + static_cast<size_t>(v) * Npad + k0), _CMP_LE_OQ);
      // rank = 2 * threat + in range for candidates, -1 otherwise
      const __m512i base = threat ? two : _mm512_setzero_si512();
      const __m512i rk = _mm512_mask_blend_epi32(cand, minus1, _mm512_mask_add_epi32(base, inr, base, one));
      // the strict update: a higher rank, or the same rank and a smaller d2 (ties keep the lower slot)
      const __mmask16 better = _mm512_cmpgt_epi32_mask(rk, best_rank) |
                               (_mm512_cmpeq_epi32_mask(rk, best_rank) & _mm512_cmp_ps_mask(d2, best_d2, _CMP_LT_OQ));
      best = _mm512_mask_mov_epi32(best, better, _mm512_set1_epi32(v));
      best_rank = _mm512_mask_mov_epi32(best_rank, better, rk);
      best_d2 = _mm512_mask_mov_ps(best_d2, better, d2);
    }
    alignas(64) int32_t lanes[16];
    _mm512_store_si512(lanes, best);
    for (unsigned bits = need; bits; bits &= bits - 1) {
      const int l = std::countr_zero(bits);
      target[k0 + l] = static_cast<int16_t>(lanes[l]);
    }
  }
}

void agent_geometry_avx512(int A, int U, const float* x, const float* y, float sight, float* dist, float* dist_n, float* dx_n,
                           float* dy_n) {
  const __m512 vsight = _mm512_set1_ps(sight);
  for (int i = 0; i < A; ++i) {
    const size_t row = static_cast<size_t>(i) * U;
    const __m512 vx = _mm512_set1_ps(x[i]), vy = _mm512_set1_ps(y[i]);
    for (int u = 0; u < U; u += 16) {
      const __m512 dx = _mm512_sub_ps(_mm512_loadu_ps(x + u), vx), dy = _mm512_sub_ps(_mm512_loadu_ps(y + u), vy);
      const __m512 dd = _mm512_sqrt_ps(_mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx)));
      _mm512_storeu_ps(dist + row + u, dd);
      _mm512_storeu_ps(dist_n + row + u, _mm512_div_ps(dd, vsight));
      _mm512_storeu_ps(dx_n + row + u, _mm512_div_ps(dx, vsight));
      _mm512_storeu_ps(dy_n + row + u, _mm512_div_ps(dy, vsight));
    }
  }
}

void enemy_rows5_avx512(int N, const uint8_t* av, const uint8_t* alive, const float* dist, const float* dist_n,
                        const float* dx_n, const float* dy_n, const float* hp, float* p) {
  for (int k0 = 0; k0 < N; k0 += 16, p += 80) {
    const int n = N - k0 < 16 ? N - k0 : 16;
    const __mmask16 in = static_cast<__mmask16>(n == 16 ? 0xFFFFu : (1u << n) - 1u);
    const __mmask16 seen = in & _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(alive + k0)), _mm_set1_epi8(-1)) &
                           _mm512_cmp_ps_mask(_mm512_loadu_ps(dist + k0), _mm512_set1_ps(9.0f), _CMP_LT_OQ);
    // the five fields of 16 enemies, +0 where unseen
    const __m512 f[5] = {
        _mm512_maskz_mov_ps(seen, _mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(av + k0))))),
        _mm512_maskz_loadu_ps(seen, dist_n + k0), _mm512_maskz_loadu_ps(seen, dx_n + k0), _mm512_maskz_loadu_ps(seen, dy_n + k0),
        _mm512_maskz_loadu_ps(seen, hp + k0)};
    // interleaved by permutes into 5 n floats
    for (int q = 0; q < 5 && 16 * q < 5 * n; ++q) {
      const __m512i idx = _mm512_load_si512(kRows5.enemy[q]);
      __m512 out = _mm512_setzero_ps();
      for (int c = 0; c < 5; ++c) out = _mm512_mask_permutexvar_ps(out, kRows5.field[q][c], idx, f[c]);
      const int left = 5 * n - 16 * q;
      _mm512_mask_storeu_ps(p + 16 * q, static_cast<__mmask16>(left >= 16 ? 0xFFFFu : (1u << left) - 1u), out);
    }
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

}  // namespace matgat::combat
