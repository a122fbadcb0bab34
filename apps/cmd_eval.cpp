// `matgat eval --checkpoint PATH`: greedy evaluation of a trained policy — win rate with a Wilson
// 95% interval and mean return with a 95% interval (issue 7).
#include <cstdio>
#include <string>

#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "core/error.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/trainer.h"
#endif

namespace matgat {
namespace {

struct EvalArgs {
  std::string checkpoint;
  int32_t episodes = 100;
  int32_t threads = 2;
  std::vector<std::string> disable_joint;
  bool json = false;
  bool print_config = false;
};

int run_eval(EvalArgs& a, CLI::App* cmd) {
#ifdef MATGAT_HAVE_TRAINER
  std::string chosen;
  const CheckpointData d = load_latest_checkpoint(a.checkpoint, &chosen, [](const std::string& w) {
    std::fprintf(stderr, "matgat: warning: %s\n", w.c_str());
  });
  TrainConfig cfg = config_from_json(d.config_json, chosen);
  if (cmd->get_option("--disable-joint")->count()) cfg.disable_joint = a.disable_joint;
  cfg.threads = a.threads;
  cfg.envs = 1;  // only the eval envs play
  cfg.num_mini_batch = 1;
  cfg.eval_episodes = a.episodes;
  cfg.progress = false;
  if (a.print_config) {
    std::printf("%s", config_to_json(cfg).c_str());
    return 0;
  }
  Trainer t(cfg, "");
  t.restore(d);
  const EvalSummary s = t.evaluate(a.episodes);
  if (a.json) {
    nlohmann::ordered_json j;
    j["checkpoint"] = chosen;
    j["env"] = cfg.env;
    j["model"] = cfg.model;
    j["update"] = d.update;
    j["env_steps"] = d.env_steps;
    j["episodes"] = s.episodes;
    j["win_rate"] = s.win_rate;
    j["win_rate_ci95"] = {s.win_lo, s.win_hi};
    j["mean_return"] = s.mean_return;
    j["return_ci95"] = s.return_ci95;
    j["mean_length"] = s.mean_length;
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  std::printf("checkpoint %s: %s on %s, update %lld, %lld env steps\n", chosen.c_str(), cfg.model.c_str(),
              cfg.env.c_str(), static_cast<long long>(d.update), static_cast<long long>(d.env_steps));
  std::printf("greedy, %d episodes: win rate %.3f (95%% CI %.3f - %.3f), return %.3f +- %.3f (95%%), length %.1f\n",
              s.episodes, s.win_rate, s.win_lo, s.win_hi, s.mean_return, s.return_ci95, s.mean_length);
  return 0;
#else
  (void)a;
  (void)cmd;
  return not_built_yet("matgat eval", "the model (model/) is not in this build");
#endif
}

void add_eval(CLI::App& root, CommandTable& table) {
  static EvalArgs a;
  CLI::App* c = root.add_subcommand("eval", "Evaluate a checkpoint (win rate / return with a confidence interval)");
  c->add_option("--checkpoint", a.checkpoint, "checkpoint file, or a run directory (its newest usable checkpoint)")
      ->required();
  c->add_option("--episodes", a.episodes, "greedy episodes to play")->check(CLI::Range(1, 1 << 20));
  c->add_option("--threads", a.threads, "worker threads")->check(CLI::Range(1, 256));
  c->add_option("--disable-joint", a.disable_joint, "cheetah: evaluate with this joint's actuator disabled")
      ->delimiter(',');
  add_bool_flag(*c, "json", a.json, "print JSON");
  add_config_options(*c, a.print_config);
  table.run[c] = [c] { return run_eval(a, c); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 20, matgat::add_eval);
