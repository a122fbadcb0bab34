// The roofline's AVX2 probes: fp32 FMA throughput (12 independent accumulator chains) and the read
// bandwidth of a cache-resident buffer.
#include <immintrin.h>

#include <cstdint>

namespace matgat {
namespace {

// The lanes of acc[0, n) summed.
float sum_all(__m256* acc, int n) {
  __m256 s = acc[0];
  for (int i = 1; i < n; ++i) s = _mm256_add_ps(s, acc[i]);
  alignas(32) float out[8];
  _mm256_store_ps(out, s);
  float t = 0;
  for (float v : out) t += v;
  return t;
}

}  // namespace

float fma_probe_avx2(int64_t iters) {
  __m256 acc[12];
  for (int i = 0; i < 12; ++i) acc[i] = _mm256_set1_ps(0.001f * static_cast<float>(i));
  const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
  for (int64_t it = 0; it < iters; ++it)
    for (int i = 0; i < 12; ++i) acc[i] = _mm256_fmadd_ps(acc[i], a, b);
  return sum_all(acc, 12);
}

// Sums a[0, n) and b[0, n) (n a multiple of 128) reps times: two streams, 8 add chains each.
float read_probe_avx2(const float* a, const float* b, int64_t n, int reps) {
  __m256 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm256_setzero_ps();
  for (int r = 0; r < reps; ++r)
    for (int64_t k = 0; k < n; k += 128) {
#pragma GCC unroll 16
      for (int i = 0; i < 16; ++i) {
        acc[i % 8] = _mm256_add_ps(acc[i % 8], _mm256_loadu_ps(a + k + 8 * i));
        acc[8 + i % 8] = _mm256_add_ps(acc[8 + i % 8], _mm256_loadu_ps(b + k + 8 * i));
      }
    }
  return sum_all(acc, 16);
}

}  // namespace matgat
