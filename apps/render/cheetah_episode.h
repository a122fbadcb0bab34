// Plays half-cheetah episodes with a policy and renders every env step (the terminal one
// included) into a FrameSink: a GIF in memory or an MP4 through ffmpeg.
#pragma once

#include <cstdint>
#include <string>

#include "apps/render/env_batch.h"
#include "apps/render/gif.h"

namespace matgat::render {

class ActionSource;

struct CheetahRenderOptions {
  std::string policy = "random";     // random | zero
  std::string checkpoint;            // play this trained policy greedily instead (file or run dir)
  std::string disable_joint = "none";
  uint64_t seed = 1;
  int episodes = 1;
  int max_steps = 200;               // env steps rendered per episode (1000 = a full episode)
  int width = 480, height = 320;
};

struct CheetahRenderResult {
  int frames = 0;
  double episode_return = 0;         // summed over the rendered steps of all episodes
  double seconds_rendering = 0;      // time inside the renderer (for "ms per frame")
};

inline constexpr int kCheetahFps = 20;  // one env step = 0.05 s of simulated time

// Episode k is the first episode of env k (a batch of `episodes` envs, offset 0).
CheetahRenderResult render_cheetah(const CheetahRenderOptions& opt, FrameSink& sink);
// The batch's episodes played by `source`, each for up to `max_steps` steps (played again per
// episode, so only one env is rendered at a time and the frames stream in episode order).
CheetahRenderResult render_cheetah(const EpisodeBatch& batch, ActionSource& source, int max_steps, int width,
                                   int height, FrameSink& sink);

// The frames into `path`: .gif (giflib, written atomically) or .mp4 (ffmpeg, checked before
// anything is rendered). Any other extension, a missing ffmpeg or a failed write is a one-line
// matgat::Error and leaves no file. `bytes` is the file's size.
struct CheetahFile {
  CheetahRenderResult render;
  uint64_t bytes = 0;
};
CheetahFile render_cheetah_file(const std::string& path, const EpisodeBatch& batch, ActionSource& source, int max_steps,
                                int width, int height);
CheetahFile render_cheetah_file(const std::string& path, const CheetahRenderOptions& opt);

}  // namespace matgat::render
