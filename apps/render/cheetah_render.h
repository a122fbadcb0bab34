// Headless half-cheetah frames: MuJoCo's own renderer on an OSMesa (CPU) context, loaded at run
// time so a machine without OSMesa gets a one-line error naming the package instead of a binary
// that will not start.
#pragma once

#include <mujoco/mujoco.h>

#include <cstdint>
#include <string>
#include <vector>

namespace matgat::render {

class CheetahRenderer {
 public:
  // Throws matgat::Error if OSMesa cannot be loaded or the context cannot be made.
  CheetahRenderer(const mjModel* m, int width, int height);
  ~CheetahRenderer();
  CheetahRenderer(const CheetahRenderer&) = delete;
  CheetahRenderer& operator=(const CheetahRenderer&) = delete;

  // One RGB frame (height, width, 3), top row first, camera tracking the torso, with `text`
  // (lines "label\tvalue") drawn in the top-left corner.
  std::vector<uint8_t> render(const mjData* d, const std::string& labels, const std::string& values);

 private:
  const mjModel* m_;
  int width_, height_;
  void* osmesa_ctx_ = nullptr;
  std::vector<uint8_t> color_buffer_;  // (height, width, 4), OSMesa's default framebuffer
  mjvScene scene_;
  mjvCamera camera_;
  mjvOption option_;
  mjrContext context_;
  std::vector<uint8_t> pixels_;        // (height, width, 3), bottom row first (OpenGL order)
};

}  // namespace matgat::render
