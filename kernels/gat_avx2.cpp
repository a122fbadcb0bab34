// AVX2 + FMA instantiation of the fused GAT kernels (gat_simd_impl.inc); the model's shapes
// (H·F = 64, H = 1 or 4, concatenated) take the row tiles of gat_tiles_avx2.inc.
#include <immintrin.h>
#include <math.h>

#include "kernels/gat.h"
#include "kernels/gat_simd.h"
#include "kernels/simd_math_avx2.h"

namespace matgat::detail {
namespace {

constexpr float kSlope = kGatNegativeSlope;
#include "kernels/vec_avx2.inc"
#include "kernels/gat_simd_impl.inc"
#include "kernels/gat_tiles_avx2.inc"

// calls fn.template operator()<VPF>() when the tiled kernels take (H, F, heads)
template <typename Fn>
bool with_tile_shape(int32_t H, int32_t F, bool mean_heads, Fn&& fn) {
  switch (tile_vpf(H, F, mean_heads)) {
    case 8: fn.template operator()<8>(); return true;
    case 2: fn.template operator()<2>(); return true;
    default: return false;
  }
}

// gat_simd_impl.inc's phases for this ISA
void rows_phase(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh, const float* s_l,
                const float* s_r, const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1,
                Base base) {
  if (with_tile_shape(H, F, mean_heads, [&]<int VPF>() {
        tile_backward_rows<VPF>(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, r0, r1, base);
      }))
    return;
  aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1, base);
}

template <bool Set>
void cols_phase(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* dpre,
                const float* ds_l, const float* wh, const float* a_l, const float* a_r, const CsrTransposeView& gt,
                int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1, Base base) {
  if (with_tile_shape(H, F, mean_heads, [&]<int VPF>() {
        tile_backward_cols<VPF, Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, r0, r1, base);
      }))
    return;
  aggregate_backward_cols<Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1,
                               base);
}

}  // namespace

void gat_aggregate_forward_avx2(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  if (with_tile_shape(H, F, mean_heads, [&]<int VPF>() { tile_forward<VPF>(out, alpha, wh, s_l, s_r, g, r0, r1); }))
    return;
  aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_rows_avx2(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                      const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                      int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  rows_phase(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1, Base{});
}
void gat_aggregate_backward_cols_avx2(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                      const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                      const float* a_r, const CsrTransposeView& gt, int32_t H, int32_t F,
                                      bool mean_heads, int32_t r0, int32_t r1) {
  cols_phase<false>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1, Base{});
}
void gat_aggregate_backward_avx2(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                 const float* wh, const float* s_l, const float* s_r, const float* a_l,
                                 const float* a_r, const CsrView& g, const CsrTransposeView& gt, int32_t H, int32_t F,
                                 bool mean_heads, int32_t r0, int32_t r1, bool set) {
  one_pass_backward(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, H, F, mean_heads, r0, r1, set);
}

}  // namespace matgat::detail
