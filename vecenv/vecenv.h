// The batched environment interface (DESIGN.md "Contracts: Batched env").
//
// An env owns E copies of one scenario and steps them together. reset() and step() write into
// caller-owned structure-of-arrays buffers (StepOut), one contiguous slice per field, so the
// rollout buffer can hand its slot t straight to the env. Finished envs reset themselves inside
// step(): the outputs are then the new episode's first observation, and the finished episode's
// statistics are in `info[e]` with info[e].finished = 1. Terminated (a real end) and truncated
// (the time limit) are separate. Given the seed and the actions, every output is identical at
// any thread count.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "kernels/csr_view.h"

namespace matgat {

class ThreadPool;

struct EnvSpec {
  std::string name;          // "smac:3m", "cheetah"
  int32_t n_agents = 0;      // A
  int32_t obs_dim = 0;       // O: per-agent observation width (the layout the env was built with)
  int32_t state_dim = 0;     // S: global state width (0 when the env has none)
  int32_t action_dim = 0;    // K: discrete action count, or continuous action width per agent
  bool discrete = true;
  int32_t episode_limit = 0; // agent steps before truncation
  // The most nonzeros one observation row can hold; > 0: the env can also write its observations
  // as their nonzeros (StepOut::obs_rows, vecenv/obs_rows.h), 0: dense rows only.
  int32_t obs_row_nnz = 0;
  // How the env counts a time-limit end for value targets: true = bootstrap from V(s_T)
  // (a real truncation), false = treat as terminal (what MAT does). The trainer may override.
  bool bootstrap_on_timeout = false;
};

// Statistics of an episode that ended on this step (finished == 1), else all zero.
struct EpisodeInfo {
  float episode_return = 0;  // undiscounted team return
  int32_t episode_length = 0;
  uint8_t finished = 0;
  uint8_t won = 0;           // SMAC: battle won; cheetah: always 0
  uint8_t timeout = 0;       // ended by the episode limit
  uint8_t sim_unstable = 0;  // cheetah: ended because MuJoCo went unstable
  int32_t dead_allies = 0;   // SMAC
  int32_t dead_enemies = 0;  // SMAC
  int32_t invalid_actions = 0;  // actions clipped or replaced, over the episode
};

// The observations as their nonzeros, env by env: env e's A rows packed in a block of its own of
// cap = obs_env_cap(spec) entries (vecenv/obs_rows.h), row i of env e at entries
// [row_ptr[e*(A+1) + i], row_ptr[e*(A+1) + i + 1]) of that block, columns ascending. The entries
// are exactly those of the dense row that are not +-0 (NaN and Inf kept): what compress_rows
// (kernels/sparse_rows.h) keeps of the env's A dense rows, so the two forms carry the same values.
struct ObsRowsOut {
  int32_t* row_ptr = nullptr;  // (E, A + 1) offsets within the env's block, row_ptr[e*(A+1)] = 0
  int32_t* col = nullptr;      // (E, cap)
  float* val = nullptr;        // (E, cap)
};

// Caller-owned outputs for the E envs. Pointers may be null where the field is not wanted
// (state, graph); reward, terminated, truncated, info and active are always written, and the
// observations in exactly one form: obs (dense), or obs_rows when spec().obs_row_nnz > 0.
struct StepOut {
  float* obs = nullptr;          // (E, A, O) dense; null when obs_rows is set
  ObsRowsOut obs_rows;           // the nonzeros form; row_ptr null = not wanted
  float* state = nullptr;        // (E, S), may be null
  uint8_t* avail = nullptr;      // (E, A, K) discrete only: 1 = action allowed; may be null for continuous
  uint8_t* active = nullptr;     // (E, A) 1 = agent alive this step (MAT's active_masks)
  float* reward = nullptr;       // (E) team reward of the step just taken (0 after reset)
  uint8_t* terminated = nullptr; // (E) episode ended for real (win, loss, draw)
  uint8_t* truncated = nullptr;  // (E) episode ended by the time limit
  EpisodeInfo* info = nullptr;   // (E)
  CsrOut graph;                  // over E*A nodes; row_ptr null = not wanted
};

// Actions for the E envs: exactly one of the two is set, by spec().discrete.
struct ActionsIn {
  const int32_t* discrete = nullptr;  // (E, A) action ids
  const float* continuous = nullptr;  // (E, A, K)
};

class VecEnv {
 public:
  virtual ~VecEnv() = default;
  virtual const EnvSpec& spec() const = 0;
  virtual int32_t num_envs() const = 0;
  // Starts every env's first episode; env e draws from the counter-based RNG stream of
  // (seed, env_offset + e), so ranks with distinct offsets never share episodes.
  virtual void reset(uint64_t seed, const StepOut& out) = 0;
  // Advances every env one agent step.
  virtual void step(const ActionsIn& actions, const StepOut& out) = 0;
  // Auto-reset (on by default): off keeps a finished env in its terminal state, outputs and
  // info[e] until the caller's next reset(), so a render can show the last frame; stepping it
  // again plays on from that state. Returns whether the env does what was asked.
  virtual bool set_auto_reset(bool on) { return on; }
  // Extra facts for `matgat info --env` (name, value), beyond the EnvSpec fields.
  virtual std::vector<std::pair<std::string, std::string>> describe() const { return {}; }
};

// Per-env options, parsed from "key=value" pairs or the JSON config (see each env's docs).
struct EnvOptions {
  std::string id;              // "smac:MAP" or "cheetah"
  int32_t num_envs = 1;
  uint64_t env_offset = 0;     // first global env index of this process (MPI rank * E)
  std::vector<std::pair<std::string, std::string>> kv;  // env-specific options, validated by the env
};

// Builds the env named by opts.id; an unknown id or option throws matgat::Error naming it and
// the closest valid name. `pool` is borrowed for stepping (may be null: single-threaded).
std::unique_ptr<VecEnv> make_vecenv(const EnvOptions& opts, ThreadPool* pool);

// The env ids make_vecenv accepts ("smac:3m", ..., "cheetah").
std::vector<std::string> vecenv_ids();

}  // namespace matgat
