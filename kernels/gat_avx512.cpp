// AVX-512 instantiation of the fused GAT kernels (gat_simd_impl.inc); the model's shapes
// (H·F = 64, H = 1 or 4, concatenated) take the row tiles of gat_tiles_avx512.inc (backward_rows:
// H = 4; H = 1 the wide form with Wh prefetch) and, for the one-pass backward, its column sweep
// (one_pass_columns). No Eigen, no
// shared inline/template code: everything ISA-compiled here is in an anonymous namespace.
#include <immintrin.h>
#include <math.h>

#include "kernels/gat.h"
#include "kernels/gat_simd.h"

namespace matgat::detail {
namespace {

constexpr float kSlope = kGatNegativeSlope;
#include "kernels/vec_avx512.inc"
#include "kernels/gat_simd_impl.inc"
#include "kernels/gat_tiles_avx512.inc"

// calls fn.template operator()<VPF>() when the tiled kernels take (H, F, heads)
template <typename Fn>
bool with_tile_shape(int32_t H, int32_t F, bool mean_heads, Fn&& fn) {
  switch (tile512::tile_vpf(H, F, mean_heads)) {
    case 4: fn.template operator()<4>(); return true;
    case 1: fn.template operator()<1>(); return true;
    default: return false;
  }
}

// gat_simd_impl.inc's phases for this ISA
void rows_phase(float* dpre, float* ds_l, const float* dout, const float* alpha, const float* wh, const float* s_l,
                const float* s_r, const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1,
                Base base) {
  switch (tile512::tile_vpf(H, F, mean_heads)) {
    case 1: return tile512::backward_rows<1>(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, r0, r1, base);
    case 4:  // H = 1: the wide form's per-edge sums, prefetching Wh rows 32 nodes ahead
      return aggregate_backward_rows_wide<4, 4, tile512::kPrefetchNodes>(dpre, ds_l, dout, alpha, wh, s_l, s_r, g,
                                                                         r0, r1, base);
    default: break;
  }
  aggregate_backward_rows(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1, base);
}

template <bool Set>
void cols_phase(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha, const float* dpre,
                const float* ds_l, const float* wh, const float* a_l, const float* a_r, const CsrTransposeView& gt,
                int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1, Base base) {
  if (with_tile_shape(H, F, mean_heads, [&]<int VPF>() {
        tile512::backward_cols<VPF, Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, r0, r1, base);
      }))
    return;
  aggregate_backward_cols<Set>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1,
                               base);
}

}  // namespace

void gat_aggregate_forward_avx512(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                                  const CsrView& g, int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  if (with_tile_shape(H, F, mean_heads,
                      [&]<int VPF>() { tile512::forward<VPF>(out, alpha, wh, s_l, s_r, g, r0, r1); }))
    return;
  aggregate_forward(out, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1);
}
void gat_aggregate_backward_rows_avx512(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                        const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                        int32_t H, int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  rows_phase(dpre, ds_l, dout, alpha, wh, s_l, s_r, g, H, F, mean_heads, r0, r1, Base{});
}
void gat_aggregate_backward_cols_avx512(float* dwh, float* da_l, float* da_r, const float* dout,
                                        const float* alpha, const float* dpre, const float* ds_l, const float* wh,
                                        const float* a_l, const float* a_r, const CsrTransposeView& gt, int32_t H,
                                        int32_t F, bool mean_heads, int32_t r0, int32_t r1) {
  cols_phase<false>(dwh, da_l, da_r, dout, alpha, dpre, ds_l, wh, a_l, a_r, gt, H, F, mean_heads, r0, r1, Base{});
}
void gat_aggregate_backward_avx512(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                   const float* wh, const float* s_l, const float* s_r, const float* a_l,
                                   const float* a_r, const CsrView& g, const CsrTransposeView& gt, int32_t H,
                                   int32_t F, bool mean_heads, int32_t r0, int32_t r1, bool set) {
  if (with_tile_shape(H, F, mean_heads, [&]<int VPF>() {
        if (set) tile512::one_pass_columns<VPF, true>(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, r0, r1);
        else tile512::one_pass_columns<VPF, false>(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, r0, r1);
      }))
    return;
  one_pass_backward(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, H, F, mean_heads, r0, r1, set);
}

}  // namespace matgat::detail
