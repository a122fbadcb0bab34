// `matgat eval --checkpoint PATH`: greedy evaluation of a trained policy — win rate with a Wilson
// 95% interval and mean return with a 95% interval (issue 7). `--render` also writes what
// `matgat render` writes for the evaluated episodes (issue 9): replay.html for smac maps, a GIF
// or MP4 of the cheetah, into the run dir by default, and links it from the run's report.html.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>

#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "core/error.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/trainer.h"
#endif
#include "apps/render/action_source.h"
#ifdef MATGAT_HAVE_REPLAY
#include "apps/render/replay.h"
#endif
#ifdef MATGAT_HAVE_CHEETAH_RENDER
#include "apps/render/cheetah_episode.h"
#include "apps/render/video.h"
#endif
#include "core/atomic_file.h"

namespace matgat {
namespace {

struct EvalArgs {
  std::string checkpoint;
  int32_t episodes = 100;
  int32_t threads = 2;
  std::vector<std::string> disable_joint;
  bool json = false;
  bool print_config = false;
  bool render = false;
  std::string out;             // default: the run dir's eval_replay.html / eval_cheetah.gif
  int32_t render_episodes = 0; // 0: every evaluated episode (smac, up to the 32 eval envs), 1 (cheetah)
  int32_t render_steps = 1000; // cheetah: env steps rendered per episode
  int32_t width = 480, height = 320;
};

#ifdef MATGAT_HAVE_TRAINER
// The run directory of a checkpoint file (RUN/checkpoints/ckpt_*.bin), else the file's folder.
std::filesystem::path run_dir_of(const std::string& checkpoint) {
  std::filesystem::path dir = std::filesystem::path(checkpoint).parent_path();
  if (dir.filename() == "checkpoints") dir = dir.parent_path();
  return dir.empty() ? "." : dir;
}

// --render's output, checked before the evaluation runs: the extension for the env, ffmpeg
// for .mp4, a folder that exists.
std::string render_target(const EvalArgs& a, const std::string& env, const std::string& chosen) {
  const bool smac = env.rfind("smac:", 0) == 0;
  std::string out = a.out;
  if (out.empty()) out = (run_dir_of(chosen) / (smac ? "eval_replay.html" : "eval_cheetah.gif")).string();
  if (smac && !out.ends_with(".html")) throw Error(cat("--out '", out, "': expected an .html file for a battle replay"));
  if (!smac && !out.ends_with(".gif") && !out.ends_with(".mp4"))
    throw Error(cat("--out '", out, "': expected a .gif or .mp4 file for the cheetah"));
#ifdef MATGAT_HAVE_CHEETAH_RENDER
  if (out.ends_with(".mp4") && render::find_ffmpeg().empty())
    throw Error(cat("--out '", out, "': MP4 output needs ffmpeg, which is not on PATH: apt-get install ffmpeg"));
#endif
  std::error_code ec;
  const std::filesystem::path folder = std::filesystem::path(out).parent_path();
  if (!folder.empty() && !std::filesystem::is_directory(folder, ec))
    throw Error(cat("cannot write '", out, "': no such folder '", folder.string(), "'"));
  return out;
}

struct Rendered {
  std::string caption, report;
  bool linked = false;  // report.html links it
  uint64_t bytes = 0;
  int episodes = 0, frames = 0;
  double cheetah_return = NAN;  // summed over the drawn cheetah steps
};

// The evaluated episodes again, as evaluate() played them (its envs, seed and policy batch).
Rendered render_evaluated(Trainer& t, const EvalArgs& a, const std::string& out, const std::string& what) {
  render::EpisodeBatch batch;
  batch.env = t.eval_env_options();
  batch.seed = t.eval_seed();
  const bool smac = t.config().env.rfind("smac:", 0) == 0;
  const int wanted = a.render_episodes > 0 ? a.render_episodes : (smac ? a.episodes : 1);
  batch.episodes = std::min({wanted, a.episodes, batch.env.num_envs});
  auto source = render::make_trainer_source(t, what + " (greedy)");
  Rendered r;
  r.episodes = batch.episodes;
  if (smac) {
#ifdef MATGAT_HAVE_REPLAY
    const render::Replay rp = render::record_smac_replay(batch, *source, "matgat eval: " + t.config().env.substr(5));
    write_file_atomic(out, std::string_view(rp.html));
    r.bytes = rp.html.size();
    r.frames = rp.frames;
    r.caption = cat(r.episodes, " of the evaluated episodes of ", what, ", greedy: ", rp.episodes_won, " won");
    return r;
#else
    throw Error("--render of a smac map: this build has no combat simulator");
#endif
  }
#ifdef MATGAT_HAVE_CHEETAH_RENDER
  const render::CheetahFile f = render::render_cheetah_file(out, batch, *source, a.render_steps, a.width, a.height);
  r.bytes = f.bytes;
  r.frames = f.render.frames;
  r.cheetah_return = f.render.episode_return;
  char ret[32];
  std::snprintf(ret, sizeof ret, "%.1f", f.render.episode_return);
  r.caption = cat(r.episodes, " of the evaluated episodes of ", what, ", greedy, ", f.render.frames, " steps: return ", ret);
  return r;
#else
  throw Error("--render of the cheetah: this build has no cheetah render");
#endif
}
#endif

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
  const std::string out = a.render ? render_target(a, cfg.env, chosen) : "";
  Trainer t(cfg, "");
  t.restore(d);
  const EvalSummary s = t.evaluate(a.episodes);
  Rendered rendered;
  if (a.render) {
    const std::string what = cat("checkpoint ", std::filesystem::path(chosen).filename().string(), " (update ", d.update, ")");
    rendered = render_evaluated(t, a, out, what);
    const std::filesystem::path run = run_dir_of(chosen);
    std::error_code ec;
    std::filesystem::path rel = std::filesystem::relative(std::filesystem::absolute(out), std::filesystem::absolute(run), ec);
    if (ec || rel.empty()) rel = std::filesystem::absolute(out);
    rendered.report = (run / "report.html").string();
    rendered.linked = link_replay_in_report(rendered.report, rel.string(), rendered.caption);
  }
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
    if (a.render)
      j["render"] = {{"file", out},         {"episodes", rendered.episodes}, {"frames", rendered.frames},
                     {"bytes", rendered.bytes}, {"report", rendered.linked ? rendered.report : ""}};
    if (a.render && !std::isnan(rendered.cheetah_return)) j["render"]["return"] = rendered.cheetah_return;
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  std::printf("checkpoint %s: %s on %s, update %lld, %lld env steps\n", chosen.c_str(), cfg.model.c_str(),
              cfg.env.c_str(), static_cast<long long>(d.update), static_cast<long long>(d.env_steps));
  std::printf("greedy, %d episodes: win rate %.3f (95%% CI %.3f - %.3f), return %.3f +- %.3f (95%%), length %.1f\n",
              s.episodes, s.win_rate, s.win_lo, s.win_hi, s.mean_return, s.return_ci95, s.mean_length);
  if (a.render)
    std::printf("wrote %s: %s; %d frames, %llu bytes; %s %s\n", out.c_str(), rendered.caption.c_str(), rendered.frames,
                static_cast<unsigned long long>(rendered.bytes), rendered.linked ? "linked from" : "no report to link it from:",
                rendered.report.c_str());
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
  add_bool_flag(*c, "render", a.render,
                "also write the evaluated episodes as matgat render does (replay.html / .gif / .mp4) and link them from report.html");
  c->add_option("--out", a.out, "--render's file (default: the run dir's eval_replay.html or eval_cheetah.gif)");
  c->add_option("--render-episodes", a.render_episodes, "--render: episodes drawn (default: all evaluated, up to 32; cheetah 1)")
      ->check(CLI::Range(1, 32));
  c->add_option("--render-steps", a.render_steps, "--render, cheetah: env steps drawn per episode")->check(CLI::Range(1, 1000));
  c->add_option("--width", a.width, "--render, cheetah: frame width in pixels")->check(CLI::Range(16, 640));
  c->add_option("--height", a.height, "--render, cheetah: frame height in pixels")->check(CLI::Range(16, 480));
  add_config_options(*c, a.print_config);
  table.run[c] = [c] { return run_eval(a, c); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 20, matgat::add_eval);
