#include "apps/render/cheetah_episode.h"

#include <chrono>
#include <cstdio>
#include <vector>

#include "apps/render/action_source.h"
#include "apps/render/cheetah_render.h"
#include "apps/render/one_env.h"
#include "core/error.h"
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_sim.h"

namespace matgat::render {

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
  OneEnv buf(env->spec());
  CheetahRenderer renderer(cheetah->model(), opt.width, opt.height);

  CheetahRenderResult result;
  result.frames.width = opt.width;
  result.frames.height = opt.height;
  result.frames.delay_cs = 5;  // one env step = 0.05 s of simulated time
  const StepOut out = buf.out();  // the graph too: MAT-GAT checkpoints read the chain
  int64_t step = 0;
  env->reset(opt.seed, out);
  for (int ep = 0; ep < opt.episodes; ++ep) {
    if (ep > 0) env->reset(opt.seed + static_cast<uint64_t>(ep), out);
    double ret = 0;
    for (int t = 0; t < opt.max_steps; ++t) {
      source->choose(buf.obs.data(), nullptr, out.graph.view(), static_cast<uint64_t>(step++), nullptr,
                     buf.actions_cont.data());
      env->step(buf.in(), out);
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
