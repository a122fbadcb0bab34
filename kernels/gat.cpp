// Graph attention: projection through linear_forward, the fused per-row aggregation and its
// backward dispatched on active_simd() to the AVX-512 / AVX2 kernels or the reference.
#include "kernels/gat.h"

#include <vector>

#include "core/cpu.h"
#include "core/error.h"
#include "kernels/dense.h"
#include "kernels/gat_simd.h"
#include "kernels/ref/gat_ref.h"

namespace matgat {

void gat_project_forward(float* wh, float* s_l, float* s_r, const float* h, const float* W, const float* a_l,
                         const float* a_r, int32_t N, int32_t Cin, int32_t H, int32_t F, int32_t r0, int32_t r1) {
  linear_forward(wh, h, W, nullptr, N, Cin, H * F, r0, r1);
  gat_project_scores(s_l, s_r, wh, a_l, a_r, H, F, r0, r1);
}

void gat_project_scores(float* s_l, float* s_r, const float* wh, const float* a_l, const float* a_r, int32_t H,
                        int32_t F, int32_t r0, int32_t r1) {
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

namespace detail {

namespace {

[[noreturn]] void throw_not_env_aligned(int32_t r0, int32_t r1, int32_t i, const char* what, int32_t j) {
  throw Error(cat("gat_aggregate_backward: rows [", r0, ", ", r1, ") are not a union of env blocks: row ", i, " has ",
                  what, " ", j, " outside [", r0, ", ", r1,
                  ") (the one-pass backward needs env-aligned ranges of a block-diagonal graph)"));
}

// row e's columns col[rp[e], rp[e+1]) (sorted) inside [b, r1), else the throw; returns hi grown
// to past the last of them. Arrays and bounds by value, the throw out of line: a capturing lambda
// kept its captures and the row's values on the stack (~45 instructions a row, E32 A27 sight ~3%
// of the fused call).
inline int32_t reach(const int32_t* rp, const int32_t* col, int32_t e, int32_t b, int32_t r0, int32_t r1, int32_t hi,
                     const char* what) {
  const int32_t p0 = rp[e], p1 = rp[e + 1];
  if (p1 == p0) return hi;
  const int32_t lo = col[p0], last = col[p1 - 1];
  if (lo < b || last >= r1) [[unlikely]]
    throw_not_env_aligned(r0, r1, e, what, lo < b ? lo : last);
  return last + 1 > hi ? last + 1 : hi;
}

}  // namespace

namespace {

// grow [b, hi) until every row in it has its neighbours (g) and its in-edge sources (gt) in it;
// throws naming the first row with an edge out of [r0, r1)
int32_t next_block_checked(const CsrView& g, const CsrTransposeView& gt, int32_t b, int32_t r0, int32_t r1) {
  int32_t hi = b + 1;
  for (int32_t e = b; e < hi; ++e) {
    hi = reach(g.row_ptr, g.col_idx, e, b, r0, r1, hi, "neighbour");
    hi = reach(gt.view.row_ptr, gt.view.col_idx, e, b, r0, r1, hi, "an in-edge from");
  }
  return hi;
}

}  // namespace

int32_t gat_next_block(const CsrView& g, const CsrTransposeView& gt, int32_t b, int32_t r0, int32_t r1) {
  // [b, hi) grown under g alone: if no edge leaves it and it has as many in-edges (gt) as
  // out-edges (g), none comes from outside, so it is closed under gt too and is the block the
  // checked walk finds, from half its loads (no gt columns read); else that walk grows or throws
  const int32_t* rp = g.row_ptr;
  const int32_t* col = g.col_idx;
  int32_t hi = b + 1, p0 = rp[b];
  for (int32_t e = b; e < hi; ++e) {
    const int32_t p1 = rp[e + 1];
    if (p1 != p0) {
      const int32_t lo = col[p0], last = col[p1 - 1];
      if (lo < b || last >= r1) [[unlikely]]
        return next_block_checked(g, gt, b, r0, r1);
      hi = last + 1 > hi ? last + 1 : hi;
    }
    p0 = p1;
  }
  if (gt.view.row_ptr[hi] - gt.view.row_ptr[b] != rp[hi] - rp[b]) [[unlikely]]
    return next_block_checked(g, gt, b, r0, r1);
  return hi;
}

float* gat_block_spill(int which, int64_t n) {
  thread_local std::vector<float> spill[2];
  std::vector<float>& v = spill[which];
  if (int64_t(v.size()) < n) v.resize(size_t(n));
  return v.data();
}

}  // namespace detail

void gat_aggregate_backward(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                            const float* wh, const float* s_l, const float* s_r, const float* a_l, const float* a_r,
                            const CsrView& g, const CsrTransposeView& gt, int32_t H, int32_t F, GatHeads heads,
                            int32_t r0, int32_t r1, Dx dx_mode) {
  const bool mean = heads == GatHeads::Mean, set = dx_mode == Dx::Set;
  switch (active_simd()) {
    case SimdLevel::Avx512:
      return detail::gat_aggregate_backward_avx512(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, H, F,
                                                   mean, r0, r1, set);
    case SimdLevel::Avx2:
      return detail::gat_aggregate_backward_avx2(dwh, da_l, da_r, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, H, F,
                                                 mean, r0, r1, set);
    case SimdLevel::Scalar:
      break;
  }
  // the reference: the range checked as the SIMD paths do, then the composed phases with
  // per-thread (nnz, H) / (N, H) scratch
  for (int32_t b = r0; b < r1;) b = detail::gat_next_block(g, gt, b, r0, r1);
  if (r0 >= r1) return;
  float* dpre = detail::gat_block_spill(0, int64_t(g.row_ptr[r1]) * H);
  float* ds_l = detail::gat_block_spill(1, int64_t(r1) * H);
  ref::gat_aggregate_backward(dwh, da_l, da_r, dpre, ds_l, dout, alpha, wh, s_l, s_r, a_l, a_r, g, gt, H, F, mean,
                              r0, r1, set, kGatNegativeSlope);
}

}  // namespace matgat
