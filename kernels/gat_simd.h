// Internal: the ISA-specific fused GAT kernels (gat_avx2.cpp, gat_avx512.cpp), chosen in gat.cpp.
// Same arguments and meaning as the public functions in kernels/gat.h, mean_heads for GatHeads::Mean.
#pragma once

#include <cstdint>

#include "kernels/csr.h"

namespace matgat::detail {

void gat_aggregate_forward_avx2(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1);
void gat_aggregate_forward_avx512(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                  const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1);
void gat_aggregate_backward_rows_avx2(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                      const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                      int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1);
void gat_aggregate_backward_rows_avx512(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                        const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                        int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1);
void gat_aggregate_backward_cols_avx2(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                      const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                      const float* a_r, const CsrTransposeView& gt, int32_t H, int32_t F,
                                      bool mean_heads, int32_t r0, int32_t r1);
void gat_aggregate_backward_cols_avx512(float* dwh, float* da_l, float* da_r, const float* dout,
                                        const float* alpha, const float* dpre, const float* ds_l, const float* wh,
                                        const float* a_l, const float* a_r, const CsrTransposeView& gt, int32_t H,
                                        int32_t F, bool mean_heads, int32_t r0, int32_t r1);

// The one-pass backward (gat.h's gat_aggregate_backward), mean_heads for GatHeads::Mean, set for
// Dx::Set.
void gat_aggregate_backward_avx2(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                 const float* wh, const float* s_l, const float* s_r, const float* a_l,
                                 const float* a_r, const CsrView& g, const CsrTransposeView& gt, int32_t H, int32_t F,
                                 bool mean_heads, int32_t r0, int32_t r1, bool set);
void gat_aggregate_backward_avx512(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                   const float* wh, const float* s_l, const float* s_r, const float* a_l,
                                   const float* a_r, const CsrView& g, const CsrTransposeView& gt, int32_t H,
                                   int32_t F, bool mean_heads, int32_t r0, int32_t r1, bool set);

// Shared by both ISAs (compiled for the baseline in gat.cpp, not inline):
// the end e of the smallest range [b, e) from b whose edges (in g and in gt) stay inside it;
// throws matgat::Error naming the row when an edge leaves [r0, r1)
int32_t gat_next_block(const CsrView& g, const CsrTransposeView& gt, int32_t b, int32_t r0, int32_t r1);
// a per-thread buffer of at least n floats (which = 0: dpre, 1: ds_l), for blocks over the tiles
float* gat_block_spill(int which, int64_t n);

}  // namespace matgat::detail
