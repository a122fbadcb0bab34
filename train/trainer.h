// The synchronous PPO trainer (DESIGN.md "Trainer", "One PPO iteration"): collect T steps from E
// envs into the rollout buffer, compute GAE, then P epochs x M minibatches of teacher-forced
// evaluate -> PPO loss -> backward -> clip -> Adam on the flat parameters. One thread pool is
// shared by the env and the model; every reduction the trainer does runs in a fixed order, so a
// run is the same at any thread count. After construction the loop allocates nothing.
#pragma once

#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "core/thread_pool.h"
#include "model/policy.h"
#include "train/checkpoint.h"
#include "train/config.h"
#include "train/dist/comm.h"
#include "train/metrics.h"
#include "train/optim.h"
#include "train/ppo.h"
#include "train/rollout_buffer.h"
#include "train/tb_writer.h"
#include "vecenv/vecenv.h"

namespace matgat {

// splitmix64 finaliser: derives independent seeds from (seed, purpose).
uint64_t mix_seed(uint64_t seed, uint64_t salt);

struct UpdateStats {
  double loss = 0, policy_loss = 0, value_loss = 0, entropy = 0, approx_kl = 0, clipfrac = 0, grad_norm = 0;
};

class Trainer {
 public:
  // Builds env, policy and buffers for cfg (validated). run_dir empty = write no files.
  Trainer(const TrainConfig& cfg, const std::string& run_dir);
  ~Trainer();

  // Env steps of one update over all ranks.
  int64_t global_samples() const { return cfg_.samples_per_update() * comm_->size(); }
  int64_t total_updates() const { return (cfg_.steps + global_samples() - 1) / global_samples(); }
  // Trains until cfg.steps env steps (over all ranks); stops early, with a checkpoint, on SIGINT/SIGTERM; `after_update(update)` runs after each update is fully
  // recorded (tests use it to stop or kill a run).
  void run(const std::function<void(int64_t)>& after_update = {});

  // The pieces of one iteration (public for tests and the benchmark).
  void collect_rollout();   // T env steps into the buffer, then the bootstrap values
  void compute_targets();   // GAE, returns, advantage normalisation
  UpdateStats update();     // P epochs x M minibatches
  void finish_iteration();  // counters, carry slot T, checkpoint/reset bookkeeping is in run()
  // PPO loss over the whole buffer with the current parameters (no state changes).
  double batch_loss();
  // Greedy evaluation: `episodes` episodes spread evenly over the eval envs.
  EvalSummary evaluate(int32_t episodes);
  // The eval envs as evaluate() builds and resets them (matgat eval --render replays them).
  EnvOptions eval_env_options() const;
  uint64_t eval_seed() const;

  CheckpointData snapshot() const;
  void restore(const CheckpointData& d);
  // Writes checkpoint_path(run_dir, update) and prunes old ones.
  void save_checkpoint_now();
  // Resets the envs to the episode starts of reset number `env_resets` (fresh runs, resumes and
  // checkpoint boundaries do this, so a resumed run sees the same episodes).
  void reset_envs();

  Policy& policy() { return *policy_; }
  const TrainConfig& config() const { return cfg_; }
  const EnvSpec& env_spec() const { return env_->spec(); }
  int64_t update_count() const { return update_; }
  int64_t env_steps() const { return env_steps_; }
  const ValueNorm& value_norm() const { return vn_; }
  const RolloutBuffer& buffer() const { return buf_; }
  const Minibatch& minibatch() const { return mb_; }
  const std::vector<MetricsRow>& history() const { return history_; }
  // Seconds spent this iteration in simulation, inference and update.
  double t_sim() const { return t_sim_; }
  double t_infer() const { return t_infer_; }
  double t_update() const { return t_update_; }
  // Of t_update(): seconds in the gradient allreduces (transfer and waiting for slower ranks).
  double t_allreduce() const { return t_allreduce_; }
  // Seconds this rank waited after its rollout for the other ranks' (with preemption on).
  double t_sync() const { return t_sync_; }
  // Data-parallel runs: steps of this rank's last rollout (T unless DD-PPO preemption cut it),
  // env steps of the last rollout over all ranks, and this rank's count of cut rollouts.
  int32_t rollout_steps() const { return steps_; }
  int64_t iteration_samples() const { return it_samples_; }
  int64_t cut_rollouts() const { return cut_rollouts_; }

