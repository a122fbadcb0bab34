// The rollout buffer: T steps of E envs of A agents, structure of arrays (DESIGN.md "One PPO
// iteration"). Slot t holds what was observed before step t (obs, avail, active, graph) and what
// the policy produced from it (actions, log-probs, values); transition t holds what step t
// returned (reward, terminated, truncated, episode info). Slot T is the state after the last
// step, used to bootstrap GAE and carried to slot 0 of the next rollout. The env and the policy
// write straight into these arrays through step_out(t) and act_out(t).
#pragma once

#include <cstdint>

#include "core/buffer.h"
#include "kernels/csr_view.h"
#include "model/policy.h"
#include "vecenv/vecenv.h"

namespace matgat {

class ThreadPool;

struct RolloutShape {
  int32_t T = 0;  // steps per rollout
  int32_t E = 0;  // envs
  int32_t A = 0;  // agents
  int32_t O = 0;  // obs width
  int32_t K = 0;  // discrete action count or continuous width
  bool discrete = true;
  bool graph = true;  // keep the env's agent graph per slot (MAT-GAT); MAT ignores it
  // > 0: the slots keep the env's observations as their nonzeros (StepOut::obs_rows), obs_cap
  // entries an env (obs_env_cap of the env's spec); 0: dense rows
  int64_t obs_cap = 0;
  bool obs_rows() const { return obs_cap > 0; }
  int32_t kd() const { return discrete ? 1 : K; }  // log-prob width per agent
};

class RolloutBuffer {
 public:
  explicit RolloutBuffer(const RolloutShape& s);
  const RolloutShape& shape() const { return s_; }

  // Where env.step() of step t writes: state into slot t+1, outcome into transition t.
  StepOut step_out(int32_t t);
  // Where env.reset() writes: state into slot 0, outcome into a scratch transition.
  StepOut reset_out();
  // Where policy.act() on slot t writes (t = T: the bootstrap value, actions into scratch).
  ActOut act_out(int32_t t);
  ActionsIn actions_in(int32_t t) const;
  // The agent graph of slot t over E*A nodes (empty view when shape().graph is false).
  CsrView graph(int32_t t) const;
  // Slot T becomes slot 0 of the next rollout.
  void carry_last_slot() { carry_slot(s_.T); }
  // Slot t (the state after a rollout cut short at t steps) becomes slot 0.
  void carry_slot(int32_t t);

  // Slot t's observations as dense rows (E, A, O): the slot itself, or (nonzeros form) expanded
  // into a scratch that the next call overwrites.
  const float* dense_obs(int32_t t);
  const float* obs(int32_t t) const;  // dense form only
  const uint8_t* avail(int32_t t) const { return s_.discrete ? avail_.data() + slot(t) * s_.K : nullptr; }
  const uint8_t* active(int32_t t) const { return active_.data() + slot(t); }

  size_t slot(int32_t t) const { return static_cast<size_t>(t) * s_.E * s_.A; }  // agent-entry offset of slot t
  size_t trans(int32_t t) const { return static_cast<size_t>(t) * s_.E; }       // env offset of transition t

  Buffer<float> obs_;          // (T+1, E, A, O) dense form
  Buffer<int32_t> obs_rp_;     // (T+1, E, A+1) nonzeros form: env-local row offsets
  Buffer<int32_t> obs_col_;    // (T+1, E, obs_cap)
  Buffer<float> obs_val_;      // (T+1, E, obs_cap)
  Buffer<float> obs_dense_;    // (E, A, O) nonzeros form: dense_obs()'s scratch
  Buffer<uint8_t> avail_;      // (T+1, E, A, K) discrete only
  Buffer<uint8_t> active_;     // (T+1, E, A)
  Buffer<int32_t> row_ptr_;    // (T+1, E*A+1)
  Buffer<int32_t> col_idx_;    // (T+1, E*A*A)
  Buffer<int32_t> actions_;    // (T+1, E, A) discrete (slot T: scratch)
  Buffer<float> actions_cont_; // (T+1, E, A, K) continuous (slot T: scratch)
  Buffer<float> logp_;         // (T+1, E, A, kd) (slot T: scratch)
  Buffer<float> value_;        // (T+1, E, A) normalised value predictions
  Buffer<float> reward_;       // (T+1, E) (transition T: reset scratch)
  Buffer<uint8_t> terminated_; // (T+1, E)
  Buffer<uint8_t> truncated_;  // (T+1, E)
  Buffer<EpisodeInfo> info_;   // (T+1, E)
  Buffer<float> value_denorm_; // (T+1, E, A) GAE's denormalised values
  Buffer<float> returns_;      // (T, E, A) denormalised returns
  Buffer<float> adv_;          // (T, E, A) advantages

