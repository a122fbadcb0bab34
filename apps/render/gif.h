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

// Where rendered frames go, one at a time: a GIF in memory or an ffmpeg pipe (video.h).
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  virtual void add(const std::vector<uint8_t>& rgb) = 0;  // (height, width, 3), top row first
};

// A GIF encoded frame by frame into memory (a fixed 6x7x6 colour cube plus 4 greys, 256
// entries, nearest-colour mapped, looping forever), so a long run never holds its RGB frames.
// Throws matgat::Error with giflib's message on failure.
class GifStream final : public FrameSink {
 public:
  GifStream(int width, int height, int delay_cs);
  ~GifStream() override;
  GifStream(const GifStream&) = delete;
  GifStream& operator=(const GifStream&) = delete;
  void add(const std::vector<uint8_t>& rgb) override;
  int frames() const { return frames_; }
  // The file's bytes; no add() after it.
  std::vector<uint8_t> finish();

 private:
  int width_, height_, delay_cs_, frames_ = 0;
  void* gif_ = nullptr;             // GifFileType*
  std::vector<uint8_t> out_, row_;  // the encoded bytes; one row of palette indices (width)
};

// All of `frames` through a GifStream.
std::vector<uint8_t> encode_gif(const GifFrames& frames);

// Decoded facts of a GIF, for tests and for `matgat render`'s summary line.
struct GifInfo {
  int width = 0, height = 0, frames = 0;
  std::vector<std::vector<uint8_t>> indices;  // per frame (height, width) palette indices
};
GifInfo decode_gif(const std::string& path);

}  // namespace matgat::render
