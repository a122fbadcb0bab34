// Run-time-dispatched attention paths (kernels/attention.cpp picks one). Same contracts as
// kernels/attention.h; the AVX-512 path takes sequences of L <= 64 and head widths D <= 64, the
// AVX2 tile the shapes attention_avx2_tile_shape accepts.
#pragma once

#include <cstdint>

namespace matgat::detail {

constexpr int32_t kAttnMaxL = 64;  // longest sequence (agents per env) of the register-tile path
constexpr int32_t kAttnMaxD = 64;  // widest head of the register-tile path

// cols_il: H = 4, D = 16 with the rows in attention_forward_il's interleaved column order
void attention_forward_avx512(float* out, float* att, const float* q, const float* k, const float* v, int32_t B,
                              int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1,
                              bool cols_il = false);
void attention_backward_avx512(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                               const float* k, const float* v, int32_t B, int32_t L, int32_t H, int32_t D,
                               bool causal, int32_t b0, int32_t b1, bool set, bool cols_il = false);
// the AVX2 register-tile path (kernels/attention_avx2.cpp) takes this shape: L <= kAttnMaxL and
// heads of whole 8-lane vectors, H <= 4, C = H·D <= kAttnMaxD
bool attention_avx2_tile_shape(int32_t L, int32_t H, int32_t D);
void attention_forward_avx2(float* out, float* att, const float* q, const float* k, const float* v, int32_t L,
                            int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1);
void attention_backward_avx2(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                             const float* k, const float* v, int32_t L, int32_t H, int32_t D, bool causal, int32_t b0,
                             int32_t b1);
// attention_decode_step on AVX2 (kernels/attention_avx2.cpp) for positions i < kAttnMaxL and head
// widths D of whole 8-lane vectors up to kAttnMaxD, any H
bool attention_decode_avx2_shape(int32_t i, int32_t D);
void attention_decode_step_avx2(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t L,
                                int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1);
// attention_decode_step for L <= kAttnMaxL, D <= kAttnMaxD (kernels/attention_decode_avx512.cpp)
void attention_decode_step_avx512(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                                  int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1);

// attention_decode_step_il (H = 4, D = 16, interleaved columns) for L <= kAttnMaxL
void attention_decode_step_il_avx512(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                                     int32_t L, int32_t i, int32_t b0, int32_t b1);

}  // namespace matgat::detail
