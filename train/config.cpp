#include "train/config.h"

#include <nlohmann/json.hpp>

#include "core/cpu.h"
#include "core/error.h"

namespace matgat {

const std::vector<EnvDefaults>& env_defaults_table() {
  // clang-format off
  static const std::vector<EnvDefaults> t = {
    // env               source                                                  steps    envs T   ep  mb  clip  lr    ent    gnorm pmask vmask  eval ev_ep ckpt
    {"smac:3m",          "matgat quick default (MAT has no 3m script; its PPO values from train_smac.sh)",
                                                                                   200000,  8, 100, 15, 1, 0.05f, 5e-4f, 0.01f, 10.f, true, false,  10, 32, 25},
    {"smac:6h_vs_8z",    "mat/scripts/train_smac.sh",                            10000000, 32, 100, 15, 1, 0.05f, 5e-4f, 0.01f, 10.f, true, false,  25, 32, 25},
    {"smac:*",           "mat/scripts/train_smac.sh values (no per-map script)",  10000000, 32, 100, 15, 1, 0.05f, 5e-4f, 0.01f, 10.f, true, false,  25, 32, 25},
    {"cheetah",          "mat/scripts/train_mujoco.sh (HalfCheetah-v2 6x1)",     10000000, 40, 100, 10, 40, 0.05f, 5e-5f, 0.001f, 0.5f, false, false, 25,  5, 25},
  };
  // clang-format on
  return t;
}

const EnvDefaults& env_defaults(const std::string& env) {
  for (const auto& d : env_defaults_table())
    if (env == d.env) return d;
  for (const auto& d : env_defaults_table())
    if (std::string(d.env) == "smac:*" && env.rfind("smac:", 0) == 0) return d;
  std::vector<std::string> names;
  for (const auto& d : env_defaults_table()) names.push_back(d.env);
  throw_unknown_name("env", env, names);
}

TrainConfig default_config(const std::string& env) {
  const EnvDefaults& d = env_defaults(env);
  TrainConfig c;
  c.env = env;
  c.steps = d.steps;
  c.envs = d.envs;
  c.rollout = d.rollout;
  c.ppo_epoch = d.ppo_epoch;
  c.num_mini_batch = d.num_mini_batch;
  c.clip = d.clip;
  c.lr = d.lr;
  c.entropy_coef = d.entropy_coef;
  c.max_grad_norm = d.max_grad_norm;
  c.policy_active_masks = d.policy_active_masks;
  c.value_active_masks = d.value_active_masks;
  c.eval_interval = d.eval_interval;
  c.eval_episodes = d.eval_episodes;
  c.checkpoint_interval = d.checkpoint_interval;
  return c;
}

namespace {

template <typename T>
void check_range(const char* key, T v, T lo, T hi) {
  if (!(v >= lo && v <= hi)) throw_config_error(key, cat(v), cat("a value in [", lo, ", ", hi, "]"));
}

}  // namespace

void validate(const TrainConfig& c) {
  if (c.model != "mat-gat" && c.model != "mat") throw_unknown_name("model", c.model, {"mat-gat", "mat"});
  if (c.obs != "auto" && c.obs != "rows" && c.obs != "dense") throw_unknown_name("obs", c.obs, {"auto", "rows", "dense"});
  check_range<int64_t>("steps", c.steps, 1, int64_t{1} << 40);
  check_range<int32_t>("envs", c.envs, 1, 4096);
  check_range<int32_t>("rollout", c.rollout, 1, 100000);
  check_range<int32_t>("threads", c.threads, 1, 256);
  check_range<float>("lr", c.lr, 0.f, 1.f);
  check_range<int32_t>("ppo-epoch", c.ppo_epoch, 1, 1000);
  check_range<int32_t>("num-mini-batch", c.num_mini_batch, 1, 1 << 20);
  if (c.num_mini_batch > c.envs * c.rollout)
    throw_config_error("num-mini-batch", cat(c.num_mini_batch), cat("at most envs * rollout = ", c.envs * c.rollout));
  check_range<float>("clip", c.clip, 0.f, 1.f);
  check_range<float>("entropy-coef", c.entropy_coef, 0.f, 10.f);
  check_range<float>("value-loss-coef", c.value_loss_coef, 0.f, 100.f);
  check_range<float>("max-grad-norm", c.max_grad_norm, 1e-6f, 1e6f);
  check_range<float>("huber-delta", c.huber_delta, 1e-6f, 1e6f);
  check_range<float>("gamma", c.gamma, 0.f, 1.f);
  check_range<float>("gae-lambda", c.gae_lambda, 0.f, 1.f);
  check_range<int32_t>("n-embd", c.n_embd, 1, 4096);
  check_range<int32_t>("n-block", c.n_block, 1, 64);
  check_range<int32_t>("n-head", c.n_head, 1, 64);
  if (c.n_embd % c.n_head != 0) throw_config_error("n-head", cat(c.n_head), cat("a divisor of n-embd = ", c.n_embd));
  check_update_precision(c.update_precision, "update-precision");
  check_range<int32_t>("eval-interval", c.eval_interval, 0, 1 << 30);
  check_range<int32_t>("eval-episodes", c.eval_episodes, 0, 1 << 20);
  check_range<int32_t>("checkpoint-interval", c.checkpoint_interval, 0, 1 << 30);
  check_range<int32_t>("keep-checkpoints", c.keep_checkpoints, 1, 1000);
  check_range<float>("preempt-fraction", c.preempt_fraction, 0.f, 1.f);
  check_range<float>("watchdog-seconds", c.watchdog_seconds, 0.f, 1e6f);
  if (!c.disable_joint.empty() && c.env != "cheetah")
    throw_config_error("disable-joint", c.disable_joint.front(), "only with --env cheetah");
}

std::string config_to_json(const TrainConfig& c) {
  nlohmann::ordered_json j;
  j["env"] = c.env;
  j["model"] = c.model;
  // empty lists are left out, so the output works as a --config file
  if (!c.disable_joint.empty()) j["disable-joint"] = c.disable_joint;
  std::vector<std::string> kv;
  for (const auto& [k, v] : c.env_opts) kv.push_back(k + "=" + v);
  if (!kv.empty()) j["env-opt"] = kv;
  j["steps"] = c.steps;
  j["envs"] = c.envs;
  j["rollout"] = c.rollout;
  j["threads"] = c.threads;
  j["seed"] = c.seed;
  j["run-dir"] = c.run_dir;
  j["lr"] = c.lr;
  j["ppo-epoch"] = c.ppo_epoch;
  j["num-mini-batch"] = c.num_mini_batch;
  j["clip"] = c.clip;
  j["entropy-coef"] = c.entropy_coef;
  j["value-loss-coef"] = c.value_loss_coef;
  j["max-grad-norm"] = c.max_grad_norm;
  j["huber-delta"] = c.huber_delta;
  j["gamma"] = c.gamma;
  j["gae-lambda"] = c.gae_lambda;
  j["policy-active-masks"] = c.policy_active_masks;
  j["value-active-masks"] = c.value_active_masks;
  j["bootstrap-on-timeout"] = c.bootstrap_on_timeout;
  j["value-norm"] = c.value_norm;
  j["obs"] = c.obs;
  j["huber"] = c.huber;
  j["clipped-value-loss"] = c.clipped_value_loss;
  j["n-embd"] = c.n_embd;
  j["n-block"] = c.n_block;
  j["n-head"] = c.n_head;
  j["update-precision"] = c.update_precision;
  j["eval-interval"] = c.eval_interval;
  j["eval-episodes"] = c.eval_episodes;
  j["checkpoint-interval"] = c.checkpoint_interval;
  j["keep-checkpoints"] = c.keep_checkpoints;
  j["progress"] = c.progress;
  j["preempt-fraction"] = c.preempt_fraction;
  j["watchdog-seconds"] = c.watchdog_seconds;
  return j.dump(2) + "\n";
}

TrainConfig config_from_json(const std::string& text, const std::string& source, const std::string& update_precision) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception& e) {
    throw Error(cat("config '", source, "': not valid JSON (", e.what(), ")"));
  }
  if (!j.is_object() || !j.contains("env")) throw Error(cat("config '", source, "': expected an object with 'env'"));
  TrainConfig c = default_config(j["env"].get<std::string>());
  const auto get = [&](const char* key, auto& field) {
    if (!j.contains(key)) return;
    try {
      j.at(key).get_to(field);
    } catch (const std::exception&) {
      throw Error(cat("config '", source, "': key '", key, "' has the wrong type (", j.at(key).dump(), ")"));
    }
  };
  get("model", c.model);
  get("disable-joint", c.disable_joint);
  std::vector<std::string> kv;
  get("env-opt", kv);
  for (const auto& s : kv) {
    const auto p = s.find('=');
    if (p == std::string::npos) throw Error(cat("config '", source, "': env-opt '", s, "': expected key=value"));
    c.env_opts.emplace_back(s.substr(0, p), s.substr(p + 1));
  }
  get("steps", c.steps);
  get("envs", c.envs);
  get("rollout", c.rollout);
  get("threads", c.threads);
  get("seed", c.seed);
  get("run-dir", c.run_dir);
  get("lr", c.lr);
  get("ppo-epoch", c.ppo_epoch);
  get("num-mini-batch", c.num_mini_batch);
  get("clip", c.clip);
  get("entropy-coef", c.entropy_coef);
  get("value-loss-coef", c.value_loss_coef);
  get("max-grad-norm", c.max_grad_norm);
  get("huber-delta", c.huber_delta);
  get("gamma", c.gamma);
  get("gae-lambda", c.gae_lambda);
  get("policy-active-masks", c.policy_active_masks);
  get("value-active-masks", c.value_active_masks);
  get("bootstrap-on-timeout", c.bootstrap_on_timeout);
  get("value-norm", c.value_norm);
  get("obs", c.obs);
  get("huber", c.huber);
  get("clipped-value-loss", c.clipped_value_loss);
  get("n-embd", c.n_embd);
  get("n-block", c.n_block);
  get("n-head", c.n_head);
  get("update-precision", c.update_precision);
  get("eval-interval", c.eval_interval);
  get("eval-episodes", c.eval_episodes);
  get("checkpoint-interval", c.checkpoint_interval);
  get("keep-checkpoints", c.keep_checkpoints);
  get("progress", c.progress);
  get("preempt-fraction", c.preempt_fraction);
  get("watchdog-seconds", c.watchdog_seconds);
  if (!update_precision.empty()) c.update_precision = update_precision;
  validate(c);
  return c;
}

}  // namespace matgat
