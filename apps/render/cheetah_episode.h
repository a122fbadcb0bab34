// Runs half-cheetah episodes with a policy and renders every env step into GIF frames.
#pragma once

#include <cstdint>
#include <string>

#include "apps/render/gif.h"

namespace matgat::render {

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
  GifFrames frames;
  double episode_return = 0;         // summed over the rendered steps of all episodes
  double seconds_rendering = 0;      // time inside the renderer (for "ms per frame")
};

CheetahRenderResult render_cheetah(const CheetahRenderOptions& opt);

}  // namespace matgat::render
