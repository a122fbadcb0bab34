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

}  // namespace matgat::detail
