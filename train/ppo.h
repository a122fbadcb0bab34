// PPO as MAT trains it (PKU-MARL/Multi-Agent-Transformer: mat/algorithms/mat/mat_trainer.py,
// mat/utils/shared_buffer.py, mat/utils/valuenorm.py): GAE per agent with MAT's masks, the value
// normaliser, advantage normalisation over active agents, and the clipped PPO loss with its
// analytic gradient with respect to the model's outputs (log-probs, entropies, values).
#pragma once

#include <cstddef>
#include <cstdint>

namespace matgat {

// MAT's ValueNorm (use_valuenorm True, per_element_update False): debiased running mean and
// mean-square of the returns, beta 0.99999, eps 1e-5, variance clamped at >= 1e-2. MAT keeps the
// statistics in float32; we keep them in double (same update rule, less rounding).
struct ValueNorm {
  double beta = 0.99999;
  double eps = 1e-5;
  double var_floor = 1e-2;
  double running_mean = 0;
  double running_mean_sq = 0;
  double debias = 0;

  // One update from a batch of n returns (the mean over the whole batch, MAT's norm_axes = 1).
  void update(const float* x, size_t n);
  // The same update from the batch's mean and mean-square (averaged over ranks first under MPI).
  void update_moments(double batch_mean, double batch_mean_sq);
  // Mean and mean-square of x (n), summed in double in index order.
  static void moments(const float* x, size_t n, double* mean, double* mean_sq);
  double mean() const;
  double var() const;
  // (x - mean) / sqrt(var) into out (n); out may alias x.
  void normalize(const float* x, size_t n, float* out) const;
  // x * sqrt(var) + mean into out (n); out may alias x.
  void denormalize(const float* x, size_t n, float* out) const;
};

struct GaeParams {
  float gamma = 0.99f;
  float lambda = 0.95f;
  // false (MAT): a time-limit end is terminal, like a real one. true: the step's target bootstraps
  // through the truncation with gamma * V(s_t) — the value of the last state seen in the episode,
  // because the env resets inside step() and the final state is never observed.
  bool bootstrap_on_timeout = false;
};

// GAE per agent (MAT's SharedReplayBuffer.compute_returns with value normalisation):
//   m_{t+1} = 0 when env e's episode ended at step t (terminated or truncated), else 1
//   delta_t = r_t + gamma * V_{t+1} * m_{t+1} - V_t,   gae_t = delta_t + gamma * lambda * m_{t+1} * gae_{t+1}
//   R_t = gae_t + V_t,  A_t = R_t - V_t   (V denormalised)
void compute_gae(int32_t T, int32_t E, int32_t A, const GaeParams& p,
                 const float* value,        // (T+1, E, A) denormalised
                 const float* reward,       // (T, E) team reward, the same for every agent
                 const uint8_t* terminated, // (T, E)
                 const uint8_t* truncated,  // (T, E)
                 float* returns,            // (T, E, A)
                 float* advantages);        // (T, E, A)

// MAT's advantage normalisation: mean and (population) std over active entries only (nanmean /
// nanstd of the entries with active_masks == 1), then (A - mean) / (std + 1e-5) for all entries.
// Returns false if no entry is active (advantages left unchanged).
bool normalize_advantages(float* adv, const uint8_t* active, size_t n);
// The same in three steps, so ranks can sum their partial statistics in between:
// sums = {sum over active, active count}; then sq = sum over active of (a - mean)^2.
void advantage_sums(const float* adv, const uint8_t* active, size_t n, double sums[2]);
double advantage_sq(const float* adv, const uint8_t* active, size_t n, double mean);
void apply_advantage_norm(float* adv, size_t n, double mean, double std);

struct PpoLossParams {
  float clip = 0.05f;           // clip_param: the ratio clip and the value clip
  float value_coef = 1.0f;      // value_loss_coef
  float entropy_coef = 0.01f;   // entropy_coef
  float huber_delta = 10.0f;    // huber_delta
  bool use_huber = true;        // use_huber_loss
  bool use_clipped_value = true;  // use_clipped_value_loss
  bool policy_active_masks = true;  // use_policy_active_masks (policy loss and entropy)
  bool value_active_masks = false;  // use_value_active_masks (the scripts turn it off)
};

// One minibatch: n = B * A agent entries, kd = 1 (discrete) or K (continuous, per action dim).
struct PpoLossIn {
  size_t n = 0;
  int32_t kd = 1;
  const float* logp = nullptr;      // (n, kd) new log-probs
  const float* old_logp = nullptr;  // (n, kd)
  const float* entropy = nullptr;   // (n, kd)
  const float* value = nullptr;     // (n) new normalised value
  const float* old_value = nullptr; // (n) rollout's normalised value
  const float* target = nullptr;    // (n) normalised return
  const float* adv = nullptr;       // (n) normalised advantage
  const uint8_t* active = nullptr;  // (n) MAT's active_masks
};

struct PpoLossOut {
  double loss = 0;         // policy_loss - entropy_coef * entropy + value_coef * value_loss
  double policy_loss = 0;
  double value_loss = 0;
  double entropy = 0;
  double approx_kl = 0;    // mean of (r - 1) - log r (CleanRL's estimator), over the policy mask
  double clipfrac = 0;     // fraction with |r - 1| > clip, over the policy mask
};

// Forward of the loss and, when d* are non-null (all three or none), d(loss)/d(logp, entropy,
// value) written (=, not +=).
PpoLossOut ppo_loss(const PpoLossIn& in, const PpoLossParams& p, float* dlogp, float* dentropy, float* dvalue);

// The loss's means over the minibatch divide by these (active counts, or entry counts); they
// depend on the active masks only, so they are known before the outputs are.
struct PpoLossNorm {
  double pol_den = 1, val_den = 1, ent_den = 1;
};
PpoLossNorm ppo_loss_norm(const PpoLossIn& in, const PpoLossParams& p);
// d(loss)/d(logp, entropy, value) of the agent entries [j0, j1) only, from their outputs: the
// values ppo_loss writes there (a fused evaluate + backward asks for them chunk by chunk).
void ppo_loss_grad(const PpoLossIn& in, const PpoLossParams& p, const PpoLossNorm& nm, size_t j0, size_t j1,
                   float* dlogp, float* dentropy, float* dvalue);

// Huber loss of MAT's util.py: e^2/2 inside |e| <= d, d(|e| - d/2) outside.
double huber(double e, double d);

}  // namespace matgat
