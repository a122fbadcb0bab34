// The roofline's AVX-512 probes: fp32 FMA throughput (16 independent accumulator chains hide the
// FMA latency) and the read bandwidth of a cache-resident buffer.
#include <immintrin.h>

#include <cstdint>

namespace matgat {
namespace {

// The lanes of acc[0, n) summed (horizontal sum through memory: GCC 12 warns falsely inside
// _mm512_reduce_add_ps, PR 105593).
float sum_all(__m512* acc, int n) {
  __m512 s = acc[0];
  for (int i = 1; i < n; ++i) s = _mm512_add_ps(s, acc[i]);
  alignas(64) float out[16];
  _mm512_store_ps(out, s);
  float t = 0;
  for (float v : out) t += v;
  return t;
}

}  // namespace

float fma_probe_avx512(int64_t iters) {
  __m512 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm512_set1_ps(0.001f * static_cast<float>(i));
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (int64_t it = 0; it < iters; ++it)
    for (int i = 0; i < 16; ++i) acc[i] = _mm512_fmadd_ps(acc[i], a, b);
  return sum_all(acc, 16);
}

// Sums a[0, n) and b[0, n) (n a multiple of 128) reps times: two streams, 8 add chains each, so
// the loads and not the adds' latency bound it (the loop is unrolled even at -O2).
float read_probe_avx512(const float* a, const float* b, int64_t n, int reps) {
  __m512 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm512_setzero_ps();
  for (int r = 0; r < reps; ++r)
    for (int64_t k = 0; k < n; k += 128) {
#pragma GCC unroll 8
      for (int i = 0; i < 8; ++i) {
        acc[i] = _mm512_add_ps(acc[i], _mm512_loadu_ps(a + k + 16 * i));
        acc[8 + i] = _mm512_add_ps(acc[8 + i], _mm512_loadu_ps(b + k + 16 * i));
      }
    }
  return sum_all(acc, 16);
}

}  // namespace matgat
