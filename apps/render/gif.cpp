#include "apps/render/gif.h"

#include <gif_lib.h>

#include <cstring>

#include "core/error.h"

namespace matgat::render {
namespace {

constexpr int kR = 6, kG = 7, kB = 6;  // colour cube levels (252 colours) + 4 greys

int cube_level(uint8_t v, int levels) { return (v * (levels - 1) + 127) / 255; }

ColorMapObject* make_palette() {
  ColorMapObject* map = GifMakeMapObject(256, nullptr);
  if (!map) throw Error("GIF: out of memory for the palette");
  int i = 0;
  for (int r = 0; r < kR; ++r)
    for (int g = 0; g < kG; ++g)
      for (int b = 0; b < kB; ++b, ++i)
        map->Colors[i] = {static_cast<GifByteType>(r * 255 / (kR - 1)), static_cast<GifByteType>(g * 255 / (kG - 1)),
                          static_cast<GifByteType>(b * 255 / (kB - 1))};
  for (int k = 0; i < 256; ++i, ++k) {
    const auto v = static_cast<GifByteType>(48 + 48 * k);
    map->Colors[i] = {v, v, v};
  }
  return map;
}

uint8_t nearest_index(const uint8_t* p) {
  return static_cast<uint8_t>((cube_level(p[0], kR) * kG + cube_level(p[1], kG)) * kB + cube_level(p[2], kB));
}

int write_to_vector(GifFileType* gif, const GifByteType* data, int n) {
  auto* out = static_cast<std::vector<uint8_t>*>(gif->UserData);
  out->insert(out->end(), data, data + n);
  return n;
}

[[noreturn]] void gif_fail(const char* what, int code) {
  throw Error(cat("GIF: ", what, " failed: ", GifErrorString(code) ? GifErrorString(code) : "unknown error"));
}

void put_loop_extension(GifFileType* gif) {
  static const GifByteType app[] = {'N', 'E', 'T', 'S', 'C', 'A', 'P', 'E', '2', '.', '0'};
  static const GifByteType loop[] = {1, 0, 0};  // sub-block 1, loop count 0 = forever
  if (EGifPutExtensionLeader(gif, APPLICATION_EXT_FUNC_CODE) == GIF_ERROR ||
      EGifPutExtensionBlock(gif, sizeof app, app) == GIF_ERROR ||
      EGifPutExtensionBlock(gif, sizeof loop, loop) == GIF_ERROR || EGifPutExtensionTrailer(gif) == GIF_ERROR)
    gif_fail("loop extension", gif->Error);
}

}  // namespace

GifStream::GifStream(int width, int height, int delay_cs) : width_(width), height_(height), delay_cs_(delay_cs) {
  if (width <= 0 || height <= 0) throw Error(cat("GIF: frame size ", width, "x", height, " is empty"));
  int err = 0;
  GifFileType* gif = EGifOpen(&out_, write_to_vector, &err);
  if (!gif) gif_fail("EGifOpen", err);
  gif_ = gif;
  ColorMapObject* palette = make_palette();
  EGifSetGifVersion(gif, true);
  const int put = EGifPutScreenDesc(gif, width, height, 8, 0, palette);
  GifFreeMapObject(palette);
  if (put == GIF_ERROR) gif_fail("screen descriptor", gif->Error);
  put_loop_extension(gif);
  row_.resize(static_cast<size_t>(width));
}

GifStream::~GifStream() {
  int err = 0;
  if (gif_) EGifCloseFile(static_cast<GifFileType*>(gif_), &err);
}

void GifStream::add(const std::vector<uint8_t>& frame) {
  auto* gif = static_cast<GifFileType*>(gif_);
  MATGAT_CHECK(gif != nullptr, "GifStream::add after finish()");
  if (frame.size() != static_cast<size_t>(width_) * height_ * 3) throw Error("GIF: frame of the wrong size");
  GraphicsControlBlock gcb = {DISPOSAL_UNSPECIFIED, false, delay_cs_, NO_TRANSPARENT_COLOR};
  GifByteType ext[4];
  const int n = static_cast<int>(EGifGCBToExtension(&gcb, ext));
  if (EGifPutExtension(gif, GRAPHICS_EXT_FUNC_CODE, n, ext) == GIF_ERROR) gif_fail("frame delay", gif->Error);
  if (EGifPutImageDesc(gif, 0, 0, width_, height_, false, nullptr) == GIF_ERROR) gif_fail("image descriptor", gif->Error);
  for (int y = 0; y < height_; ++y) {
    const uint8_t* px = frame.data() + static_cast<size_t>(y) * width_ * 3;
    for (int x = 0; x < width_; ++x) row_[static_cast<size_t>(x)] = nearest_index(px + 3 * x);
    if (EGifPutLine(gif, row_.data(), width_) == GIF_ERROR) gif_fail("EGifPutLine", gif->Error);
  }
  ++frames_;
}

std::vector<uint8_t> GifStream::finish() {
  auto* gif = static_cast<GifFileType*>(gif_);
  MATGAT_CHECK(gif != nullptr, "GifStream::finish twice");
  if (frames_ == 0) throw Error("GIF: no frames to encode");
  gif_ = nullptr;
  int err = 0;
  if (EGifCloseFile(gif, &err) == GIF_ERROR) gif_fail("EGifCloseFile", err);
  return std::move(out_);
}

std::vector<uint8_t> encode_gif(const GifFrames& frames) {
  if (frames.width <= 0 || frames.height <= 0 || frames.rgb.empty()) throw Error("GIF: no frames to encode");
  GifStream gif(frames.width, frames.height, frames.delay_cs);
  for (const auto& f : frames.rgb) gif.add(f);
  return gif.finish();
}

GifInfo decode_gif(const std::string& path) {
  int err = 0;
  GifFileType* gif = DGifOpenFileName(path.c_str(), &err);
  if (!gif) throw Error(cat("cannot read GIF '", path, "': ", GifErrorString(err)));
  if (DGifSlurp(gif) == GIF_ERROR) {
    const int e = gif->Error;
    DGifCloseFile(gif, &err);
    throw Error(cat("cannot decode GIF '", path, "': ", GifErrorString(e)));
  }
  GifInfo info;
  info.width = gif->SWidth;
  info.height = gif->SHeight;
  info.frames = gif->ImageCount;
  for (int i = 0; i < gif->ImageCount; ++i) {
    const SavedImage& im = gif->SavedImages[i];
    info.indices.emplace_back(im.RasterBits, im.RasterBits + static_cast<size_t>(im.ImageDesc.Width) * im.ImageDesc.Height);
  }
  DGifCloseFile(gif, &err);
  return info;
}

}  // namespace matgat::render
