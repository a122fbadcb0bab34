// AVX-512 instantiation of the fused GAT kernels (gat_simd_impl.inc). No Eigen, no shared
// inline/template code: everything ISA-compiled here is in an anonymous namespace.
#include <immintrin.h>
#include <math.h>

#include "kernels/gat.h"
#include "kernels/gat_simd.h"

namespace matgat::detail {
namespace {

constexpr float kSlope = kGatNegativeSlope;
#include "kernels/vec_avx512.inc"
#include "kernels/gat_simd_impl.inc"

}  // namespace

void gat_aggregate_forward_avx512(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                  const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_rows_avx512(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                        const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                        int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_cols_avx512(float* dwh, float* da_l, float* da_r, const float* dout,
                                        const float* alpha, const float* dpre, const float* ds_l, const float* wh,
                                        const float* a_l, const float* a_r, const CsrTransposeView& gt, int32_t H,
                                        int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  aggregate_backward_cols(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1);
}

}  // namespace matgat::detail
