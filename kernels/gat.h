// Graph attention (GAT, Veličković et al. 2018; MAT-GAT eqs 7-8) over a CsrView, forward and
// backward, as phases the caller separates with a barrier (a row's aggregation reads Wh of
// neighbours another thread may own):
//
//   forward:   gat_project_forward  (rows)  Wh = h·W, s_l = a_l·Wh, s_r = a_r·Wh per head
//              ── barrier ──
//              gat_aggregate_forward (rows) fused per row: e_ij = LeakyReLU(s_l[i] + s_r[j], 0.2),
//                                           alpha = softmax_j(e_i·), out_i = Σ_j alpha_ij Wh_j
//   backward:  gat_aggregate_backward (env blocks of [r0, r1))  dWh, da_l, da_r in one pass:
//              per env block, the row phase (dpre per edge, ds_l per node, in stack tiles)
//              then the column phase over the block's rows of Gᵀ while they are in L1;
//              then linear_backward(dh, dW, nullptr, dWh, h, W, ...) for dh and dW.
//              Or, for ranges that are not unions of env blocks, the two phases apart:
//              gat_aggregate_backward_rows (rows of G)   dpre (edge), ds_l
//              ── barrier ──
//              gat_aggregate_backward_cols (rows of Gᵀ)  dWh (complete), da_l, da_r
//
// Shapes: N nodes, Cin input width, H heads of width F. h (N, Cin), W (Cin, H·F) row-major
// (head h = columns [h·F, (h+1)·F)), a_l, a_r (H, F), Wh (N, H·F), s_l, s_r (N, H),
// alpha (nnz, H), out (N, H·F) for Concat or (N, F) for Mean (average over heads).
// Empty rows give out_i = 0. Every node's row range [r0, r1) is owned by one thread; backward
// over the transposed CSR is row-owned too, so nothing depends on the thread count and nothing
// is atomic. Parameter gradients (da_l, da_r) receive the contribution of rows [r0, r1).
// The fused aggregation dispatches on active_simd() (AVX-512 / AVX2 / the reference).
#pragma once

#include <cstdint>

#include "kernels/csr.h"
#include "kernels/dx.h"

namespace matgat {

enum class GatHeads { Concat = 0, Mean = 1 };
constexpr float kGatNegativeSlope = 0.2f;  // GAT paper / PyG GATConv default

// wh (N, H·F), s_l (N, H), s_r (N, H); h (N, Cin), W (Cin, H·F), a_l (H, F), a_r (H, F).
void gat_project_forward(float* wh, float* s_l, float* s_r, const float* h, const float* W,
                         const float* a_l, const float* a_r, int32_t N, int32_t Cin, int32_t H, int32_t F,
                         int32_t r0, int32_t r1);
// Its second half, for a Wh from elsewhere (the model's bf16 update): s_l = a_l·Wh_i and
// s_r = a_r·Wh_i per head over rows [r0, r1). s_l, s_r (N, H); wh (N, H·F).
void gat_project_scores(float* s_l, float* s_r, const float* wh, const float* a_l, const float* a_r, int32_t H,
                        int32_t F, int32_t r0, int32_t r1);

// out (N, H·F) or (N, F); alpha (nnz, H) cache; wh, s_l, s_r from gat_project_forward.
void gat_aggregate_forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r,
                           const CsrView& g, int32_t H, int32_t F, GatHeads heads, int32_t r0, int32_t r1);

// Row phase of backward. dpre (nnz, H): gradient w.r.t. the pre-LeakyReLU score of each edge;
// ds_l (N, H) written (not accumulated: it is an internal cache). dout like out.
void gat_aggregate_backward_rows(float* dpre, float* ds_l, const float* dout, const float* alpha,
                                 const float* wh, const float* s_l, const float* s_r, const CsrView& g,
                                 int32_t H, int32_t F, GatHeads heads, int32_t r0, int32_t r1);

// The whole aggregation backward over rows [r0, r1) in one pass, for a range that is a union of
// env blocks: every edge with an end in [r0, r1) has both ends there (a block-diagonal batch's
// env-aligned row ranges; the model's shards). The range is split into the smallest such
// blocks (an env, or less where an env's graph falls apart), and each block runs the row phase
// into stack tiles (dpre (block nnz, H), ds_l (block rows, H); blocks over kGatBlockTile edge-
// heads go through a per-thread heap buffer, grown on first need; the reference level uses it
// for the whole range) and then the column phase reading them back: the results are bitwise those of gat_aggregate_backward_rows
// then gat_aggregate_backward_cols over [r0, r1), except AVX-512's H = 1, F = 64 and H = 4, F = 16
// concatenated blocks of <= 32 nodes, run on dense tiles (sessions 17, 19, 24: within 1e-5 of them).
// At every level an env's bits depend on its contents only: not on the range split, the thread
// count, the envs it is joined with, or where it sits in the batch (the same envs at any row
// offset give the same dwh, da_l, da_r; session 26). dwh (N, H·F) rows [r0, r1): Dx::Add
// accumulates, Dx::Set writes them (bitwise Add onto zero; dwh not read); da_l, da_r (H, F)
// accumulate. g and gt are the graph and its transpose (csr_transpose). Throws matgat::Error
// naming the row if [r0, r1) is not a union of blocks (outputs then unspecified).
constexpr int32_t kGatBlockTile = 16384;  // floats of a block's dpre stack tile (64 nodes² x 4 heads)
void gat_aggregate_backward(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                            const float* wh, const float* s_l, const float* s_r, const float* a_l, const float* a_r,
                            const CsrView& g, const CsrTransposeView& gt, int32_t H, int32_t F, GatHeads heads,
                            int32_t r0, int32_t r1, Dx dx_mode = Dx::Add);

// Column phase over the transposed CSR gt (rows [r0, r1) of gt = source nodes j):
// dwh_j += Σ_{i: j∈N(i)} alpha_ij·g_i + ds_l[j]·a_l + ds_r[j]·a_r, where ds_r[j] = Σ_i dpre_ij;
// da_l += ds_l[j]·Wh_j, da_r += ds_r[j]·Wh_j (rows [r0, r1)). dwh (N, H·F), da_l, da_r (H, F).
void gat_aggregate_backward_cols(float* dwh, float* da_l, float* da_r, const float* dout, const float* alpha,
                                 const float* dpre, const float* ds_l, const float* wh, const float* a_l,
                                 const float* a_r, const CsrTransposeView& gt, int32_t H, int32_t F,
                                 GatHeads heads, int32_t r0, int32_t r1);

}  // namespace matgat
