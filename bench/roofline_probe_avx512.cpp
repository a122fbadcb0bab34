// The roofline's AVX-512 probes (roofline_probe_impl.inc): fp32 FMA throughput (16 independent
// accumulator chains hide the FMA latency) and the read bandwidth of a cache-resident buffer.
#include <immintrin.h>

#include <cstdint>

namespace matgat {
namespace {

using V = __m512;
constexpr int kW = 16;
inline V vzero() { return _mm512_setzero_ps(); }
inline V vset1(float x) { return _mm512_set1_ps(x); }
inline V vadd(V a, V b) { return _mm512_add_ps(a, b); }
inline V vfma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
inline V vloadu(const float* p) { return _mm512_loadu_ps(p); }
inline void vstore(float* p, V v) { _mm512_store_ps(p, v); }
#include "bench/roofline_probe_impl.inc"

}  // namespace

float fma_probe_avx512(int64_t iters) { return fma_probe<16>(iters); }
float read_probe_avx512(const float* a, const float* b, int64_t n, int reps) { return read_probe(a, b, n, reps); }

}  // namespace matgat
