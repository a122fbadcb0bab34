// The accumulators of a masked register tile (R rows x NV vectors of 16 fp32, the last vector
// masked by `last`): set from c (accumulate), from the bias, or to zero, and stored back. Shared by
// the fp32 and the bf16 linear tiles (linear_avx512.cpp, linear_bf16_avx512.cpp), included inside
// each file's anonymous namespace after its kLanes. Always inlined, with the loops unrolled by
// pragma, so the accumulators stay in registers (GCC 12 otherwise keeps them on the stack:
// session 24).

template <int R, int NV>
__attribute__((always_inline)) inline void tile_acc_init(__m512 (&acc)[R][NV], const float* c, int64_t ldc,
                                                         bool accumulate, const float* bias, __mmask16 last) {
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) {
      const __mmask16 m = v == NV - 1 ? last : __mmask16(0xFFFF);
      acc[r][v] = accumulate ? _mm512_maskz_loadu_ps(m, c + r * ldc + v * kLanes)
                             : (bias ? _mm512_maskz_loadu_ps(m, bias + v * kLanes) : _mm512_setzero_ps());
    }
}

template <int R, int NV>
__attribute__((always_inline)) inline void tile_acc_store(float* c, int64_t ldc, const __m512 (&acc)[R][NV],
                                                          __mmask16 last) {
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 4
    for (int v = 0; v < NV; ++v)
      _mm512_mask_storeu_ps(c + r * ldc + v * kLanes, v == NV - 1 ? last : __mmask16(0xFFFF), acc[r][v]);
}
