// The observations' nonzeros form (StepOut::obs_rows): the capacity of an env's block, and the
// conversions to and from dense rows that callers (the rollout buffer) and tests use.
//
// Why the form exists: MAT's SMAC rows are mostly zeros (27m_vs_30m: ~100 of 1288 entries), so an
// env that writes only the nonzeros writes ~1/6 of the bytes, and 1024 envs' dense rows (~140 MB a
// step at 27m_vs_30m) made the host's write bandwidth the step's limit at 2 threads.
#pragma once

#include <cstdint>
#include <cstring>

#include "vecenv/vecenv.h"

namespace matgat {

// Entries of one env's block: A rows of at most obs_row_nnz, rounded up to 16 so that every
// env's block starts on a 64-byte line (for streaming stores). 0 when the env writes dense only.
inline int64_t obs_env_cap(const EnvSpec& s) {
  return (static_cast<int64_t>(s.n_agents) * s.obs_row_nnz + 15) / 16 * 16;
}

// The A dense rows (A, O) of one env from its block (row_ptr (A + 1), col, val): zeros, then the
// entries.
inline void expand_obs_rows(float* dense, const int32_t* row_ptr, const int32_t* col, const float* val, int32_t A,
                            int32_t O) {
  std::memset(dense, 0, sizeof(float) * static_cast<size_t>(A) * O);
  for (int32_t i = 0; i < A; ++i)
    for (int32_t k = row_ptr[i]; k < row_ptr[i + 1]; ++k) dense[static_cast<size_t>(i) * O + col[k]] = val[k];
}

}  // namespace matgat
