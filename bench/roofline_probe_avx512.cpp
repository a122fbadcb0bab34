// The roofline's AVX-512 probes (roofline_probe_impl.inc): fp32 FMA throughput (16 independent
// accumulator chains hide the FMA latency) and the read bandwidth of a cache-resident buffer.
#include <immintrin.h>

#include <cstdint>

namespace matgat {
namespace {

#include "kernels/vec_avx512.inc"  // the kernels' vector vocabulary
#include "bench/roofline_probe_impl.inc"

}  // namespace

float fma_probe_avx512(int64_t iters) { return fma_probe<16>(iters); }
float read_probe_avx512(const float* a, const float* b, int64_t n, int reps) { return read_probe(a, b, n, reps); }

}  // namespace matgat
