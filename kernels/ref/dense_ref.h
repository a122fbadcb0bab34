// Plain reference implementations of kernels/dense.h, templated on the scalar type so tests can
// run them in double for finite-difference checks. Obvious loops; the float API's fast paths are
// tested against these. Never include this from an *_avx512.cpp file (ODR: see HELPER_RULES).
#pragma once

#include <cmath>
#include <cstdint>

namespace matgat::ref {

// y (M, N) = x (M, K) · W (K, N) + b (N)
template <typename T>
void linear_forward(T* y, const T* x, const T* W, const T* b, int32_t, int32_t K, int32_t N, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    for (int32_t n = 0; n < N; ++n) {
      T acc = b ? b[n] : T(0);
      for (int32_t k = 0; k < K; ++k) acc += x[int64_t(i) * K + k] * W[int64_t(k) * N + n];
      y[int64_t(i) * N + n] = acc;
    }
  }
}

template <typename T>
void linear_backward(T* dx, T* dW, T* db, const T* dy, const T* x, const T* W, int32_t, int32_t K, int32_t N,
                     int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const T* dyi = dy + int64_t(i) * N;  // (N)
    const T* xi = x + int64_t(i) * K;    // (K)
    // input gradient
    if (dx) {
      for (int32_t k = 0; k < K; ++k) {
        T acc = 0;
        for (int32_t n = 0; n < N; ++n) acc += dyi[n] * W[int64_t(k) * N + n];
        dx[int64_t(i) * K + k] += acc;
      }
    }
    // parameter gradients
    if (dW)
      for (int32_t k = 0; k < K; ++k)
        for (int32_t n = 0; n < N; ++n) dW[int64_t(k) * N + n] += xi[k] * dyi[n];
    if (db)
      for (int32_t n = 0; n < N; ++n) db[n] += dyi[n];
  }
}

template <typename T>
void layernorm_forward(T* y, T* mean, T* rstd, const T* x, const T* gamma, const T* beta, int32_t, int32_t C,
                       int32_t r0, int32_t r1, T eps) {
  for (int32_t i = r0; i < r1; ++i) {
    const T* xi = x + int64_t(i) * C;  // (C)
    T m = 0;
    for (int32_t c = 0; c < C; ++c) m += xi[c];
    m /= T(C);
    T v = 0;
    for (int32_t c = 0; c < C; ++c) v += (xi[c] - m) * (xi[c] - m);
    v /= T(C);
    const T rs = T(1) / std::sqrt(v + eps);
    for (int32_t c = 0; c < C; ++c) y[int64_t(i) * C + c] = (xi[c] - m) * rs * gamma[c] + beta[c];
    mean[i] = m;
    rstd[i] = rs;
  }
}

template <typename T>
void layernorm_backward(T* dx, T* dgamma, T* dbeta, const T* dy, const T* x, const T* mean, const T* rstd,
                        const T* gamma, int32_t, int32_t C, int32_t r0, int32_t r1) {
  for (int32_t i = r0; i < r1; ++i) {
    const T* xi = x + int64_t(i) * C;    // (C)
    const T* dyi = dy + int64_t(i) * C;  // (C)
    // means of dxhat and dxhat*xhat
    T s1 = 0, s2 = 0;
    for (int32_t c = 0; c < C; ++c) {
      const T xh = (xi[c] - mean[i]) * rstd[i];
      const T dxh = dyi[c] * gamma[c];
      s1 += dxh;
      s2 += dxh * xh;
    }
    s1 /= T(C);
    s2 /= T(C);
    for (int32_t c = 0; c < C; ++c) {
      const T xh = (xi[c] - mean[i]) * rstd[i];
      if (dx) dx[int64_t(i) * C + c] += rstd[i] * (dyi[c] * gamma[c] - s1 - xh * s2);
      if (dgamma) dgamma[c] += dyi[c] * xh;
      if (dbeta) dbeta[c] += dyi[c];
    }
  }
}

template <typename T>
T gelu(T x) {
  return T(0.5) * x * (T(1) + std::erf(x * T(0.70710678118654752440)));
}
template <typename T>
T gelu_grad(T x) {
  const T cdf = T(0.5) * (T(1) + std::erf(x * T(0.70710678118654752440)));
  const T pdf = std::exp(T(-0.5) * x * x) * T(0.39894228040143267794);  // 1/sqrt(2 pi)
  return cdf + x * pdf;
}

template <typename T>
void gelu_forward(T* y, const T* x, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) y[i] = gelu(x[i]);
}
template <typename T>
void gelu_backward(T* dx, const T* dy, const T* x, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) dx[i] += dy[i] * gelu_grad(x[i]);
}
template <typename T>
void gelu_forward_train(T* y, T* x_slope, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) {
    const T x = x_slope[i];
    y[i] = gelu(x);
    x_slope[i] = gelu_grad(x);
  }
}
template <typename T>
void gelu_backward_slope(T* dx, const T* dy, const T* slope, int64_t i0, int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) dx[i] += dy[i] * slope[i];
}

}  // namespace matgat::ref
