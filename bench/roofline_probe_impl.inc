// The roofline's probes, written once over the kernels' vector vocabulary (kernels/vec_avx2.inc,
// vec_avx512.inc), included before this file inside the including file's anonymous namespace.

// The lanes of acc[0, n) summed (horizontal sum through memory: GCC 12 warns falsely inside
// _mm512_reduce_add_ps, PR 105593).
float sum_all(V* acc, int n) {
  V s = acc[0];
  for (int i = 1; i < n; ++i) s = vadd(s, acc[i]);
  alignas(64) float out[kW];
  vstore(out, s);
  float t = 0;
  for (float v : out) t += v;
  return t;
}

// fp32 FMA throughput: Chains independent accumulator chains (enough to hide the FMA latency).
template <int Chains>
float fma_probe(int64_t iters) {
  V acc[Chains];
  for (int i = 0; i < Chains; ++i) acc[i] = vset1(0.001f * static_cast<float>(i));
  const V a = vset1(0.999999f), b = vset1(1e-7f);
  for (int64_t it = 0; it < iters; ++it)
    for (int i = 0; i < Chains; ++i) acc[i] = vfma(acc[i], a, b);
  return sum_all(acc, Chains);
}

// Sums a[0, n) and b[0, n) (n a multiple of 128) reps times: two streams, 8 add chains each, so
// the loads and not the adds' latency bound it (the loop is unrolled even at -O2).
float read_probe(const float* a, const float* b, int64_t n, int reps) {
  constexpr int kPer = 128 / kW;  // vectors of each stream per step
  V acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = vzero();
  for (int r = 0; r < reps; ++r)
    for (int64_t k = 0; k < n; k += 128) {
#pragma GCC unroll 16
      for (int i = 0; i < kPer; ++i) {
        acc[i % 8] = vadd(acc[i % 8], vload(a + k + kW * i));
        acc[8 + i % 8] = vadd(acc[8 + i % 8], vload(b + k + kW * i));
      }
    }
  return sum_all(acc, 16);
}
