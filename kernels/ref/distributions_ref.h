// Plain reference implementations of kernels/distributions.h, templated (double for FD checks).
#pragma once

#include <cmath>
#include <cstdint>

#include "kernels/dx.h"

namespace matgat::ref {

template <typename T>
constexpr T masked_logit() {
  return T(-1e10);
}

inline bool available(const uint8_t* mask, int64_t idx) { return !mask || mask[idx] != 0; }

// log-sum-exp of the available entries of row z (K)
template <typename T>
T masked_lse(const T* z, const uint8_t* mrow, int32_t K) {
  T m = -INFINITY;
  for (int32_t k = 0; k < K; ++k)
    if (available(mrow, k) && z[k] > m) m = z[k];
  T s = 0;
  for (int32_t k = 0; k < K; ++k)
    if (available(mrow, k)) s += std::exp(z[k] - m);
  return m + std::log(s);
}

template <typename T>
void softmax_forward(T* p, const T* z, const uint8_t* mask, int32_t, int32_t K, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const T lse = masked_lse(z + o, mrow, K);
    for (int32_t k = 0; k < K; ++k) p[o + k] = available(mrow, k) ? std::exp(z[o + k] - lse) : T(0);
  }
}

template <typename T>
void softmax_backward(T* dz, const T* dp, const T* p, int32_t, int32_t K, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    T dot = 0;
    for (int32_t k = 0; k < K; ++k) dot += p[o + k] * dp[o + k];
    for (int32_t k = 0; k < K; ++k) dz[o + k] += p[o + k] * (dp[o + k] - dot);
  }
}

template <typename T>
void log_softmax_forward(T* logp, const T* z, const uint8_t* mask, int32_t, int32_t K, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const T lse = masked_lse(z + o, mrow, K);
    for (int32_t k = 0; k < K; ++k) logp[o + k] = available(mrow, k) ? z[o + k] - lse : masked_logit<T>();
  }
}

template <typename T>
void log_softmax_backward(T* dz, const T* dlogp, const T* logp, const uint8_t* mask, int32_t, int32_t K,
                          int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    T sum = 0;
    for (int32_t k = 0; k < K; ++k)
      if (available(mrow, k)) sum += dlogp[o + k];
    for (int32_t k = 0; k < K; ++k)
      if (available(mrow, k)) dz[o + k] += dlogp[o + k] - std::exp(logp[o + k]) * sum;
  }
}

template <typename T>
void categorical_forward(T* logp_a, T* entropy, T* lse, const T* z, const uint8_t* mask, const int32_t* actions,
                         int32_t, int32_t K, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const T l = masked_lse(z + o, mrow, K);
    T h = 0;
    for (int32_t k = 0; k < K; ++k)
      if (available(mrow, k)) h -= std::exp(z[o + k] - l) * (z[o + k] - l);
    lse[i] = l;
    if (entropy) entropy[i] = h;
    if (logp_a) logp_a[i] = available(mrow, actions[i]) && l != -INFINITY ? z[o + actions[i]] - l : masked_logit<T>();
  }
}

// Dx::Set: dz = the gradient (0 where masked) instead of dz += it
template <typename T>
void categorical_backward(T* dz, const T* dlogp_a, const T* dentropy, const T* z, const T* lse, const uint8_t* mask,
                          const T* entropy, const int32_t* actions, int32_t, int32_t K, int32_t r0, int32_t r1,
                          Dx dx_mode = Dx::Add) {
  const bool set = dx_mode == Dx::Set;
  for (int32_t i = r0; i < r1; ++i) {
    const int64_t o = int64_t(i) * K;
    const uint8_t* mrow = mask ? mask + o : nullptr;
    const T ga = dlogp_a ? dlogp_a[i] : T(0);
    const T gh = dentropy ? dentropy[i] : T(0);
    const T h = entropy ? entropy[i] : T(0);
    for (int32_t k = 0; k < K; ++k) {
      if (!available(mrow, k) || lse[i] == -INFINITY) {
        if (set) dz[o + k] = T(0);
        continue;
      }
      const T lp = z[o + k] - lse[i], p = std::exp(lp);
      const T onehot = (actions && actions[i] == k) ? T(1) : T(0);
      const T g = ga * (onehot - p) - gh * p * (lp + h);
      dz[o + k] = set ? g : dz[o + k] + g;
    }
  }
}

template <typename T>
constexpr T half_log_2pi() {
  return T(0.91893853320467274178);
}

template <typename T>
void gaussian_forward(T* logp, T* entropy, const T* action, const T* mean, const T* std, int32_t, int32_t D,
                      int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    for (int32_t d = 0; d < D; ++d) {
      const int64_t o = int64_t(i) * D + d;
      const T s = std[d], u = (action[o] - mean[o]) / s;
      if (logp) logp[o] = T(-0.5) * u * u - std::log(s) - half_log_2pi<T>();
      if (entropy) entropy[o] = T(0.5) + half_log_2pi<T>() + std::log(s);
    }
  }
}

template <typename T>
void gaussian_backward(T* dmean, T* dstd, const T* dlogp, const T* dentropy, const T* action, const T* mean,
                       const T* std, int32_t, int32_t D, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    for (int32_t d = 0; d < D; ++d) {
      const int64_t o = int64_t(i) * D + d;
      const T s = std[d], diff = action[o] - mean[o];
      const T gl = dlogp ? dlogp[o] : T(0), ge = dentropy ? dentropy[o] : T(0);
      if (dmean) dmean[o] += gl * diff / (s * s);
      if (dstd) dstd[d] += gl * (diff * diff / (s * s * s) - T(1) / s) + ge / s;
    }
  }
}

}  // namespace matgat::ref
