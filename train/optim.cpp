#include "train/optim.h"

#include <cmath>

#include "core/error.h"

namespace matgat {

double global_grad_norm(std::span<const float> g) {
  double s = 0;
  for (float x : g) s += static_cast<double>(x) * x;
  return std::sqrt(s);
}

double clip_grad_norm(std::span<float> g, double max_norm) {
  const double norm = global_grad_norm(g);
  const double coef = max_norm / (norm + 1e-6);
  if (coef < 1.0) {
    const float c = static_cast<float>(coef);
    for (float& x : g) x *= c;
  }
  return norm;
}

void Adam::init(size_t n) {
  m_.resize(n);
  v_.resize(n);
  step_ = 0;
}

void Adam::step(std::span<float> p, std::span<const float> g) {
  MATGAT_CHECK(p.size() == m_.size() && g.size() == m_.size(), "Adam sized for ", m_.size(), " got ", p.size());
  ++step_;
  const double bc1 = 1.0 - std::pow(static_cast<double>(beta1), static_cast<double>(step_));
  const double bc2 = 1.0 - std::pow(static_cast<double>(beta2), static_cast<double>(step_));
  const float step_size = static_cast<float>(lr / bc1);
  const float inv_sqrt_bc2 = static_cast<float>(1.0 / std::sqrt(bc2));
  const float b1 = beta1, b2 = beta2, c1 = 1.f - beta1, c2 = 1.f - beta2;
  float* m = m_.data();
  float* v = v_.data();
  for (size_t i = 0; i < p.size(); ++i) {
    m[i] = m[i] * b1 + c1 * g[i];
    v[i] = v[i] * b2 + c2 * g[i] * g[i];
    p[i] -= step_size * m[i] / (std::sqrt(v[i]) * inv_sqrt_bc2 + eps);
  }
}

int64_t first_non_finite(std::span<const float> x) {
  for (size_t i = 0; i < x.size(); ++i)
    if (!std::isfinite(x[i])) return static_cast<int64_t>(i);
  return -1;
}

std::string non_finite_tensor(std::span<const float> x, const std::vector<ParamTensor>& tensors) {
  const int64_t i = first_non_finite(x);
  if (i < 0) return "";
  const size_t u = static_cast<size_t>(i);
  for (const auto& t : tensors)
    if (u >= t.offset && u < t.offset + t.size) return cat(t.name, "[", u - t.offset, "] = ", x[u]);
  return cat("flat index ", u, " = ", x[u]);
}

}  // namespace matgat
