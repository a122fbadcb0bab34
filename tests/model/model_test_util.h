// Shared fixtures of the model tests: random batches (obs, masks, actions, block-diagonal graphs)
// and random parameters of a scale that exercises every path.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/rng.h"
#include "kernels/csr.h"
#include "kernels/sparse_rows.h"
#include "model/policy.h"

namespace matgat::test {

inline ModelConfig tiny_config(const std::string& kind, bool discrete, int32_t A = 3, int32_t O = 5, int32_t K = 4) {
  ModelConfig c;
  c.kind = kind;
  c.n_agents = A;
  c.obs_dim = O;
  c.action_dim = K;
  c.discrete = discrete;
  c.n_embd = 8;
  c.n_head = 2;
  c.n_block = 1;
  c.init_seed = 7;
  return c;
}

// One batch of inputs for a config: obs, availability, actions and the agent graph.
struct Batch {
  int32_t B = 0;
  std::vector<float> obs;            // (B, A, O)
  std::vector<uint8_t> avail;        // (B, A, K) discrete
  std::vector<int32_t> actions;      // (B, A)
  std::vector<float> actions_cont;   // (B, A, K)
  std::vector<int32_t> row_ptr, col_idx;
  CsrView graph;

  EvalIn eval_in(bool with_mask = true) const {
    EvalIn in;
    in.batch = B;
    in.obs = obs.data();
    in.avail = with_mask && !avail.empty() ? avail.data() : nullptr;
    in.graph = graph;
    in.actions = actions.empty() ? nullptr : actions.data();
    in.actions_cont = actions_cont.empty() ? nullptr : actions_cont.data();
    return in;
  }
};

// A batch's obs as their nonzeros (compress_rows of the dense rows), for EvalIn::obs_rows.
struct ObsRows {
  std::vector<int32_t> row_ptr, col;  // (B*A + 1), (nnz)
  std::vector<float> val;             // (nnz)
};

inline ObsRows obs_rows_of(const Batch& b, int32_t O) {
  const int32_t n = static_cast<int32_t>(b.obs.size() / static_cast<size_t>(O));
  ObsRows r;
  r.row_ptr.resize(static_cast<size_t>(n) + 1);
  r.col.resize(b.obs.size() + 1);
  r.val.resize(b.obs.size() + 1);
  const int64_t nnz = compress_rows(r.row_ptr.data(), r.col.data(), r.val.data(), b.obs.data(), n, O);
  r.col.resize(static_cast<size_t>(nnz)), r.val.resize(static_cast<size_t>(nnz));
  return r;
}

// b.eval_in() with the obs given as r's nonzeros instead of dense rows.
inline EvalIn rows_eval_in(const Batch& b, const ObsRows& r, int32_t O, bool with_mask = true) {
  EvalIn in = b.eval_in(with_mask);
  in.obs = nullptr;
  in.obs_rows = {r.row_ptr.data(), r.col.data(), r.val.data(), static_cast<int32_t>(r.row_ptr.size() - 1), O};
  return in;
}

// complete = every pair connected; otherwise each off-diagonal pair with probability 1/2
// (self-loops always), so rows have different lengths. obs_density < 1: each obs entry kept with
// that probability, else 0 (SMAC-like sparse rows, which take the policy's sparse obs embedding).
inline Batch make_batch(const ModelConfig& c, int32_t B, uint64_t seed, bool masked, bool complete = false,
                        double obs_density = 1.0) {
  Batch b;
  b.B = B;
  const int32_t A = c.n_agents, O = c.obs_dim, K = c.action_dim;
  Rng rng(seed, rng_stream(RngDomain::Test, 1));
  b.obs.resize(static_cast<size_t>(B) * A * O);
  for (float& x : b.obs) x = rng.uniform(-2.0f, 2.0f);
  if (obs_density < 1.0)
    for (float& x : b.obs) x = rng.uniform_double() < obs_density ? x : 0.0f;
  if (c.discrete) {
    b.avail.assign(static_cast<size_t>(B) * A * K, 1);
    b.actions.resize(static_cast<size_t>(B) * A);
    for (int32_t r = 0; r < B * A; ++r) {
      uint8_t* m = b.avail.data() + static_cast<size_t>(r) * K;
      if (masked)
        for (int32_t k = 0; k < K; ++k) m[k] = rng.uniform() < 0.6f;
      const int32_t a = static_cast<int32_t>(rng.below(static_cast<uint32_t>(K)));
      m[a] = 1;
      b.actions[r] = a;
    }
  } else {
    b.actions_cont.resize(static_cast<size_t>(B) * A * K);
    for (float& x : b.actions_cont) x = rng.uniform(-1.0f, 1.0f);
  }
  std::vector<uint8_t> adj(static_cast<size_t>(B) * A * A);
  for (size_t i = 0; i < adj.size(); ++i) adj[i] = complete || rng.uniform() < 0.5f;
  b.row_ptr.resize(static_cast<size_t>(B) * A + 1);
  b.col_idx.resize(static_cast<size_t>(B) * A * A);
  CsrOut out{B * A, B * A * A, b.row_ptr.data(), b.col_idx.data()};
  csr_from_adjacency(out, adj.data(), B, A, /*add_self_loops=*/true);
  b.graph = out.view();
  return b;
}

// Random parameters: weights uniform(-s, s) with s = 1/sqrt(fan-in)-ish, LN gains near 1.
inline void randomize_params(Policy& p, uint64_t seed, float scale = 0.6f) {
  Rng rng(seed, rng_stream(RngDomain::Test, 2));
  auto params = p.params();
  for (const ParamTensor& t : p.tensors()) {
    const bool gain = t.name.ends_with(".g") || t.name.ends_with("log_std");
    for (size_t i = 0; i < t.size; ++i)
      params[t.offset + i] = gain ? 1.0f + rng.uniform(-0.3f, 0.3f) : rng.uniform(-scale, scale);
  }
}

inline const ParamTensor* find_tensor(const Policy& p, const std::string& name) {
  for (const ParamTensor& t : p.tensors())
    if (t.name == name) return &t;
  return nullptr;
}

}  // namespace matgat::test
