// `matgat render`: watch what agents do. Cheetah runs become an animated GIF rendered headless
// by MuJoCo over OSMesa; SMAC battles become one self-contained HTML replay with its own player.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>

#include "apps/cli.h"
#ifdef MATGAT_HAVE_CHEETAH_RENDER
#include "apps/render/cheetah_episode.h"
#endif
#ifdef MATGAT_HAVE_REPLAY
#include "apps/render/replay.h"
#endif
#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat {
namespace {

struct RenderArgs {
  std::string env = "cheetah";
  std::string checkpoint;
  std::string policy = "random";
  std::string disable_joint = "none";
  std::string out;
  std::string graph = "sight";
  int episodes = 1;
  int64_t seed = 1;
  int steps = 200;
  int width = 480, height = 320;
  bool print_config = false;
};

#ifdef MATGAT_HAVE_CHEETAH_RENDER
int render_cheetah_gif(const RenderArgs& a) {
  render::CheetahRenderOptions o;
  o.policy = a.policy;
  o.checkpoint = a.checkpoint;
  o.disable_joint = a.disable_joint;
  o.seed = static_cast<uint64_t>(a.seed);
  o.episodes = a.episodes;
  o.max_steps = a.steps;
  o.width = a.width;
  o.height = a.height;
  const auto t0 = std::chrono::steady_clock::now();
  const render::CheetahFile f = render::render_cheetah_file(a.out, o);
  const double total = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("wrote %s: %d frames %dx%d, %llu bytes, return %.1f; %.1f ms per frame rendering, %.2f s in all\n",
              a.out.c_str(), f.render.frames, a.width, a.height, static_cast<unsigned long long>(f.bytes),
              f.render.episode_return, 1e3 * f.render.seconds_rendering / std::max(1, f.render.frames), total);
  return 0;
}
#else
int render_cheetah_gif(const RenderArgs&) { return not_built_yet("matgat render --env cheetah", "the cheetah env, issue 5"); }
#endif

#ifdef MATGAT_HAVE_REPLAY
int render_smac_replay(const RenderArgs& a) {
  if (!a.out.ends_with(".html")) throw Error(cat("--out '", a.out, "': expected an .html file for a battle replay"));
  render::ReplayOptions o;
  o.map = a.env.substr(5);
  o.policy = a.policy;
  o.checkpoint = a.checkpoint;
  o.graph = a.graph;
  o.seed = static_cast<uint64_t>(a.seed);
  o.episodes = a.episodes;
  const auto t0 = std::chrono::steady_clock::now();
  const render::Replay r = render::record_smac_replay(o);
  write_file_atomic(a.out, std::string_view(r.html));
  const double total = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("wrote %s: %d frames, %d of %d episodes won, %zu bytes (%.0f bytes per 100 frames), %.2f s\n", a.out.c_str(),
              r.frames, r.episodes_won, a.episodes, r.html.size(), 100.0 * static_cast<double>(r.html.size()) / r.frames, total);
  return 0;
}
#else
int render_smac_replay(const RenderArgs& a) {
  return not_built_yet("matgat render --env " + a.env, "the combat simulator, issue 4");
}
#endif

void add_render(CLI::App& root, CommandTable& table) {
  auto a = std::make_shared<RenderArgs>();
  CLI::App* cmd = root.add_subcommand("render", "Render cheetah runs (GIF or MP4, headless via OSMesa) or battle replays (HTML)");
  cmd->add_option("--env", a->env, "cheetah, or smac:MAP");
  cmd->add_option("--checkpoint", a->checkpoint, "Render this trained policy instead of --policy");
  cmd->add_option("--policy", a->policy, "Policy without a checkpoint: random | zero (cheetah), random | stop (smac)");
  cmd->add_option("--disable-joint", a->disable_joint, "Cheetah: zero torque on this joint (back_thigh ... fore_foot, or none)");
  cmd->add_option("--graph", a->graph, "SMAC: the agent graph drawn on request: sight | full | los");
  cmd->add_option("--episodes", a->episodes, "Episodes to render")->check(CLI::Range(1, 100));
  cmd->add_option("--seed", a->seed, "Seed of the env and the policy")->check(CLI::Range(int64_t{0}, int64_t{1} << 62));
  cmd->add_option("--steps", a->steps, "Env steps rendered per episode (cheetah: 1000 = a full episode)")->check(CLI::Range(1, 1000));
  cmd->add_option("--width", a->width, "Frame width in pixels")->check(CLI::Range(16, 640));
  cmd->add_option("--height", a->height, "Frame height in pixels")->check(CLI::Range(16, 480));
  cmd->add_option("--out", a->out, "Output file: run.gif or run.mp4 (cheetah; .mp4 needs ffmpeg) or replay.html (smac)")->required();
  add_config_options(*cmd, a->print_config);
  table.run[cmd] = [a, cmd] {
    if (a->print_config) {
      std::printf("%s", resolved_config_json(*cmd).c_str());
      return 0;
    }
    if (a->env == "cheetah") return render_cheetah_gif(*a);
    if (a->env.rfind("smac:", 0) == 0) return render_smac_replay(*a);
    throw Error(cat("--env '", a->env, "': expected cheetah or smac:MAP"));
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 50, matgat::add_render);
