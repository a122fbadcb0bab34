// Useful FLOPs of MAT / MAT-GAT, from the formula in docs/perf.md (not from a profiler): the
// multiply-adds of every linear layer, attention score and weighted sum, GAT projection, score
// and aggregation, counted as 2 FLOPs each. Layernorm, GELU, softmax and the distributions are
// not counted (they are O(C) per token, not O(C^2)).
#pragma once

#include "model/policy.h"

namespace matgat::model {

struct FlopCount {
  double forward = 0;   // one teacher-forced forward of one sample (A agents)
  double backward = 0;  // its backward (2x every layer's forward, minus the obs input gradient)
  double act = 0;       // one cached act() of one sample (encoder + A decode steps)
};

// avg_degree: mean neighbours per node in the agent graph (MAT-GAT), self-loop included.
FlopCount flops_per_sample(const ModelConfig& cfg, double avg_degree);

}  // namespace matgat::model
