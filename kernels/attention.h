// Multi-head scaled dot-product attention over already-projected q, k, v (the model owns the
// q/k/v/out projections, via linear_forward). Layout: q (B, L, C), k (B, L, C), v (B, L, C),
// out (B, L, C), C = H·D, head h uses columns [h·D, (h+1)·D). Scale 1/√D.
// causal: query i attends to keys j <= i (MAT's decoder self-attention, and MAT's cross form,
// where q comes from the encoder output and k, v from the decoder stream: the same kernel with
// q from a different buffer). Rows of work are whole batch elements [b0, b1): each thread owns
// its b's, so results never depend on the thread count. No allocation; backward accumulates
// (Dx::Add) or writes (Dx::Set).
#pragma once

#include <cstdint>

#include "kernels/dx.h"

namespace matgat {

// out (B, L, C); att (B, H, L, L) probabilities cache (zeros above the diagonal when causal).
void attention_forward(float* out, float* att, const float* q, const float* k, const float* v,
                       int32_t B, int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1);
// dq, dk, dv (B, L, C) += ... (Dx::Add) or = ... (Dx::Set: the rows of samples [b0, b1) written
// without being read, no zero fill needed before the call; bitwise Add onto zeros); any of them
// may be nullptr (skipped). On AVX-512 a Set call whose range writes more than 8 MB of
// gradients, with 64-byte aligned dq, dk, dv and C a multiple of 16, streams them past the caches
// (non-temporal stores); the model's 256-row chunks stay far below that.
void attention_backward(float* dq, float* dk, float* dv, const float* dout, const float* att,
                        const float* q, const float* k, const float* v,
                        int32_t B, int32_t L, int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1,
                        Dx dx_mode = Dx::Add);

// H = 4 heads of D = 16 (C = 64) with q, k, v, out (and dout, dq, dk, dv) in the head-interleaved
// column order: column 4d + h holds feature d of head h (natural column 16h + d; see
// attention_il_column). That order is a permutation of the q/k/v projections' output columns and
// of the output projection's input rows, so it leaves a model's function unchanged, and the
// AVX-512 kernel then skips permuting every row in and out. att is (B, L, L, 4) here: att[b][i][j][h]
// (the kernel's own (key, head) order, so it is neither permuted out nor back in; as many floats as
// attention_forward's (B, 4, L, L)). L <= 64. Results are bitwise those of attention_forward /
// attention_backward on the rows (and att) permuted back to the natural order (other SIMD levels:
// per sample through permuted stack copies).
void attention_forward_il(float* out, float* att, const float* q, const float* k, const float* v, int32_t B,
                          int32_t L, bool causal, int32_t b0, int32_t b1);
void attention_backward_il(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                           const float* k, const float* v, int32_t B, int32_t L, bool causal, int32_t b0, int32_t b1,
                           Dx dx_mode = Dx::Add);
// attention_decode_step for H = 4, D = 16 with q_i, the caches and out_i in the interleaved column
// order; equals attention_decode_step on the rows permuted back to float rounding (the dots'
// sums in another order). L <= 64.
void attention_decode_step_il(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t B,
                              int32_t L, int32_t i, int32_t b0, int32_t b1);
// the interleaved column of natural column c = 16h + d (H = 4, D = 16)
constexpr int32_t attention_il_column(int32_t c) { return 4 * (c % 16) + c / 16; }

// Incremental decode step for autoregressive decoding: the query of position i (q_i (B, C))
// against cached keys/values of positions 0..i (k_cache, v_cache (B, L, C); the caller has
// already written row i). out_i (B, C). Online softmax, O(i·C) per call, no scratch; equals row
// i of attention_forward(causal = true) to float rounding.
void attention_decode_step(float* out_i, const float* q_i, const float* k_cache, const float* v_cache,
                           int32_t B, int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1);

}  // namespace matgat
