// The cheetah env's class, visible to its tests (which poke mjData to build known states).
#pragma once

#include <array>
#include <cstdint>
#include <exception>
#include <vector>

#include "core/rng.h"
#include "vecenv/cheetah/cheetah_model.h"
#include "vecenv/cheetah/cheetah_options.h"
#include "vecenv/vecenv.h"

namespace matgat::cheetah {

inline constexpr int kStateDim = 17;  // S: gym's obs, qpos[1:9] ++ qvel[0:9]

class CheetahEnv final : public VecEnv {
 public:
  CheetahEnv(const EnvOptions& opts, ThreadPool* pool);

  const EnvSpec& spec() const override { return spec_; }
  int32_t num_envs() const override { return n_envs_; }
  void reset(uint64_t seed, const StepOut& out) override;
  void step(const ActionsIn& actions, const StepOut& out) override;
  std::vector<std::pair<std::string, std::string>> describe() const override;
  bool set_auto_reset(bool on) override {
    auto_reset_ = on;
    return true;
  }

  const CheetahConfig& config() const { return cfg_; }
  const mjModel* model() const { return m_; }
  // Env e's mjData. step() keeps its state current (time, qpos, qvel, warm start, ctrl, warnings:
  // what the next mj_step reads) but runs MuJoCo in a per-worker mjData, so the derived fields
  // (xpos, contacts, efc_*, ...) are those of the last reset until update_derived(e).
  mjData* env_data(int e) { return env_data_[e].get(); }
  // Recomputes env e's derived fields from its state (mj_forward), e.g. before drawing it; the
  // state and so the env's future steps are unchanged.
  void update_derived(int e) { mj_forward(m_, env_data_[e].get()); }
  // Worker w's mjData: its maxuse_* counters cover every step that worker ran.
  const mjData* worker_data(int w) const { return worker_data_[w].get(); }
  int num_workers() const { return static_cast<int>(worker_data_.size()); }
  // Env e's per-agent obs (A, O) and state (S) from its current qpos/qvel.
  void observe(int e, float* obs, float* state) const;
  // Action values clipped to [-1, 1] since construction, over all envs.
  int64_t clipped_total() const;
  // Episodes ended by MuJoCo instability since construction, over all envs.
  int64_t unstable_total() const;

 private:
  void reset_env(int e);
  void step_env(mjData* hot, int e, const float* act, const StepOut& out);  // steps env e in `hot`
  void write_outputs(int e, const StepOut& out) const;
  void write_graph_rows(int e, const StepOut& out) const;
  void agent_obs(const mjData* d, int j, double* v) const;
  template <typename F>
  void for_each_env(F&& fn);  // fn(worker, e) over all envs, balanced over the pool's workers
  void check_out(const StepOut& out) const;

  CheetahConfig cfg_;
  EnvSpec spec_;
  const mjModel* m_ = nullptr;
  ThreadPool* pool_ = nullptr;
  int32_t n_envs_ = 0;
  uint64_t env_offset_ = 0;
  bool auto_reset_ = true;                        // off: a finished env waits for reset()
  int nnz_per_env_ = 0;
  std::array<int, kAgents> agent_actuator_{};     // (A) actuator driven by each agent
  std::array<bool, kAgents> agent_masked_{};      // (A) obs zeroed and edges dropped
  std::array<int, kAgents> graph_row_len_{};      // (A) neighbours incl. self, per agent
  std::array<int, kAgents * 3> graph_cols_{};     // (nnz_per_env) local agent ids, rows sorted
  std::array<int, kAgents> nbr_count_{};          // (A) obsk=1 neighbours
  std::array<std::array<int, 2>, kAgents> nbr_{}; // (A, 2) neighbours sorted by label
  std::vector<DataPtr> env_data_;                 // (E) each env's state (derived fields: see env_data)
  std::vector<DataPtr> worker_data_;              // (workers) the mjData each worker steps its envs in
  std::vector<Rng> env_rng_;                      // (E)
  std::vector<double> env_return_;                // (E) running episode return
  std::vector<int32_t> env_length_;               // (E) env steps in the running episode
  std::vector<int32_t> env_clipped_;              // (E) clipped action values this episode
  std::vector<int64_t> env_clipped_total_;        // (E)
  std::vector<int64_t> env_unstable_total_;       // (E)
  std::vector<std::exception_ptr> worker_error_;  // (workers) a MuJoCo error raised on a worker
};

}  // namespace matgat::cheetah