 private:
  void init_data_parallel();
  void agree_on_rollout();
  void phase(const char* name, bool waits_for_others = false);
  void check_replicas();
  void guard_finite(std::span<const float> x, const char* what, int32_t epoch, int32_t mb) const;
  void record(const UpdateStats& u, double wall_update, const EvalSummary* ev);
  void write_report(const EvalSummary* final_eval);
  void print_progress(const MetricsRow& r, bool final_line);
  int64_t updates_estimate(const MetricsRow& r) const;

  TrainConfig cfg_;
  std::string run_dir_;
  uint64_t seed_ = 0;
  ThreadPool pool_;
  Communicator* comm_;  // the process group (one process without mpirun)
  bool writes_ = false; // this process writes the run directory (rank 0 with a run_dir)
  std::unique_ptr<VecEnv> env_;
  std::unique_ptr<VecEnv> eval_env_;
  std::unique_ptr<Policy> policy_;
  RolloutShape shape_;
  RolloutBuffer buf_;
  std::unique_ptr<RolloutBuffer> eval_buf_;
  Minibatch mb_;
  int32_t mb_size_ = 0;
  Buffer<int32_t> perm_;      // (T*E)
  Buffer<float> scratch_target_;  // (mb_size, A) normalised returns
  PpoLossParams loss_params_;
  GaeParams gae_params_;
  Adam adam_;
  ValueNorm vn_;
  // counters (checkpointed)
  int64_t update_ = 0;
  int64_t env_steps_ = 0;
  int64_t episodes_ = 0;
  int64_t env_resets_ = 0;
  double wall_before_ = 0;  // wall seconds of earlier processes of this run
  // this iteration's episode statistics
  int64_t it_episodes_ = 0;
  double it_wins_ = 0, it_return_ = 0, it_length_ = 0;
  double t_sim_ = 0, t_infer_ = 0, t_update_ = 0, t_allreduce_ = 0, t_sync_ = 0;
  // records
  std::vector<MetricsRow> history_;
  ProgressCsv csv_;
  TbWriter tb_;
  bool tty_ = false;
  double start_wall_ = 0;
  int64_t steps_at_start_ = 0;
  double shown_return_ = NAN, shown_win_ = NAN;  // progress line: latest finished episodes
  // data parallel: DD-PPO preemption of stragglers and the hung-rank watchdog
  std::unique_ptr<RolloutRace> race_;  // null when no rollout can be cut (1 rank, fraction off)
  std::unique_ptr<Watchdog> dog_;      // during run() when watchdog_seconds > 0
  int32_t preempt_needed_ = 0;         // other ranks done before this one stops early
  int32_t min_steps_ = 0;              // steps a cut rollout keeps (>= T/4, >= 1 sample per minibatch)
  int32_t steps_ = 0;                  // steps of the last rollout (T unless cut)
  int32_t mb_now_ = 0;                 // minibatch size of the last rollout (mb_size_ unless cut)
  int64_t it_samples_ = 0;             // env steps of the last rollout over all ranks
  int64_t it_cut_ranks_ = 0;           // ranks whose last rollout was cut
  float grad_weight_ = 1;              // this rank's minibatch share x ranks (exactly 1 unless cut)
  double vn_weight_ = 0;               // this rank's minibatch share (ValueNorm moments when cut)
  int64_t cut_rollouts_ = 0, cut_steps_kept_ = 0;
  // test hooks (environment): MATGAT_TEST_SLOW, MATGAT_TEST_HANG (see trainer.cpp)
  int32_t slow_ms_ = 0;
  std::string hang_phase_;
  int64_t hang_update_ = 1;
  int64_t working_update_ = 0;  // the update in progress (1-based), from its rollout to its checkpoint
};

// Builds the trainer for a `--resume DIR`: the newest usable checkpoint of DIR (falling back past
// corrupt ones with a warning on stderr), its config with `steps`/`threads` overridden when > 0
// and its update precision when `precision_override` is not empty.
std::unique_ptr<Trainer> resume_trainer(const std::string& run_dir, int64_t steps_override, int32_t threads_override,
                                        const std::string& precision_override = "");

}  // namespace matgat
