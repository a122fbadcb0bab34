// The roofline's AVX2 probes (roofline_probe_impl.inc): fp32 FMA throughput (12 independent
// accumulator chains) and the read bandwidth of a cache-resident buffer.
#include <immintrin.h>

#include <cstdint>

#include "kernels/simd_math_avx2.h"

namespace matgat {
namespace {

#include "kernels/vec_avx2.inc"  // the kernels' vector vocabulary
#include "bench/roofline_probe_impl.inc"

}  // namespace

float fma_probe_avx2(int64_t iters) { return fma_probe<12>(iters); }
float read_probe_avx2(const float* a, const float* b, int64_t n, int reps) { return read_probe(a, b, n, reps); }

}  // namespace matgat
