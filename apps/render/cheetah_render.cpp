#include "apps/render/cheetah_render.h"

#include <dlfcn.h>

#include <algorithm>
#include <cstring>

#include "core/error.h"

namespace matgat::render {
namespace {

// The three OSMesa entry points we use, resolved from libOSMesa at run time.
using CreateCtxFn = void* (*)(unsigned format, int depth, int stencil, int accum, void* share);
using MakeCurrentFn = unsigned char (*)(void* ctx, void* buffer, unsigned type, int width, int height);
using DestroyCtxFn = void (*)(void* ctx);
constexpr unsigned kOsmesaRgba = 0x1908;      // OSMESA_RGBA == GL_RGBA
constexpr unsigned kGlUnsignedByte = 0x1401;  // GL_UNSIGNED_BYTE

struct OsMesa {
  CreateCtxFn create = nullptr;
  MakeCurrentFn make_current = nullptr;
  DestroyCtxFn destroy = nullptr;
};

const OsMesa& osmesa() {
  static const OsMesa api = [] {
    OsMesa a;
    void* lib = nullptr;
    for (const char* name : {"libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"})
      if ((lib = ::dlopen(name, RTLD_NOW | RTLD_GLOBAL))) break;
    if (!lib) return a;
    a.create = reinterpret_cast<CreateCtxFn>(::dlsym(lib, "OSMesaCreateContextExt"));
    a.make_current = reinterpret_cast<MakeCurrentFn>(::dlsym(lib, "OSMesaMakeCurrent"));
    a.destroy = reinterpret_cast<DestroyCtxFn>(::dlsym(lib, "OSMesaDestroyContext"));
    return a;
  }();
  return api;
}

}  // namespace

CheetahRenderer::CheetahRenderer(const mjModel* m, int width, int height) : m_(m), width_(width), height_(height) {
  const OsMesa& gl = osmesa();
  if (!gl.create || !gl.make_current || !gl.destroy)
    throw Error("cheetah render needs OSMesa (libOSMesa.so.8), which was not found: apt-get install libosmesa6");
  if (width < 16 || height < 16 || width > m->vis.global.offwidth || height > m->vis.global.offheight)
    throw Error(cat("render size ", width, "x", height, ": expected 16..", m->vis.global.offwidth, " x 16..",
                    m->vis.global.offheight, " (the model's offscreen buffer)"));
  osmesa_ctx_ = gl.create(kOsmesaRgba, 24, 8, 0, nullptr);
  if (!osmesa_ctx_) throw Error("OSMesa: could not create a rendering context");
  color_buffer_.resize(static_cast<size_t>(m->vis.global.offwidth) * m->vis.global.offheight * 4);
  if (!gl.make_current(osmesa_ctx_, color_buffer_.data(), kGlUnsignedByte, m->vis.global.offwidth, m->vis.global.offheight)) {
    gl.destroy(osmesa_ctx_);
    throw Error("OSMesa: could not make the rendering context current");
  }
  mjv_defaultScene(&scene_);
  mjv_defaultCamera(&camera_);
  mjv_defaultOption(&option_);
  mjr_defaultContext(&context_);
  mjv_makeScene(m_, &scene_, 2000);
  mjr_makeContext(m_, &context_, mjFONTSCALE_100);
  mjr_setBuffer(mjFB_OFFSCREEN, &context_);
  // Follow the torso from the side, as the gym viewer does.
  camera_.type = mjCAMERA_TRACKING;
  camera_.trackbodyid = std::max(0, mj_name2id(m_, mjOBJ_BODY, "torso"));
  camera_.distance = 3.2;
  camera_.azimuth = 90;
  camera_.elevation = -12;
  pixels_.resize(static_cast<size_t>(width_) * height_ * 3);
}

CheetahRenderer::~CheetahRenderer() {
  mjr_freeContext(&context_);
  mjv_freeScene(&scene_);
  if (osmesa_ctx_) osmesa().destroy(osmesa_ctx_);
}

std::vector<uint8_t> CheetahRenderer::render(const mjData* d, const std::string& labels, const std::string& values) {
  const mjrRect viewport = {0, 0, width_, height_};
  mjv_updateScene(m_, const_cast<mjData*>(d), &option_, nullptr, &camera_, mjCAT_ALL, &scene_);
  mjr_render(viewport, &scene_, &context_);
  if (!labels.empty()) mjr_overlay(mjFONT_NORMAL, mjGRID_TOPLEFT, viewport, labels.c_str(), values.c_str(), &context_);
  mjr_readPixels(pixels_.data(), nullptr, viewport, &context_);
  // OpenGL rows run bottom-up; GIF rows top-down.
  std::vector<uint8_t> frame(pixels_.size());
  const size_t row = static_cast<size_t>(width_) * 3;
  for (int y = 0; y < height_; ++y)
    std::memcpy(frame.data() + static_cast<size_t>(y) * row, pixels_.data() + static_cast<size_t>(height_ - 1 - y) * row, row);
  return frame;
}

}  // namespace matgat::render
