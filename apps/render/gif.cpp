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

std::vector<uint8_t> encode_gif(const GifFrames& frames) {
  if (frames.width <= 0 || frames.height <= 0 || frames.rgb.empty()) throw Error("GIF: no frames to encode");
  std::vector<uint8_t> out;
  int err = 0;
  GifFileType* gif = EGifOpen(&out, write_to_vector, &err);
  if (!gif) gif_fail("EGifOpen", err);
  ColorMapObject* palette = make_palette();
  EGifSetGifVersion(gif, true);
  if (EGifPutScreenDesc(gif, frames.width, frames.height, 8, 0, palette) == GIF_ERROR) {
    GifFreeMapObject(palette);
    gif_fail("screen descriptor", gif->Error);
  }
  GifFreeMapObject(palette);
  put_loop_extension(gif);
  std::vector<GifByteType> row(static_cast<size_t>(frames.width));
  for (const auto& frame : frames.rgb) {
    if (frame.size() != static_cast<size_t>(frames.width) * frames.height * 3) throw Error("GIF: frame of the wrong size");
    GraphicsControlBlock gcb = {DISPOSAL_UNSPECIFIED, false, frames.delay_cs, NO_TRANSPARENT_COLOR};
    GifByteType ext[4];
    const int n = static_cast<int>(EGifGCBToExtension(&gcb, ext));
    if (EGifPutExtension(gif, GRAPHICS_EXT_FUNC_CODE, n, ext) == GIF_ERROR) gif_fail("frame delay", gif->Error);
    if (EGifPutImageDesc(gif, 0, 0, frames.width, frames.height, false, nullptr) == GIF_ERROR)
      gif_fail("image descriptor", gif->Error);
    for (int y = 0; y < frames.height; ++y) {
      const uint8_t* px = frame.data() + static_cast<size_t>(y) * frames.width * 3;
      for (int x = 0; x < frames.width; ++x) row[static_cast<size_t>(x)] = nearest_index(px + 3 * x);
      if (EGifPutLine(gif, row.data(), frames.width) == GIF_ERROR) gif_fail("EGifPutLine", gif->Error);
    }
  }
  if (EGifCloseFile(gif, &err) == GIF_ERROR) gif_fail("EGifCloseFile", err);
  return out;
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
