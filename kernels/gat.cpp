// Graph attention: projection through linear_forward, the fused per-row aggregation and its
// backward dispatched on active_simd() to the AVX-512 / AVX2 kernels or the reference.
#include "kernels/gat.h"

#include "core/cpu.h"
#include "kernels/dense.h"
#include "kernels/gat_simd.h"
#include "kernels/ref/gat_ref.h"

namespace matgat {

void gat_project_forward(float* wh, float* s_l, float* s_r, const float* h, const float* W, const float* a_l,
                         const float* a_r, int32_t N, int32_t Cin, int32_t H, int32_t F, int32_t r0, int32_t r1) {
  linear_forward(wh, h, W, nullptr, N, Cin, H * F, r0, r1);
  ref::gat_scores(s_l, s_r, wh, a_l, a_r, H, F, r0, r1);
}

void gat_aggregate_forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                           const CsrView& g, int32_t H, int32_t F, GatHeads heads, int32_t r0, int32_t r1) {
  const bool mean = heads == GatHeads::Mean;
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::gat_aggregate_forward_avx512(out, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1);
    case SimdLevel::Avx2:
      return detail::gat_aggregate_forward_avx2(out, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1);
    case SimdLevel::Scalar:
      break;
  }
  ref::gat_aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1, kGatNegativeSlope);
}

void gat_aggregate_backward_rows(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh,
                                 const float* s_l, const float* s_r, const CsrView& g, int32_t H, int32_t F,
                                 GatHeads heads, int32_t r0, int32_t r1) {
  const bool mean = heads == GatHeads::Mean;
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::gat_aggregate_backward_rows_avx512(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1);
    case SimdLevel::Avx2:
      return detail::gat_aggregate_backward_rows_avx2(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1);
    case SimdLevel::Scalar:
      break;
  }
  ref::gat_aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean, r0, r1, kGatNegativeSlope);
}

void gat_aggregate_backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                 const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                 const float* a_r, const CsrTransposeView& gt, int32_t H, int32_t F, GatHeads heads,
                                 int32_t r0, int32_t r1) {
  const bool mean = heads == GatHeads::Mean;
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::gat_aggregate_backward_cols_avx512(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H,
                                                        F, mean, r0, r1);
    case SimdLevel::Avx2:
      return detail::gat_aggregate_backward_cols_avx2(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F,
                                                      mean, r0, r1);
    case SimdLevel::Scalar:
      break;
  }
  ref::gat_aggregate_backward_cols(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean, r0, r1);
}

}  // namespace matgat
