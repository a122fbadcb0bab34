// The roofline's bf16 probe: vdpbf16ps throughput (AVX512-BF16), the ceiling of the bf16 linear
// kernels (kernels/linear_bf16_avx512.cpp). Each instruction adds 16 lanes x 2 products into fp32
// accumulators; 16 independent chains hide its latency (6 cycles at 2 a cycle on Zen 5 needs 12).
// Called only where core/cpu.h avx512_bf16_available() holds.
#include <immintrin.h>

#include <cstdint>

namespace matgat {

float bf16_probe_avx512(int64_t iters) {
  constexpr int kChains = 16;
  __m512 acc[kChains];
#pragma GCC unroll 16
  for (int i = 0; i < kChains; ++i) acc[i] = _mm512_set1_ps(0.001f * static_cast<float>(i));
  // bf16 pairs (1.0, 2^-10): products small enough that no accumulator overflows
  const __m512bh a = (__m512bh)_mm512_set1_epi32(0x3f803f80), b = (__m512bh)_mm512_set1_epi32(0x3a803a80);
  for (int64_t it = 0; it < iters; ++it) {
#pragma GCC unroll 16
    for (int i = 0; i < kChains; ++i) acc[i] = _mm512_dpbf16_ps(acc[i], a, b);
  }
  __m512 s = acc[0];
#pragma GCC unroll 16
  for (int i = 1; i < kChains; ++i) s = _mm512_add_ps(s, acc[i]);
  alignas(64) float out[16];
  _mm512_store_ps(out, s);
  float t = 0;
  for (float v : out) t += v;
  return t;
}

}  // namespace matgat
