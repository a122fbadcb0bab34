// Softmax / log-softmax with masks and the policy distributions' log-prob and entropy, forward
// and backward. Same contract as kernels/dense.h (outputs, caches, inputs, shape, rows [r0, r1);
// backward accumulates). Masks are uint8 (M, K), nonzero = available; nullptr = all available.
// A masked entry gets probability exactly 0 and log-probability kMaskedLogit (as MAT sets
// unavailable logits to -1e10); its gradient is exactly 0. A row must have >= 1 available entry.
// Outputs must not alias inputs: the SIMD paths access a row's last vector whole when the next row
// of the call follows it, so an output store may reach the next row's first lanes before that row
// is read (rewritten there by its own store later).
#pragma once

#include <cstdint>

#include "kernels/dx.h"

namespace matgat {

constexpr float kMaskedLogit = -1e10f;

// p (M, K) = softmax(z) over available entries; z (M, K).
void softmax_forward(float* p, const float* z, const uint8_t* mask, int32_t M, int32_t K, int32_t r0, int32_t r1);
// dz += p ⊙ (dp − Σ_k p_k dp_k)
void softmax_backward(float* dz, const float* dp, const float* p, int32_t M, int32_t K, int32_t r0, int32_t r1);

// logp (M, K) = log_softmax(z); masked entries = kMaskedLogit.
void log_softmax_forward(float* logp, const float* z, const uint8_t* mask, int32_t M, int32_t K, int32_t r0, int32_t r1);
// dz += dlogp − softmax(z)·Σ_k dlogp_k (sum over available k; masked get 0). logp is the forward output.
void log_softmax_backward(float* dz, const float* dlogp, const float* logp, const uint8_t* mask,
                          int32_t M, int32_t K, int32_t r0, int32_t r1);

// Masked categorical over logits z (M, K) with actions (M) int32 (must be available):
// logp_a (M) = log p(action), entropy (M) = −Σ p log p, lse (M) = log Σ exp z over the available
// entries (-inf for a row with none): the cache the backward rebuilds p = exp(z − lse) from.
// logp_a, entropy may be nullptr.
void categorical_forward(float* logp_a, float* entropy, float* lse, const float* z, const uint8_t* mask,
                         const int32_t* actions, int32_t M, int32_t K, int32_t r0, int32_t r1);
// dz += dlogp_a·(onehot − p) + dentropy·(−p ⊙ (log p + H)) over available entries (masked: +0), with
// p = exp(z − lse); Dx::Set writes dz (masked entries 0) without reading it. z, lse, mask, entropy
// as given to / produced by the forward; dlogp_a / dentropy (M) may be nullptr, actions too (no onehot).
void categorical_backward(float* dz, const float* dlogp_a, const float* dentropy, const float* z, const float* lse,
                          const uint8_t* mask, const float* entropy, const int32_t* actions, int32_t M, int32_t K,
                          int32_t r0, int32_t r1, Dx dx_mode = Dx::Add);

// Diagonal Gaussian per element: action, mean (M, D); std (D) broadcast over rows (the model
// computes std from its parameter, e.g. 0.5·sigmoid(θ)).
// logp (M, D) = −(a−μ)²/(2σ²) − log σ − ½log 2π;  entropy (M, D) = ½ + ½log 2π + log σ.
void gaussian_forward(float* logp, float* entropy, const float* action, const float* mean, const float* std,
                      int32_t M, int32_t D, int32_t r0, int32_t r1);
// dmean (M, D) += dlogp·(a−μ)/σ²;  dstd (D) += Σ_rows dlogp·((a−μ)²/σ³ − 1/σ) + dentropy/σ.
// dlogp / dentropy (M, D) may be nullptr; dmean / dstd may be nullptr.
void gaussian_backward(float* dmean, float* dstd, const float* dlogp, const float* dentropy, const float* action,
                       const float* mean, const float* std, int32_t M, int32_t D, int32_t r0, int32_t r1);

}  // namespace matgat