 private:
  RolloutShape s_;
};

// A minibatch gathered from the buffer: B samples (t, e), each a sequence of A agents, with the
// graph remapped to a block-diagonal CSR over B*A nodes (node b*A + i). The observations keep the
// buffer's form: dense rows, or (nonzeros form) the samples' nonzeros one after another with
// row_ptr over the B*A rows, which the policy takes as they are (EvalIn::obs_rows).
class Minibatch {
 public:
  Minibatch(const RolloutShape& s, int32_t max_batch);
  // Copies samples idx[0..B) (sample = t*E + e) out of the buffer, split over the pool's
  // workers when one is given (the result is the same either way).
  void gather(const RolloutBuffer& buf, const int32_t* idx, int32_t B, ThreadPool* pool = nullptr);
  EvalIn eval_in() const;
  int32_t batch() const { return B_; }

  Buffer<float> obs;          // (B, A, O) dense form
  Buffer<int32_t> obs_rp;     // (B*A+1) nonzeros form: offsets into obs_col / obs_val
  Buffer<int32_t> obs_col;    // (B, obs_cap) at most, packed
  Buffer<float> obs_val;      // (B, obs_cap) at most, packed
  Buffer<uint8_t> avail;      // (B, A, K)
  Buffer<int32_t> actions;    // (B, A)
  Buffer<float> actions_cont; // (B, A, K)
  Buffer<int32_t> row_ptr;    // (B*A+1)
  Buffer<int32_t> col_idx;    // (B*A*A)
  Buffer<float> old_logp;     // (B, A, kd)
  Buffer<float> old_value;    // (B, A) normalised
  Buffer<float> returns;      // (B, A) denormalised; normalised in place per minibatch
  Buffer<float> adv;          // (B, A)
  Buffer<uint8_t> active;     // (B, A)
  // model outputs and loss gradients
  Buffer<float> logp;         // (B, A, kd)
  Buffer<float> entropy;      // (B, A, kd)
  Buffer<float> value;        // (B, A)
  Buffer<float> dlogp;        // (B, A, kd)
  Buffer<float> dentropy;     // (B, A, kd)
  Buffer<float> dvalue;       // (B, A)

 private:
  void copy_sample(const RolloutBuffer& buf, int32_t sample, int32_t b);  // into rows b*A..
  void copy_obs(const RolloutBuffer& buf, size_t t, size_t e, size_t dst);  // sample (t, e)'s A rows at row dst
  void obs_row_offsets(const RolloutBuffer& buf, const int32_t* idx, int32_t B);  // obs_rp[b*A] of every sample

  RolloutShape s_;
  int32_t max_ = 0;
  int32_t B_ = 0;
  uint64_t tag_ = 0;  // EvalIn::obs_tag of the current gather, unique in the process
};

// Fisher-Yates permutation of [0, n) drawn from the counter-based stream (seed, Minibatch,
// stream_index), starting at block `block` (so each epoch of an update has its own draws).
void minibatch_permutation(uint64_t seed, uint64_t stream_index, uint64_t block, int32_t* perm, int32_t n);

}  // namespace matgat
