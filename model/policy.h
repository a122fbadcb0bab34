// The contract between the model and the trainer (DESIGN.md "Model"). MAT-GAT and MAT both
// implement it; the trainer, evaluation and benchmarks see only this.
//
// Model engineer's notes (issue 6, additive only): evaluate() keeps pointers to EvalIn's arrays
// (obs or obs_rows, actions, avail, graph) for backward(), so they must stay valid until
// backward() returns; act() reuses evaluate()'s caches, so call backward() before the next act(). Both batch sizes are
// bounded by make_policy's max_batch. grads() is accumulated (+=) by backward(): zero it first.
//
// Shapes: B samples (a sample = one env at one step, all A agents as one sequence), A agents,
// O obs width, K actions (discrete count, or continuous width). Graph: CSR over B*A nodes,
// block-diagonal per sample, global node ids (sample b, agent i) = b*A + i.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "core/thread_pool.h"
#include "kernels/csr_view.h"
#include "kernels/sparse_rows.h"

namespace matgat {

struct ModelConfig {
  std::string kind = "mat-gat";  // "mat-gat" | "mat"
  int32_t n_agents = 0;          // A
  int32_t obs_dim = 0;           // O
  int32_t action_dim = 0;        // K
  bool discrete = true;
  int32_t n_embd = 64;           // C
  int32_t n_block = 1;
  int32_t n_head = 1;            // H
  std::string gat_heads = "concat";  // "concat" | "mean" (MAT-GAT multi-head combination)
  uint64_t init_seed = 1;
  // The update's evaluate passes: "fp32", or "bf16" = the linear layers with K and N in [17, 128]
  // on the bf16 kernels (kernels/dense.h linear_*_bf16; AVX512-BF16 only). act() is always fp32.
  std::string update_precision = "fp32";
};

// One named tensor inside the flat parameter buffer.
struct ParamTensor {
  std::string name;            // "encoder.block0.mix.W"
  size_t offset = 0;           // into params()
  size_t size = 0;
  std::vector<int32_t> shape;  // row-major
  bool trained = true;         // false for tensors that never receive gradients
};

// Rollout sampling: env e's agent i at step `step` draws from the counter-based stream
// (seed, Policy domain, env_offset + e) at a counter derived from (step, i), so actions do not
// depend on thread count or on how envs are split over processes.
struct ActRng {
  uint64_t seed = 0;
  uint64_t env_offset = 0;
  uint64_t step = 0;
};

struct ActOut {
  int32_t* actions = nullptr;        // (B, A) discrete
  float* actions_cont = nullptr;     // (B, A, K) continuous (raw sample, unclipped)
  float* logp = nullptr;             // (B, A) discrete; (B, A, K) continuous, per action dim
  float* value = nullptr;            // (B, A) normalised value (what the value head predicts)
};

struct EvalIn {
  int32_t batch = 0;                 // B
  const float* obs = nullptr;        // (B, A, O) dense rows, or null when obs_rows is set
  // The same rows as their nonzeros (exactly one of obs and obs_rows.row_ptr is set): n = B*A rows
  // of K = O, row_ptr (B*A + 1) offsets into col / val, the entries that are not +-0, columns
  // ascending (what compress_rows keeps of the dense rows). Results are bit-identical to obs.
  SparseRows obs_rows;
  const uint8_t* avail = nullptr;    // (B, A, K) discrete, may be null (all allowed)
  CsrView graph;                     // over B*A nodes (ignored by MAT)
  const int32_t* actions = nullptr;  // (B, A) discrete
  const float* actions_cont = nullptr;  // (B, A, K) continuous
  // Nonzero (dense obs only): obs holds exactly what it held at the last evaluate() given this
  // tag, pointer and batch (a minibatch evaluated again in the next PPO epoch), so the policy may reuse what it
  // derived from it (the obs rows' nonzeros). 0: nothing is assumed.
  uint64_t obs_tag = 0;
};

struct EvalOut {
  float* logp = nullptr;     // (B, A) or (B, A, K)
  float* entropy = nullptr;  // (B, A) or (B, A, K)
  float* value = nullptr;    // (B, A)
};

// d(loss)/d(EvalOut), shapes as EvalOut; dentropy and dvalue may be null (no such term).
struct LossGrads {
  float* dlogp = nullptr;
  float* dentropy = nullptr;
  float* dvalue = nullptr;
};

// loss(s0, s1): writes the rows of samples [s0, s1) of a LossGrads from the same rows of the
// EvalOut, touching nothing another range's call touches (calls run concurrently on disjoint ranges).
using ChunkLoss = FunctionRef<void(int32_t s0, int32_t s1)>;

class Policy {
 public:
  virtual ~Policy() = default;
  virtual const ModelConfig& config() const = 0;

  // Rollout: encoder once, then agents decoded in order with cached keys/values.
  // deterministic = greedy (argmax / mean) for evaluation.
  virtual void act(int32_t batch, const float* obs, const uint8_t* avail, CsrView graph, const ActRng& rng,
                   bool deterministic, const ActOut& out) = 0;

  // Update: teacher-forced forward over all agents at once, keeping what backward needs.
  // max_batch bounds B for evaluate (the activation arena is sized once from it).
  virtual void evaluate(const EvalIn& in, const EvalOut& out) = 0;
  // Accumulates parameter gradients (+=) into grads() from d(loss)/d(outputs) of the last
  // evaluate(); shapes as EvalOut.
  virtual void backward(const float* dlogp, const float* dentropy, const float* dvalue) = 0;
  // The two in one pass, chunk by chunk of samples: a chunk's forward writes its rows of `out`,
  // loss(s0, s1) turns them into its rows of `d`, and the chunk's backward runs while its
  // activations are still in cache (evaluate() then backward() write them all out to memory and
  // read them back). Same outputs and the same gradient bits as evaluate(in, out), the loss over
  // every row, then backward(d), MAT-GAT included: each chunk runs on rows shifted to its shard's
  // first chunk, and an env's GAT results do not depend on where it sits (kernels/gat.h). Runs
  // are bitwise at any thread count (the trainer uses this pass only). Every EvalOut array must be
  // given, and d.dlogp. It leaves nothing for a later backward() (which needs an evaluate()).
  virtual void evaluate_backward(const EvalIn& in, const EvalOut& out, const LossGrads& d, ChunkLoss loss) = 0;

  // The flat buffers: parameters, gradients and (for the trainer's Adam) nothing else.
  virtual std::span<float> params() = 0;
  virtual std::span<float> grads() = 0;
  virtual const std::vector<ParamTensor>& tensors() const = 0;
  // Parameters that take part in training (sum of sizes of tensors with trained = true).
  virtual size_t trained_param_count() const = 0;
  // The column order the attention kernels run in: "interleaved" (H = 4 heads of D = 16, unless
  // MATGAT_ATTENTION=natural) or "natural"; the function is the same either way.
  virtual const char* attention_order() const = 0;
};

// Builds MAT-GAT or MAT; `pool` is borrowed for splitting batch work (may be null).
// max_batch: the largest B evaluate() will see.
std::unique_ptr<Policy> make_policy(const ModelConfig& cfg, int32_t max_batch, ThreadPool* pool);

}  // namespace matgat
