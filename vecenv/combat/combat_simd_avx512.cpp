// AVX-512 separation pair pass (combat_simd.h); the AVX2 path is CombatSim::separation_envs (lane = env, same results).
#include <immintrin.h>

#include <bit>
#include <cmath>
#include <cstdint>

#include "vecenv/combat/combat_simd.h"

namespace matgat::combat {

void separation_pairs_avx512(int U, const float* x, const float* y, const float* sep, const float* key,
                             const uint8_t* alive, const uint8_t* layer, float* px, float* py) {
  const __m512 one = _mm512_set1_ps(1.0f), half = _mm512_set1_ps(0.5f), tiny = _mm512_set1_ps(1e-6f);
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  alignas(64) float lane_nx[16], lane_ny[16], lane_push[16];  // (16) the pushes of one chunk
  for (int i = 0; i < U; ++i) {
    if (!alive[i]) continue;
    const __m512 vx = _mm512_set1_ps(x[i]), vy = _mm512_set1_ps(y[i]), vs = _mm512_set1_ps(sep[i]);
    const __m512 vk = _mm512_set1_ps(static_cast<float>(layer[i]));
    float pxi = px[i], pyi = py[i];
    // 16 partners j > i at a time: same layer, alive, overlapping; the push of every lane in SIMD
    for (int j0 = (i + 1) & ~15; j0 < U; j0 += 16) {
      const __m512 R = _mm512_add_ps(vs, _mm512_loadu_ps(sep + j0));
      const __m512 dx = _mm512_sub_ps(_mm512_loadu_ps(x + j0), vx);
      const __m512 dy = _mm512_sub_ps(_mm512_loadu_ps(y + j0), vy);
      __mmask16 m = _mm512_cmp_ps_mask(_mm512_abs_ps(dx), R, _CMP_LT_OQ) & _mm512_cmp_ps_mask(_mm512_abs_ps(dy), R, _CMP_LT_OQ) &
                    _mm512_cmp_ps_mask(_mm512_loadu_ps(key + j0), vk, _CMP_EQ_OQ);
      if (j0 <= i) m &= _mm512_cmpgt_epi32_mask(_mm512_add_epi32(_mm512_set1_epi32(j0), lane), _mm512_set1_epi32(i));
      const __m512 d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
      m &= _mm512_cmp_ps_mask(d2, _mm512_mul_ps(R, R), _CMP_LT_OQ);
      if (m == 0) continue;
      const __m512 d = _mm512_sqrt_ps(d2);
      const __mmask16 far = _mm512_cmp_ps_mask(d, tiny, _CMP_GT_OQ);
      const __m512 nx = _mm512_mask_div_ps(one, far, dx, d);
      const __m512 ny = _mm512_maskz_div_ps(far, dy, d);
      const __m512 push = _mm512_mul_ps(_mm512_sub_ps(R, d), half);
      // partners j get +n * push (one lane each); i sums -n * push over its partners in j order
      _mm512_mask_storeu_ps(px + j0, m, _mm512_fmadd_ps(nx, push, _mm512_loadu_ps(px + j0)));
      _mm512_mask_storeu_ps(py + j0, m, _mm512_fmadd_ps(ny, push, _mm512_loadu_ps(py + j0)));
      _mm512_store_ps(lane_nx, nx);
      _mm512_store_ps(lane_ny, ny);
      _mm512_store_ps(lane_push, push);
      for (unsigned bits = m; bits; bits &= bits - 1) {
        const int k = std::countr_zero(bits);
        pxi = std::fma(-lane_nx[k], lane_push[k], pxi);
        pyi = std::fma(-lane_ny[k], lane_push[k], pyi);
      }
    }
    px[i] = pxi;
    py[i] = pyi;
  }
}

}  // namespace matgat::combat
