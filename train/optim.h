// The optimiser side of an update, each one loop over the flat buffers (DESIGN.md "Model"):
// the global gradient-norm clip and Adam as torch.optim.Adam computes it (torch 1.10,
// torch/optim/_functional.py adam), plus the finite-value guard that names the bad tensor.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "core/buffer.h"
#include "model/policy.h"

namespace matgat {

// sqrt(sum g^2), summed in double in index order (the same at any thread count).
double global_grad_norm(std::span<const float> g);

// torch.nn.utils.clip_grad_norm_: scale by max_norm / (norm + 1e-6) when that is < 1.
// Returns the norm before clipping.
double clip_grad_norm(std::span<float> g, double max_norm);

class Adam {
 public:
  float lr = 5e-4f;
  float beta1 = 0.9f;
  float beta2 = 0.999f;
  float eps = 1e-5f;  // MAT's opti_eps

  void init(size_t n);
  // One step: m, v updated from g, then p -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps).
  void step(std::span<float> p, std::span<const float> g);

  int64_t steps() const { return step_; }
  void set_steps(int64_t s) { step_ = s; }
  Buffer<float>& m() { return m_; }  // (P)
  Buffer<float>& v() { return v_; }  // (P)
  const Buffer<float>& m() const { return m_; }
  const Buffer<float>& v() const { return v_; }

 private:
  int64_t step_ = 0;
  Buffer<float> m_;  // (P) first moment
  Buffer<float> v_;  // (P) second moment
};

// Index of the first NaN/Inf in x, or -1.
int64_t first_non_finite(std::span<const float> x);

// "" if every value is finite, else the name of the tensor holding the first bad value
// ("decoder.head.W[17]").
std::string non_finite_tensor(std::span<const float> x, const std::vector<ParamTensor>& tensors);

}  // namespace matgat
