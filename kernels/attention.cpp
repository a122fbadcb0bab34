// Multi-head attention at L = A <= 64 agents: the reference loops at the baseline ISA.
#include "kernels/attention.h"

#include "kernels/ref/attention_ref.h"

namespace matgat {

void attention_forward(float* out, float* att, const float* q, const float* k, const float* v, int32_t B, int32_t L,
                       int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1) {
  ref::attention_forward(out, att, q, k, v, B, L, H, D, causal, b0, b1);
}
void attention_backward(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                        const float* k, const float* v, int32_t B, int32_t L, int32_t H, int32_t D, bool causal,
                        int32_t b0, int32_t b1) {
  ref::attention_backward(dq, dk, dv, dout, att, q, k, v, B, L, H, D, causal, b0, b1);
}
void attention_decode_step(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t B,
                           int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  ref::attention_decode_step(out_i, q_i, k_cache, v_cache, B, L, H, D, i, b0, b1);
}

}  // namespace matgat
