// Dense layers over raw float buffers (row-major), forward and backward.
//
// Contract (DESIGN.md "Kernels"): outputs first, then caches, inputs, weights, shape, and the
// row range [r0, r1) the calling thread owns. No allocation, no threads, no logging, no globals.
// Backward ACCUMULATES (+=) into every gradient it writes (input and parameter gradients alike);
// the caller zeroes them - except an input gradient passed with Dx::Set (kernels/dx.h), overwritten.
// Input-gradient rows are owned by [r0, r1); parameter gradients receive
// the contribution of rows [r0, r1) only, so a thread-count-independent result needs a partition
// of rows that does not depend on the thread count (fixed chunks into per-chunk gradient buffers
// reduced in chunk order), or one call over [0, M).
// Every op has a plain reference in kernels/ref/dense_ref.h (templated; tests use double).
#pragma once

#include <cstdint>

#include "kernels/dx.h"

namespace matgat {

// y = x·W + b.  y (M, N), x (M, K), W (K, N) row-major "in x out", b (N) or nullptr.
// Eigen GEMM over row-major Maps, blocked by rows so activations stay in L2.
void linear_forward(float* y, const float* x, const float* W, const float* b,
                    int32_t M, int32_t K, int32_t N, int32_t r0, int32_t r1);
// dx += dy·Wᵀ (dx may be nullptr: skipped); dW += xᵀ·dy over rows [r0,r1); db += Σ dy (db may be nullptr).
// dx (M, K), dW (K, N), db (N), dy (M, N), x (M, K), W (K, N).
void linear_backward(float* dx, float* dW, float* db, const float* dy, const float* x, const float* W,
                     int32_t M, int32_t K, int32_t N, int32_t r0, int32_t r1, Dx dx_mode = Dx::Add);

// Linear in bf16 (AVX512-BF16 only: core/cpu.h avx512_bf16_available(); elsewhere, and for K or N
// over kLinearBf16MaxDim, each entry point throws Error saying why). The inputs x, dy and W are
// rounded to bf16 (nearest even) and their products summed in fp32 (vdpbf16ps), so each output is
// within ~4e-3·Σ|a·b| of the exact product (2^-9 per rounded input; measured median 2.3e-3 relative
// at the model's shapes, fp32 1.2e-7); db is summed in fp32. W is used packed, once per weight
// update: pairs of bf16 in uint32 words (kernels/linear_bf16_avx512.cpp). Same contract as linear_*
// otherwise; results depend on r0 (dW pairs rows from r0), not on how [r0, r1) was reached.
constexpr int32_t kLinearBf16MaxDim = 128;
// words of the forward's packed W: (⌈K/2⌉, ⌈N/16⌉·16) and of the backward's packed Wᵀ: (⌈N/2⌉, ⌈K/16⌉·16)
int64_t linear_bf16_packed_words(int32_t K, int32_t N);
int64_t linear_bf16_packed_t_words(int32_t K, int32_t N);
// Wp = W (K, N) packed for linear_forward_bf16; Wtp = the same W packed for linear_backward_bf16
void linear_bf16_pack(uint32_t* Wp, const float* W, int32_t K, int32_t N);
void linear_bf16_pack_t(uint32_t* Wtp, const float* W, int32_t K, int32_t N);
// y = x·W + b over rows [r0, r1): y (M, N), x (M, K), Wp packed W, b (N) or nullptr
void linear_forward_bf16(float* y, const float* x, const uint32_t* Wp, const float* b, int32_t M, int32_t K,
                         int32_t N, int32_t r0, int32_t r1);
// dx (+)= dy·Wᵀ, dW += xᵀ·dy, db += Σ dy over rows [r0, r1); dx, dW, db may each be nullptr.
// Wtp packed Wᵀ (linear_bf16_pack_t; unused when dx is nullptr)
void linear_backward_bf16(float* dx, float* dW, float* db, const float* dy, const float* x, const uint32_t* Wtp,
                          int32_t M, int32_t K, int32_t N, int32_t r0, int32_t r1, Dx dx_mode = Dx::Add);

// LayerNorm over the last dim, eps = 1e-5 (PyTorch nn.LayerNorm default), biased variance.
// y (M, C), mean (M), rstd (M) caches, x (M, C), gamma (C), beta (C).
constexpr float kLayerNormEps = 1e-5f;
void layernorm_forward(float* y, float* mean, float* rstd, const float* x, const float* gamma,
                       const float* beta, int32_t M, int32_t C, int32_t r0, int32_t r1);
// dx += rstd·(dy·γ − mean(dy·γ) − x̂·mean(dy·γ·x̂)), dgamma += Σ dy·x̂, dbeta += Σ dy over rows
// [r0, r1). Any of dx, dgamma, dbeta may be nullptr: that gradient is not computed (dx == nullptr
// for a layer whose input needs no gradient, e.g. the observation layernorm).
// AVX-512 / AVX2 paths chosen at run time (core/cpu.h); reference in kernels/ref/dense_ref.h.
void layernorm_backward(float* dx, float* dgamma, float* dbeta, const float* dy, const float* x,
                        const float* mean, const float* rstd, const float* gamma,
                        int32_t M, int32_t C, int32_t r0, int32_t r1, Dx dx_mode = Dx::Add);

// GELU, exact erf form: y = x·½(1 + erf(x/√2)) (PyTorch nn.GELU() default, approximate='none').
// Element range [i0, i1) of n elements: y (n), x (n).
void gelu_forward(float* y, const float* x, int64_t i0, int64_t i1);
// dx += dy·gelu'(x)
void gelu_backward(float* dx, const float* dy, const float* x, int64_t i0, int64_t i1);
// The training pair. Forward: y = GELU(x), then x is overwritten with gelu'(x) (the slope), which
// is all the backward needs: the erf and exp the slope takes are the ones the forward computes, so
// the backward becomes dx += dy·slope, a stream. x_slope (n): x in, gelu'(x) out.
void gelu_forward_train(float* y, float* x_slope, int64_t i0, int64_t i1);
// dx += dy·slope over [i0, i1) (slope from gelu_forward_train); dx = dy·slope with Dx::Set
void gelu_backward_slope(float* dx, const float* dy, const float* slope, int64_t i0, int64_t i1,
                         Dx dx_mode = Dx::Add);

// Elementwise residual helper: y += x over [i0, i1).
void add_inplace(float* y, const float* x, int64_t i0, int64_t i1);

}  // namespace matgat
