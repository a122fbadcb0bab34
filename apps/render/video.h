// MP4 output: rendered RGB frames piped raw into ffmpeg (libx264, yuv420p), which writes a temp
// file next to the output; only a clean ffmpeg exit renames it into place, so a failed or
// interrupted render leaves no partial file. A machine without ffmpeg gets a one-line error
// naming the package before anything is rendered.
#pragma once

#include <signal.h>
#include <sys/types.h>

#include <cstdint>
#include <string>
#include <vector>

#include "apps/render/gif.h"

namespace matgat::render {

// The ffmpeg executable on PATH, or "" when there is none.
std::string find_ffmpeg();

class Mp4Pipe final : public FrameSink {
 public:
  // Starts ffmpeg for `width` x `height` frames at `fps`. Throws matgat::Error if ffmpeg is
  // missing or `path`'s folder cannot be written.
  Mp4Pipe(const std::string& path, int width, int height, int fps);
  ~Mp4Pipe() override;  // unfinished: stops ffmpeg and removes the temp file
  Mp4Pipe(const Mp4Pipe&) = delete;
  Mp4Pipe& operator=(const Mp4Pipe&) = delete;

  void add(const std::vector<uint8_t>& rgb) override;
  int frames() const { return frames_; }
  // Waits for ffmpeg; on a zero exit renames the file into place and returns its size, else
  // throws with ffmpeg's last message line.
  uint64_t finish();

 private:
  [[noreturn]] void fail(const std::string& what);
  int wait_ffmpeg();
  void cleanup();

  std::string path_, tmp_, log_;
  int width_, height_, frames_ = 0;
  int fd_ = -1;  // write end of ffmpeg's stdin
  pid_t pid_ = -1;
  struct sigaction old_pipe_ = {};  // SIGPIPE's handler before us, restored by cleanup()
  bool pipe_ignored_ = false;
};

}  // namespace matgat::render
