#include "apps/render/cheetah_episode.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <vector>

#include "apps/render/action_source.h"
#include "apps/render/cheetah_render.h"
#include "apps/render/video.h"
#include "core/atomic_file.h"
#include "core/error.h"
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_sim.h"

namespace matgat::render {

CheetahRenderResult render_cheetah(const EpisodeBatch& batch, ActionSource& source, int max_steps, int width,
                                   int height, FrameSink& sink) {
  auto env = make_cheetah_env(batch.env, nullptr);
  auto* cheetah = dynamic_cast<cheetah::CheetahEnv*>(env.get());
  MATGAT_CHECK(cheetah != nullptr, "make_cheetah_env did not return a CheetahEnv");
  MATGAT_CHECK(env->set_auto_reset(false), "the cheetah env cannot keep its terminal state");
  const int E = env->num_envs();
  MATGAT_CHECK(batch.episodes >= 1 && batch.episodes <= E, "render of ", batch.episodes, " episodes from a batch of ",
               E, " envs");
  EnvBatch b(env->spec(), E);
  const StepOut out = b.out;  // the graph too: MAT-GAT checkpoints read the chain
  CheetahRenderer renderer(cheetah->model(), width, height);
  CheetahRenderResult result;
  const size_t per_env = static_cast<size_t>(b.A) * b.K;
  for (int k = 0; k < batch.episodes; ++k) {
    // play the batch from its start again, rendering env k
    source.restart();
    env->reset(batch.seed, out);
    std::vector<uint8_t> done(static_cast<size_t>(E), 0);  // (E) finished: plays on with zero torque
    double ret = 0;
    for (int t = 0; t < max_steps && !done[static_cast<size_t>(k)]; ++t) {
      source.choose(E, b.obs.data(), nullptr, out.graph.view(), static_cast<uint64_t>(t), nullptr, b.actions_cont.data());
      for (int e = 0; e < E; ++e)
        if (done[static_cast<size_t>(e)]) std::fill_n(b.actions_cont.begin() + static_cast<ptrdiff_t>(e * per_env), per_env, 0.0f);
      env->step(b.in(), out);
      for (int e = 0; e < E; ++e) done[static_cast<size_t>(e)] |= b.info[static_cast<size_t>(e)].finished;
      const float r = b.reward[static_cast<size_t>(k)];
      ret += r;
      cheetah->update_derived(k);                // body poses of the state to draw
      const mjData* d = cheetah->env_data(k);  // kept at the terminal state on the last step
      char values[160];
      std::snprintf(values, sizeof values, "%d\n%.2f m/s\n%.2f\n%.1f", t + 1, d->qvel[0], r, ret);
      const auto t0 = std::chrono::steady_clock::now();
      const std::vector<uint8_t> frame = renderer.render(d, "step\nforward vel\nreward\nreturn", values);
      result.seconds_rendering += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      sink.add(frame);
      ++result.frames;
    }
    result.episode_return += ret;
  }
  return result;
}

namespace {

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// The batch and policy of `opt` (the policy name and env options are checked before anything runs).
std::unique_ptr<ActionSource> batch_of(const CheetahRenderOptions& opt, EpisodeBatch& batch) {
  batch.env.id = "cheetah";
  batch.env.num_envs = opt.episodes;
  batch.seed = opt.seed;
  batch.episodes = opt.episodes;
  std::unique_ptr<ActionSource> source;
  if (!opt.checkpoint.empty()) {
    CheckpointEnv trained;
    source = make_checkpoint_source(opt.checkpoint, "cheetah", &trained, opt.episodes);
    batch.env.kv = trained.env_opts;  // the training-time disabled joint is not applied: eval runs all joints
  }
  if (opt.disable_joint != "none") batch.env.kv.emplace_back("disable_joint", opt.disable_joint);
  if (!source) {
    auto probe = make_cheetah_env({batch.env.id, 1, 0, batch.env.kv}, nullptr);  // options checked first
    source = make_scripted_source(opt.policy, probe->spec(), opt.seed);
  }
  return source;
}

void check_extension(const std::string& path) {
  if (!ends_with(path, ".gif") && !ends_with(path, ".mp4"))
    throw Error(cat("--out '", path, "': expected a .gif or .mp4 file for the cheetah"));
}

}  // namespace

CheetahRenderResult render_cheetah(const CheetahRenderOptions& opt, FrameSink& sink) {
  EpisodeBatch batch;
  auto source = batch_of(opt, batch);
  return render_cheetah(batch, *source, opt.max_steps, opt.width, opt.height, sink);
}

CheetahFile render_cheetah_file(const std::string& path, const EpisodeBatch& batch, ActionSource& source, int max_steps,
                                int width, int height) {
  check_extension(path);
  CheetahFile f;
  if (ends_with(path, ".mp4")) {
    Mp4Pipe mp4(path, width, height, kCheetahFps);
    f.render = render_cheetah(batch, source, max_steps, width, height, mp4);
    f.bytes = mp4.finish();
    return f;
  }
  GifStream gif(width, height, 100 / kCheetahFps);
  f.render = render_cheetah(batch, source, max_steps, width, height, gif);
  const std::vector<uint8_t> bytes = gif.finish();
  write_file_atomic(path, std::span<const uint8_t>(bytes));
  f.bytes = bytes.size();
  return f;
}

CheetahFile render_cheetah_file(const std::string& path, const CheetahRenderOptions& opt) {
  check_extension(path);
  EpisodeBatch batch;
  auto source = batch_of(opt, batch);
  return render_cheetah_file(path, batch, *source, opt.max_steps, opt.width, opt.height);
}

}  // namespace matgat::render
