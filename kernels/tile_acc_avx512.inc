// Register-tile helpers shared by the fp32 and the bf16 linear files (linear_avx512.cpp,
// linear_bf16_avx512.cpp), included inside each file's anonymous namespace after its kLanes:
// the accumulators of a masked register tile (R rows x NV vectors of 16 fp32, the last vector
// masked by `last`) set from c (accumulate), from the bias, or to zero, and stored back; and a
// 16 x 16 transpose in registers. Always inlined, with the loops unrolled by pragma, so the
// accumulators stay in registers (GCC 12 otherwise keeps them on the stack: session 24).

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

// r (16 rows of 16) transposed in place: 32-bit, 64-bit, then two 128-bit lane interleaving stages
__attribute__((always_inline)) inline void transpose16_in_registers(__m512 (&r)[16]) {
  __m512 t[16];
  for (int i = 0; i < 16; i += 2) t[i] = _mm512_unpacklo_ps(r[i], r[i + 1]), t[i + 1] = _mm512_unpackhi_ps(r[i], r[i + 1]);
  for (int i = 0; i < 16; i += 4) {
    r[i] = _mm512_shuffle_ps(t[i], t[i + 2], 0x44), r[i + 1] = _mm512_shuffle_ps(t[i], t[i + 2], 0xEE);
    r[i + 2] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0x44), r[i + 3] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0xEE);
  }
  for (int h = 0; h < 16; h += 8)
    for (int i = 0; i < 4; ++i) {
      t[h + i] = _mm512_shuffle_f32x4(r[h + i], r[h + i + 4], 0x88);
      t[h + i + 4] = _mm512_shuffle_f32x4(r[h + i], r[h + i + 4], 0xDD);
    }
  for (int i = 0; i < 8; ++i) {
    r[i] = _mm512_shuffle_f32x4(t[i], t[i + 8], 0x88);
    r[i + 8] = _mm512_shuffle_f32x4(t[i], t[i + 8], 0xDD);
  }
}
