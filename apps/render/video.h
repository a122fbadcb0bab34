// MP4 output: rendered RGB frames piped raw into ffmpeg (libx264, yuv420p, fragmented MP4 on its
// stdout, collected in memory by a reader thread); only a clean ffmpeg exit writes the file, with
// write_file_atomic, so a failed or interrupted render leaves no file, not even a temp one. A
// machine without ffmpeg gets a one-line error naming the package before anything is rendered.
#pragma once

#include <signal.h>
#include <sys/types.h>

#include <cstdint>
#include <string>
#include <thread>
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
  ~Mp4Pipe() override;  // unfinished: stops ffmpeg, writes nothing
  Mp4Pipe(const Mp4Pipe&) = delete;
  Mp4Pipe& operator=(const Mp4Pipe&) = delete;

  void add(const std::vector<uint8_t>& rgb) override;
  int frames() const { return frames_; }
  // Waits for ffmpeg; on a zero exit writes the file and returns its size, else throws with
  // ffmpeg's last message line.
  uint64_t finish();

 private:
  [[noreturn]] void fail(const std::string& what);
  int stop_ffmpeg();  // closes its stdin, joins the reader, reaps it; returns the wait status

  std::string path_;
  int width_, height_, frames_ = 0;
  int in_fd_ = -1;                  // write end of ffmpeg's stdin
  pid_t pid_ = -1;
  std::thread reader_;              // drains ffmpeg's stdout (the file) and stderr (messages)
  std::vector<uint8_t> mp4_;        // the file's bytes as ffmpeg writes them
  std::string messages_;            // ffmpeg's stderr
  struct sigaction old_pipe_ = {};  // SIGPIPE's handler before us, restored when ffmpeg is done
  bool pipe_ignored_ = false;
};

}  // namespace matgat::render
