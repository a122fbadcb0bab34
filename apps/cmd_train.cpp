// `matgat train`: MAT-GAT or MAT trained by PPO on a built-in simulator (issue 7).
// Every PPO value defaults per env from MAT's scripts (train/config.h's table); flags override,
// and MAT's own flag names (--ppo_epoch, --clip_param, ...) are accepted as aliases — including
// its store_false switches, where passing --use_value_active_masks turns the feature OFF.
#include <sys/stat.h>

#include <algorithm>
#include <cstdio>
#include <ctime>
#include <random>
#include <string>
#include <vector>

#include "apps/cli.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "train/config.h"
#include "train/dist/comm.h"
#include "vecenv/vecenv.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/trainer.h"
#endif

namespace matgat {
namespace {

// Values as typed; per-env ones are applied only when given (count() > 0).
struct TrainArgs {
  std::string env = "smac:3m", model = "mat-gat", run_dir, resume, obs = "auto", update_precision = "fp32";
  std::vector<std::string> disable_joint, env_opts;
  int64_t steps = 0, seed = 1;
  int32_t envs = 0, rollout = 0, threads = 0, ppo_epoch = 0, num_mini_batch = 0, n_embd = 64, n_block = 1, n_head = 1;
  float lr = 0, clip = 0, entropy_coef = 0, value_loss_coef = 1, max_grad_norm = 0, huber_delta = 10, gamma = 0.99f,
        gae_lambda = 0.95f;
  int32_t eval_interval = 0, eval_episodes = 0, checkpoint_interval = 0, keep_checkpoints = 3;
  bool policy_masks = true, value_masks = false, bootstrap = false, value_norm = true, huber = true, clipped = true;
  bool progress = true, print_config = false;
  float preempt_fraction = 0.6f, watchdog_seconds = 600;
  // MAT's store_false switches: present = off
  bool mat_no_policy_masks = false, mat_no_value_masks = false, mat_no_valuenorm = false, mat_no_huber = false,
       mat_no_clipped = false;
  std::vector<std::pair<CLI::Option*, std::function<void(TrainConfig&)>>> apply;
};

template <typename T>
CLI::Option* per_env(CLI::App& c, TrainArgs& a, const std::string& names, T& v, T TrainConfig::*field,
                     const std::string& help, const std::string& defaults) {
  CLI::Option* o = c.add_option(names, v, help + " [default: " + defaults + "]");
  o->default_str("");
  a.apply.emplace_back(o, [&v, field](TrainConfig& cfg) { cfg.*field = v; });
  return o;
}

template <typename T>
CLI::Option* fixed(CLI::App& c, TrainArgs& a, const std::string& names, T& v, T TrainConfig::*field,
                   const std::string& help) {
  CLI::Option* o = c.add_option(names, v, help);
  a.apply.emplace_back(o, [&v, field](TrainConfig& cfg) { cfg.*field = v; });
  return o;
}

CLI::Option* bool_opt(CLI::App& c, TrainArgs& a, const std::string& name, bool& v, bool TrainConfig::*field,
                      const std::string& help) {
  CLI::Option* o = add_bool_flag(c, name, v, help);
  a.apply.emplace_back(o, [&v, field](TrainConfig& cfg) { cfg.*field = v; });
  return o;
}

void add_mat_switch(CLI::App& c, TrainArgs& a, const std::string& name, bool& v, bool TrainConfig::*field) {
  CLI::Option* o = c.add_flag("--" + name, v, "MAT alias (store_false): passing it turns the feature off");
  o->group("MAT aliases");
  a.apply.emplace_back(o, [field](TrainConfig& cfg) { cfg.*field = false; });
}

std::string default_run_dir(const TrainConfig& c) {
  std::string env = c.env;
  for (char& ch : env)
    if (ch == ':' || ch == '/') ch = '_';
  char t[32];
  // under mpirun every rank names the run by rank 0's clock
  int64_t stamp = std::time(nullptr);
  Communicator::world().broadcast(&stamp, sizeof stamp);
  const std::time_t now = static_cast<std::time_t>(stamp);
  std::strftime(t, sizeof t, "%Y%m%d-%H%M%S", std::gmtime(&now));
  return cat("runs/", env, "__", c.model, "__", c.seed, "__", t);
}

TrainConfig resolve(const TrainArgs& a) {
  const auto ids = vecenv_ids();
  if (std::find(ids.begin(), ids.end(), a.env) == ids.end()) {
    if (ids.empty()) throw Error(cat("unknown env '", a.env, "': this build has no simulators"));
    throw_unknown_name("env", a.env, ids);
  }
  TrainConfig c = default_config(a.env);
  c.threads = ThreadPool::hardware_cores() < 2 ? 1 : 2;
  for (const auto& [opt, fn] : a.apply)
    if (opt->count()) fn(c);
  c.env = a.env;
  c.model = a.model;
  c.disable_joint = a.disable_joint;
  for (const auto& kv : a.env_opts) {
    const auto p = kv.find('=');
    if (p == std::string::npos) throw_config_error("env-opt", kv, "key=value");
    c.env_opts.emplace_back(kv.substr(0, p), kv.substr(p + 1));
  }
  if (c.seed < 0) {
    // drawn once by rank 0 and shared: every replica must start from the same parameters
    c.seed = static_cast<int64_t>(std::random_device{}() & 0x7fffffff);
    Communicator::world().broadcast(&c.seed, sizeof c.seed);
    if (Communicator::world().is_root()) std::printf("seed: %lld (drawn at random)\n", static_cast<long long>(c.seed));
  }
  c.run_dir = a.run_dir.empty() ? default_run_dir(c) : a.run_dir;
  validate(c);
  return c;
}

int run_train(TrainArgs& a, CLI::App* cmd) {
#ifdef MATGAT_HAVE_TRAINER
  if (!a.resume.empty()) {
    for (const auto& [opt, fn] : a.apply)
      if (opt->count() && opt->get_lnames()[0] != "steps" && opt->get_lnames()[0] != "threads" &&
          opt->get_lnames()[0] != "update-precision")
        std::fprintf(stderr, "matgat: warning: --%s is ignored with --resume (the run keeps its config)\n",
                     opt->get_lnames()[0].c_str());
    auto t = resume_trainer(a.resume, cmd->get_option("--steps")->count() ? a.steps : 0,
                            cmd->get_option("--threads")->count() ? a.threads : 0,
                            cmd->get_option("--update-precision")->count() ? a.update_precision : "");
    t->run();
    if (Communicator::world().is_root()) std::printf("run directory: %s\n", a.resume.c_str());
    return 0;
  }
  const TrainConfig c = resolve(a);
  if (a.print_config) {
    std::printf("%s", config_to_json(c).c_str());
    return 0;
  }
  // the run's header and footer once, from rank 0 (every rank prints its own replica check)
  const bool root = Communicator::world().is_root();
  if (root) {
    std::printf("matgat train: %s on %s, %lld env steps, %d envs x %d steps per update, %d threads, seed %lld\n",
                c.model.c_str(), c.env.c_str(), static_cast<long long>(c.steps), c.envs, c.rollout, c.threads,
                static_cast<long long>(c.seed));
    std::printf("run directory: %s\n", c.run_dir.c_str());
  }
  Trainer t(c, c.run_dir);
  t.run();
  if (root) std::printf("report: %s/report.html\n", c.run_dir.c_str());
  return 0;
#else
  (void)cmd;
  const TrainConfig c = resolve(a);
  if (a.print_config) {
    std::printf("%s", config_to_json(c).c_str());
    return 0;
  }
  return not_built_yet("matgat train", "the model (model/) is not in this build");
#endif
}

void add_train(CLI::App& root, CommandTable& table) {
  static TrainArgs a;
  CLI::App* c = root.add_subcommand("train", "Train MAT-GAT or MAT by PPO on a built-in simulator");
  c->add_option("--env", a.env, "smac:MAP or cheetah");
  c->add_option("--model", a.model, "mat-gat | mat")->check(CLI::IsMember({"mat-gat", "mat"}));
  c->add_option("--disable-joint", a.disable_joint, "cheetah: joint whose actuator is disabled (the paper's experiment)")
      ->delimiter(',');
  c->add_option("--env-opt", a.env_opts, "extra env option key=value (repeatable; see `matgat info --env`)")
      ->delimiter(',');
  per_env(*c, a, "--steps,--num_env_steps", a.steps, &TrainConfig::steps, "total env steps",
          "3m 2e5, other SMAC maps and cheetah 1e7")->check(CLI::Range(int64_t{1}, int64_t{1} << 40));
  per_env(*c, a, "--envs,--n_rollout_threads", a.envs, &TrainConfig::envs, "parallel envs",
          "3m 8, SMAC 32, cheetah 40")->check(CLI::Range(1, 4096));
  per_env(*c, a, "--rollout,--episode_length", a.rollout, &TrainConfig::rollout, "steps per env per update", "100")
      ->check(CLI::Range(1, 100000));
  per_env(*c, a, "--threads", a.threads, &TrainConfig::threads, "worker threads (one pool: envs and model)",
          "2, or 1 on a 1-core machine")->check(CLI::Range(1, 256));
  fixed(*c, a, "--seed", a.seed, &TrainConfig::seed, "seed of every random stream; negative = random (printed)");
  c->add_option("--run-dir", a.run_dir, "where the run is written [default: runs/{env}__{model}__{seed}__{time}]");
  c->add_option("--resume", a.resume, "continue the run in DIR from its newest usable checkpoint");
  per_env(*c, a, "--lr", a.lr, &TrainConfig::lr, "Adam learning rate (eps 1e-5)", "SMAC 5e-4, cheetah 5e-5")
      ->check(CLI::Range(0.0f, 1.0f));
  per_env(*c, a, "--ppo-epoch,--ppo_epoch", a.ppo_epoch, &TrainConfig::ppo_epoch, "epochs per update",
          "SMAC 15, cheetah 10")->check(CLI::Range(1, 1000));
  per_env(*c, a, "--num-mini-batch,--num_mini_batch", a.num_mini_batch, &TrainConfig::num_mini_batch,
          "minibatches per epoch", "SMAC 1, cheetah 40")->check(CLI::Range(1, 1 << 20));
  per_env(*c, a, "--clip,--clip_param", a.clip, &TrainConfig::clip, "PPO ratio clip and value clip", "0.05")
      ->check(CLI::Range(0.0f, 1.0f));
  per_env(*c, a, "--entropy-coef,--entropy_coef", a.entropy_coef, &TrainConfig::entropy_coef, "entropy bonus",
          "SMAC 0.01, cheetah 0.001")->check(CLI::Range(0.0f, 10.0f));
  fixed(*c, a, "--value-loss-coef,--value_loss_coef", a.value_loss_coef, &TrainConfig::value_loss_coef,
        "value loss coefficient")->check(CLI::Range(0.0f, 100.0f));
  per_env(*c, a, "--max-grad-norm,--max_grad_norm", a.max_grad_norm, &TrainConfig::max_grad_norm,
          "global gradient-norm clip", "SMAC 10, cheetah 0.5")->check(CLI::Range(1e-6f, 1e6f));
  fixed(*c, a, "--huber-delta,--huber_delta", a.huber_delta, &TrainConfig::huber_delta, "Huber delta of the value loss")
      ->check(CLI::Range(1e-6f, 1e6f));
  fixed(*c, a, "--gamma", a.gamma, &TrainConfig::gamma, "discount")->check(CLI::Range(0.0f, 1.0f));
  fixed(*c, a, "--gae-lambda,--gae_lambda", a.gae_lambda, &TrainConfig::gae_lambda, "GAE lambda")
      ->check(CLI::Range(0.0f, 1.0f));
  bool_opt(*c, a, "policy-active-masks", a.policy_masks, &TrainConfig::policy_active_masks,
           "mask dead agents out of the policy loss and entropy (SMAC on, cheetah off)");
  bool_opt(*c, a, "value-active-masks", a.value_masks, &TrainConfig::value_active_masks,
           "mask dead agents out of the value loss (MAT's scripts: off)");
  bool_opt(*c, a, "bootstrap-on-timeout", a.bootstrap, &TrainConfig::bootstrap_on_timeout,
           "bootstrap GAE through time-limit ends (MAT, every env: off = the time limit is terminal)");
  bool_opt(*c, a, "value-norm", a.value_norm, &TrainConfig::value_norm, "MAT's ValueNorm on the returns");
  fixed(*c, a, "--obs", a.obs, &TrainConfig::obs,
        "observations from the env as auto (their nonzeros where that pays: same values, fewer bytes), rows or dense")
      ->check(CLI::IsMember({"auto", "rows", "dense"}));
  bool_opt(*c, a, "huber", a.huber, &TrainConfig::huber, "Huber value loss (off = squared error)");
  bool_opt(*c, a, "clipped-value-loss", a.clipped, &TrainConfig::clipped_value_loss, "PPO-clipped value loss");
  fixed(*c, a, "--n-embd,--n_embd", a.n_embd, &TrainConfig::n_embd, "model width")->check(CLI::Range(1, 4096));
  fixed(*c, a, "--n-block,--n_block", a.n_block, &TrainConfig::n_block, "encoder/decoder blocks")->check(CLI::Range(1, 64));
  fixed(*c, a, "--n-head,--n_head", a.n_head, &TrainConfig::n_head, "attention heads")->check(CLI::Range(1, 64));
  fixed(*c, a, "--update-precision", a.update_precision, &TrainConfig::update_precision,
        "the update's linear layers (K, N in [17, 128]) in fp32 or bf16 (AVX512-BF16 only; act() stays fp32) "
        "[default: fp32]");
  per_env(*c, a, "--eval-interval,--eval_interval", a.eval_interval, &TrainConfig::eval_interval,
          "updates between greedy evaluations (0 = only at the end)", "3m 10, others 25")->check(CLI::Range(0, 1 << 30));
  per_env(*c, a, "--eval-episodes,--eval_episodes", a.eval_episodes, &TrainConfig::eval_episodes,
          "episodes per evaluation (0 = none)", "SMAC 32, cheetah 5")->check(CLI::Range(0, 1 << 20));
  per_env(*c, a, "--checkpoint-interval", a.checkpoint_interval, &TrainConfig::checkpoint_interval,
          "updates between checkpoints (also at the end)", "25")->check(CLI::Range(0, 1 << 30));
  fixed(*c, a, "--keep-checkpoints", a.keep_checkpoints, &TrainConfig::keep_checkpoints, "checkpoints kept")
      ->check(CLI::Range(1, 1000));
  bool_opt(*c, a, "progress", a.progress, &TrainConfig::progress, "print a progress line per update");
  fixed(*c, a, "--preempt-fraction", a.preempt_fraction, &TrainConfig::preempt_fraction,
        "mpirun: once this fraction of ranks has its rollout, the others stop early keeping >= 25% of it "
        "(DD-PPO); 0 or 1 = off; needs a fraction of at most (ranks-1)/ranks, so off with 1 rank and, at 0.6, 2 ranks [default: 0.6]")
      ->check(CLI::Range(0.0f, 1.0f));
  fixed(*c, a, "--watchdog-seconds", a.watchdog_seconds, &TrainConfig::watchdog_seconds,
        "end the job (naming the rank and phase) when one phase of an update lasts longer; 0 = off [default: 600]")
      ->check(CLI::Range(0.0f, 1e6f));
  add_mat_switch(*c, a, "use_policy_active_masks", a.mat_no_policy_masks, &TrainConfig::policy_active_masks);
  add_mat_switch(*c, a, "use_value_active_masks", a.mat_no_value_masks, &TrainConfig::value_active_masks);
  add_mat_switch(*c, a, "use_valuenorm", a.mat_no_valuenorm, &TrainConfig::value_norm);
  add_mat_switch(*c, a, "use_huber_loss", a.mat_no_huber, &TrainConfig::huber);
  add_mat_switch(*c, a, "use_clipped_value_loss", a.mat_no_clipped, &TrainConfig::clipped_value_loss);
  add_config_options(*c, a.print_config);
  table.run[c] = [c] { return run_train(a, c); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 10, matgat::add_train);
