// The same graph attention as kernels/gat.h written in SuiteSparse:GraphBLAS (v7) primitives:
// masked SDDMM by a structurally masked mxm (E<G> = [s_l 1]·[1 s_r]ᵀ), LeakyReLU by apply and
// eWiseAdd(MAX), row softmax by reduce + diagonal scaling, SpMM for the weighted sum; backward
// by a second masked SDDMM (dAlpha<G> = dOut·Whᵀ), eWise ops and transposed SpMM. It is the test
// oracle for the fused kernels and the benchmark baseline. It allocates (not a hot path) and
// uses GraphBLAS with one thread (set once at first use). Library target: matgat_kernels_oracle.
#pragma once

#include <cstdint>
#include <memory>

#include "kernels/gat.h"

namespace matgat {

class GatGraphBlas {
 public:
  // Builds the pattern matrix of g (N x N) once; g must stay valid for the object's lifetime.
  explicit GatGraphBlas(const CsrView& g);
  ~GatGraphBlas();
  GatGraphBlas(const GatGraphBlas&) = delete;
  GatGraphBlas& operator=(const GatGraphBlas&) = delete;

  // Same buffers and meaning as gat_aggregate_forward over all rows [0, N).
  void forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, int32_t H, int32_t F,
               GatHeads heads);
  // Gradients of the aggregation: dwh (N, H·F) +=, da_l, da_r (H, F) +=, given the same inputs
  // as forward (it keeps nothing between calls: recomputes alpha).
  void backward(float* dwh, float* da_l, float* da_r, const float* dout, const float* wh, const float* s_l,
                const float* s_r, const float* a_l, const float* a_r, int32_t H, int32_t F, GatHeads heads);

 private:
  struct State;
  std::unique_ptr<State> s_;
};

}  // namespace matgat
