// Caller-owned outputs of a batched env: every StepOut buffer for E envs, sized from the env's
// spec (tests, benches and renders all step an env into these). Movable, not copyable: `out`
// points into the vectors.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "core/buffer.h"
#include "core/error.h"
#include "kernels/sparse_rows.h"
#include "vecenv/obs_rows.h"
#include "vecenv/vecenv.h"

namespace matgat {

struct StepBuffers {
  // graph = false leaves out.graph empty (the env then writes no agent graph); obs_rows = true
  // asks for the observations as their nonzeros (out.obs_rows, out.obs null; the env's
  // spec().obs_row_nnz must be > 0)
  StepBuffers(const EnvSpec& s, int num_envs, bool graph = true, bool obs_rows = false)
      : E(num_envs), A(s.n_agents), O(s.obs_dim), S(s.state_dim), K(s.action_dim), cap(obs_rows ? obs_env_cap(s) : 0),
        obs(obs_rows ? 0 : size_t(E) * A * O), obs_rp(obs_rows ? size_t(E) * (A + 1) : 0), obs_col(size_t(E) * cap),
        obs_val(size_t(E) * cap), state(size_t(E) * S), reward(size_t(E)),
        avail(s.discrete ? size_t(E) * A * K : 0), active(size_t(E) * A), terminated(size_t(E)),
        truncated(size_t(E)), info(size_t(E)), row_ptr(graph ? size_t(E) * A + 1 : 0),
        col_idx(graph ? size_t(E) * A * A : 0) {
    MATGAT_CHECK(!obs_rows || s.obs_row_nnz > 0, s.name, " writes dense observations only");
    if (obs_rows) out.obs_rows = ObsRowsOut{obs_rp.data(), obs_col.data(), obs_val.data()};
    else out.obs = obs.data();
    out.state = S > 0 ? state.data() : nullptr;
    out.avail = avail.empty() ? nullptr : avail.data();
    out.active = active.data();
    out.reward = reward.data();
    out.terminated = terminated.data();
    out.truncated = truncated.data();
    out.info = info.data();
    if (graph) out.graph = CsrOut{E * A, E * A * A, row_ptr.data(), col_idx.data()};
  }
  StepBuffers(StepBuffers&&) = default;
  StepBuffers(const StepBuffers&) = delete;
  StepBuffers& operator=(const StepBuffers&) = delete;

  const float* obs_of(int e, int i) const { return &obs[(size_t(e) * A + i) * O]; }  // dense form
  // env e's A dense rows (A, O) from the nonzeros form
  void expand_env(int e, float* dense) const {
    expand_rows(dense, SparseRows{&obs_rp[size_t(e) * (A + 1)], &obs_col[size_t(e) * cap], &obs_val[size_t(e) * cap], A, O});
  }
  const uint8_t* avail_of(int e, int i) const { return &avail[(size_t(e) * A + i) * K]; }

  int E, A, O, S, K;
  int64_t cap;  // entries of an env's obs_rows block (0: dense form)
  // on transparent huge pages when large (core/buffer.h): the env's stores walk them every step
  BlockVector<float> obs;                         // (E, A, O) dense form
  BlockVector<int32_t> obs_rp, obs_col;           // (E, A + 1), (E, cap) nonzeros form
  BlockVector<float> obs_val;                     // (E, cap)
  BlockVector<float> state, reward;               // (E, S), (E)
  BlockVector<uint8_t> avail, active;             // (E, A, K) discrete only, (E, A)
  BlockVector<uint8_t> terminated, truncated;     // (E), (E)
  BlockVector<EpisodeInfo> info;                  // (E)
  BlockVector<int32_t> row_ptr, col_idx;          // (E*A + 1), (E*A*A) when graph
  StepOut out;
};

}  // namespace matgat
