#include "apps/render/cheetah_episode.h"

#include <chrono>
#include <cstdio>
#include <vector>

#include "apps/render/action_source.h"
#include "apps/render/cheetah_render.h"
#include "core/error.h"
#include "core/rng.h"
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_sim.h"

namespace matgat::render {
namespace {

struct OneEnvBuffers {
  explicit OneEnvBuffers(const EnvSpec& s)
      : obs(static_cast<size_t>(s.n_agents) * s.obs_dim), state(static_cast<size_t>(s.state_dim)),
        active(static_cast<size_t>(s.n_agents)), action(static_cast<size_t>(s.n_agents) * s.action_dim) {}
  StepOut out() {
    StepOut o;
    o.obs = obs.data();
    o.state = state.empty() ? nullptr : state.data();
    o.active = active.data();
    o.reward = &reward;
    o.terminated = &terminated;
    o.truncated = &truncated;
    o.info = &info;
    return o;
  }
  std::vector<float> obs, state;
  std::vector<uint8_t> active;
  std::vector<float> action;
  float reward = 0;
  uint8_t terminated = 0, truncated = 0;
  EpisodeInfo info;
};

// The cheetah's fixed graph (the kinematic chain) as the model sees it, built by the env.
struct ChainGraph {
  explicit ChainGraph(int A) : row_ptr(static_cast<size_t>(A) + 1), col_idx(static_cast<size_t>(A) * A) {}
  std::vector<int32_t> row_ptr, col_idx;
};

}  // namespace

CheetahRenderResult render_cheetah(const CheetahRenderOptions& opt) {
  EnvOptions eo;
  eo.id = "cheetah";
  eo.num_envs = 1;
  std::unique_ptr<ActionSource> source;
  if (!opt.checkpoint.empty()) {
    CheckpointEnv trained;
    source = make_checkpoint_source(opt.checkpoint, "cheetah", &trained);
    eo.kv = trained.env_opts;  // the training-time disabled joint is not applied: eval runs all joints
  }
  if (opt.disable_joint != "none") eo.kv.emplace_back("disable_joint", opt.disable_joint);
  auto env = make_cheetah_env(eo, nullptr);
  auto* cheetah = dynamic_cast<cheetah::CheetahEnv*>(env.get());
  MATGAT_CHECK(cheetah != nullptr, "make_cheetah_env did not return a CheetahEnv");
  if (!source) source = make_scripted_source(opt.policy, env->spec(), opt.seed);
  OneEnvBuffers buf(env->spec());
  ChainGraph graph(env->spec().n_agents);
  CheetahRenderer renderer(cheetah->model(), opt.width, opt.height);

  CheetahRenderResult result;
  result.frames.width = opt.width;
  result.frames.height = opt.height;
  result.frames.delay_cs = 5;  // one env step = 0.05 s of simulated time
  StepOut out = buf.out();
  const int A = env->spec().n_agents;
  out.graph = {A, A * A, graph.row_ptr.data(), graph.col_idx.data()};
  int64_t step = 0;
  env->reset(opt.seed, out);
  for (int ep = 0; ep < opt.episodes; ++ep) {
    if (ep > 0) env->reset(opt.seed + static_cast<uint64_t>(ep), out);
    double ret = 0;
    for (int t = 0; t < opt.max_steps; ++t) {
      source->choose(buf.obs.data(), nullptr, out.graph.view(), static_cast<uint64_t>(step++), nullptr, buf.action.data());
      ActionsIn in;
      in.continuous = buf.action.data();
      env->step(in, out);
      ret += buf.reward;
      const mjData* d = cheetah->env_data(0);
      char values[160];
      std::snprintf(values, sizeof values, "%d\n%.2f m/s\n%.2f\n%.1f", t + 1, d->qvel[0], buf.reward, ret);
      const auto t0 = std::chrono::steady_clock::now();
      result.frames.rgb.push_back(renderer.render(d, "step\nforward vel\nreward\nreturn", values));
      result.seconds_rendering += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (buf.terminated || buf.truncated) break;
    }
    result.episode_return += ret;
  }
  return result;
}

}  // namespace matgat::render
