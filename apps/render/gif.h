// Animated GIF encoding with giflib, into memory (the caller writes the file atomically: giflib's
// own EGifOpenFileName would create it 0600 and leave a partial file on failure).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace matgat::render {

struct GifFrames {
  int width = 0, height = 0;
  int delay_cs = 5;                  // per frame, in 1/100 s
  std::vector<std::vector<uint8_t>> rgb;  // each (height, width, 3), top row first
};

// Encodes with a fixed 6x7x6 colour cube plus 4 greys (256 entries), nearest-colour mapped,
// looping forever. Throws matgat::Error with giflib's message on failure.
std::vector<uint8_t> encode_gif(const GifFrames& frames);

// Decoded facts of a GIF, for tests and for `matgat render`'s summary line.
struct GifInfo {
  int width = 0, height = 0, frames = 0;
  std::vector<std::vector<uint8_t>> indices;  // per frame (height, width) palette indices
};
GifInfo decode_gif(const std::string& path);

}  // namespace matgat::render
