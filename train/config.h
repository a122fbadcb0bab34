// The trainer's resolved configuration and the per-env defaults taken from MAT's scripts
// (PKU-MARL/Multi-Agent-Transformer mat/scripts/*.sh and mat/config.py), in one table.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace matgat {

struct TrainConfig {
  // what to train
  std::string env = "smac:3m";
  std::string model = "mat-gat";           // "mat-gat" | "mat"
  std::vector<std::string> disable_joint;  // cheetah joints whose actuators are disabled
  std::vector<std::pair<std::string, std::string>> env_opts;  // extra env key=value options
  int64_t steps = 0;        // num_env_steps: total env steps (each env step counts once)
  int32_t envs = 0;         // n_rollout_threads
  int32_t rollout = 0;      // episode_length: steps per env per update
  int32_t threads = 2;
  std::string obs = "auto";  // the form the env writes the observations in (vecenv/obs_rows.h
                             // obs_rows_chosen): auto (their nonzeros where that pays), rows, dense
  int64_t seed = 1;
  std::string run_dir;
  // PPO (mat_trainer.py)
  float lr = 0;
  int32_t ppo_epoch = 0;
  int32_t num_mini_batch = 0;
  float clip = 0;
  float entropy_coef = 0;
  float value_loss_coef = 1.0f;
  float max_grad_norm = 0;
  float huber_delta = 10.0f;
  float gamma = 0.99f;
  float gae_lambda = 0.95f;
  bool policy_active_masks = true;
  bool value_active_masks = false;
  bool bootstrap_on_timeout = false;
  bool value_norm = true;
  bool huber = true;
  bool clipped_value_loss = true;
  // model (config.py)
  int32_t n_embd = 64;
  int32_t n_block = 1;
  int32_t n_head = 1;
  // the update's linear layers: "fp32", or "bf16" (AVX512-BF16 only; ModelConfig::update_precision)
  std::string update_precision = "fp32";
  // run bookkeeping
  int32_t eval_interval = 0;    // updates between greedy evaluations (0 = only at the end)
  int32_t eval_episodes = 32;
  int32_t checkpoint_interval = 0;  // updates between checkpoints (0 = only at the end)
  int32_t keep_checkpoints = 3;
  bool progress = true;         // live progress line
  // data-parallel runs (train/dist/comm.h)
  float preempt_fraction = 0.6f;  // DD-PPO: stop the other ranks' rollouts once this fraction of
                                  // ranks is done (>= 25% of rollout kept); 0 or 1 = off
  float watchdog_seconds = 600;   // a phase (rollout, update, checkpoint ...) longer than this ends
                                  // the job naming the rank and the phase; 0 = off

  int64_t samples_per_update() const { return static_cast<int64_t>(envs) * rollout; }
  int64_t total_updates() const { return (steps + samples_per_update() - 1) / samples_per_update(); }
};

// One row of the defaults table: the values MAT's scripts use for an env (or env family).
struct EnvDefaults {
  const char* env;      // exact id, or "smac:*" for every SMAC map without its own row
  const char* source;   // where the values come from
  int64_t steps;
  int32_t envs, rollout, ppo_epoch, num_mini_batch;
  float clip, lr, entropy_coef, max_grad_norm;
  bool policy_active_masks, value_active_masks;
  int32_t eval_interval, eval_episodes, checkpoint_interval;
};

const std::vector<EnvDefaults>& env_defaults_table();
// The row for env id (exact match first, then its family); throws matgat::Error naming the env.
const EnvDefaults& env_defaults(const std::string& env);
// A config with every per-env value taken from the table (flags then override fields).
TrainConfig default_config(const std::string& env);

// Checks ranges and names; throws matgat::Error naming the key, the value and what was expected.
void validate(const TrainConfig& c);

// The config as a flat JSON object keyed by `matgat train` flag names, and back.
std::string config_to_json(const TrainConfig& c);
// update_precision, when not empty, replaces the file's value before validation (a resumed run may
// change it: the checkpoints hold fp32 parameters and Adam state either way).
TrainConfig config_from_json(const std::string& text, const std::string& source,
                             const std::string& update_precision = "");

}  // namespace matgat
