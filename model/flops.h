// Useful FLOPs of MAT / MAT-GAT, from the formula in docs/perf.md (not from a profiler): the
// multiply-adds of every linear layer, attention score and weighted sum, GAT projection, score
// and aggregation, counted as 2 FLOPs each; the obs embedding's over the obs entries it
// multiplies (its nonzeros when the obs are sparse, as SMAC's are). Layernorm, GELU, softmax and the distributions are
// not counted (they are O(C) per token, not O(C^2)).
#pragma once

#include <cstdint>

#include "model/policy.h"

namespace matgat::model {

struct FlopCount {
  double forward = 0;   // one teacher-forced forward of one sample (A agents)
  double backward = 0;  // its backward (2x every layer's forward, minus the obs input gradient)
  double act = 0;       // one cached act() of one sample (encoder + A decode steps)
};

// avg_degree: mean neighbours per node in the agent graph (MAT-GAT), self-loop included.
// obs_inputs: the obs entries the embedding multiplies per row (obs_embed_inputs; 0 = obs_dim).
FlopCount flops_per_sample(const ModelConfig& cfg, double avg_degree, double obs_inputs = 0);

// Whether obs rows holding nnz nonzeros over n rows of O, the widest row `widest`, take the sparse
// obs embedding (kernels/sparse_rows.h; the policy decides per chunk of rows): at most a quarter
// of the entries nonzero and no row over three quarters.
bool obs_rows_sparse(int64_t nnz, int64_t n, int64_t widest, int32_t O);
// The same rule as caps: sparse iff nnz <= max_nnz and widest <= max_row.
struct ObsSparseCaps {
  int64_t max_nnz;
  int32_t max_row;
};
ObsSparseCaps obs_sparse_caps(int64_t n, int32_t O);
// The obs entries the embedding multiplies per row of obs (rows, O), by the rule above over the
// whole array: the mean nonzeros per row when sparse, else O.
double obs_embed_inputs(const float* obs, int64_t rows, int32_t O);

}  // namespace matgat::model
