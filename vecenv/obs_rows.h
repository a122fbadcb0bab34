// The observations' nonzeros form (StepOut::obs_rows): the capacity of an env's block and the
// choice of form (an env's block is SparseRows of its A rows: kernels/sparse_rows.h expand_rows
// gives them dense).
//
// Why the form exists: MAT's SMAC rows are mostly zeros (27m_vs_30m: ~100 of 1288 entries), so an
// env that writes only the nonzeros writes ~1/6 of the bytes, and 1024 envs' dense rows (~140 MB a
// step at 27m_vs_30m) made the host's write bandwidth the step's limit at 2 threads.
#pragma once

#include <cstdint>
#include <string>

#include "core/error.h"

#include "vecenv/vecenv.h"

namespace matgat {

// Entries of one env's block: A rows of at most obs_row_nnz, rounded up to 16 so that every
// env's block starts on a 64-byte line (for streaming stores). 0 when the env writes dense only.
inline int64_t obs_env_cap(const EnvSpec& s) {
  return (static_cast<int64_t>(s.n_agents) * s.obs_row_nnz + 15) / 16 * 16;
}

// Whether a caller asking for the observations in `form` takes the nonzeros form:
// "rows" (an Error when the env writes dense rows only), "dense", or "auto": the nonzeros where
// they pay, i.e. where the env can write them and even a row at its bound (obs_row_nnz entries of
// 8 bytes) is no larger than the dense row (4·O bytes). 27m_vs_30m (314 of 1288) and MMM2 (144 of
// 370) take them; 3m (35 of 64) and 2c_vs_64zg (336 of 478) stay dense, where the rows form
// measured 0.92-0.97x (3m) and 0.95-1.05x (2c_vs_64zg) of the dense writer (docs/combat.md).
inline bool obs_rows_chosen(const EnvSpec& s, const std::string& form) {
  if (form == "dense") return false;
  if (form == "rows") {
    if (s.obs_row_nnz <= 0) throw Error(cat("obs form 'rows': ", s.name, " writes dense observations only"));
    return true;
  }
  if (form != "auto") throw_unknown_name("obs form", form, {"auto", "rows", "dense"});
  return s.obs_row_nnz > 0 && 2 * static_cast<int64_t>(s.obs_row_nnz) <= s.obs_dim;
}

}  // namespace matgat
