#include "apps/render/video.h"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"

extern char** environ;

namespace matgat::render {
namespace {

std::string folder_of(const std::string& path) {
  const std::string f = std::filesystem::path(path).parent_path().string();
  return f.empty() ? "." : f;
}

// The last non-empty line of ffmpeg's log (its error), or a note that it printed none.
std::string last_line(const std::string& log_path) {
  std::ifstream in(log_path);
  std::string line, last;
  while (std::getline(in, line))
    if (!line.empty()) last = line;
  return last.empty() ? "(no message)" : last;
}

}  // namespace

std::string find_ffmpeg() {
  const char* path = std::getenv("PATH");
  std::string dirs = path ? path : "/usr/bin:/bin";
  size_t b = 0;
  while (b <= dirs.size()) {
    size_t e = dirs.find(':', b);
    if (e == std::string::npos) e = dirs.size();
    const std::string candidate = (e > b ? dirs.substr(b, e - b) : ".") + "/ffmpeg";
    if (::access(candidate.c_str(), X_OK) == 0) return candidate;
    b = e + 1;
  }
  return "";
}

Mp4Pipe::Mp4Pipe(const std::string& path, int width, int height, int fps)
    : path_(path), width_(width), height_(height) {
  const std::string ffmpeg = find_ffmpeg();
  if (ffmpeg.empty()) throw Error(cat("--out '", path, "': MP4 output needs ffmpeg, which is not on PATH: apt-get install ffmpeg"));
  const std::string folder = folder_of(path);
  if (::access(folder.c_str(), W_OK) != 0)
    throw Error(cat("cannot write '", path, "': ", std::strerror(errno)));
  tmp_ = cat(path, ".tmp.", ::getpid());
  log_ = tmp_ + ".log";
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0) throw Error(cat("pipe for ffmpeg: ", std::strerror(errno)));
  // ffmpeg reads raw RGB on stdin, writes nothing on stdout, its messages into the log file
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, fds[0], 0);
  posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 2, log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  const std::string size = cat(width, "x", height), rate = cat(fps);
  const char* argv[] = {ffmpeg.c_str(), "-hide_banner", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                        "-video_size", size.c_str(), "-framerate", rate.c_str(), "-i", "pipe:0", "-vf",
                        "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
                        "-movflags", "+faststart", "-f", "mp4", "-y", tmp_.c_str(), nullptr};
  const int rc = ::posix_spawn(&pid_, ffmpeg.c_str(), &fa, nullptr, const_cast<char* const*>(argv), environ);
  posix_spawn_file_actions_destroy(&fa);
  ::close(fds[0]);
  if (rc != 0) {
    ::close(fds[1]);
    pid_ = -1;
    cleanup();
    throw Error(cat("cannot start ", ffmpeg, ": ", std::strerror(rc)));
  }
  fd_ = fds[1];
  // a dead ffmpeg must show as EPIPE on write, not kill us with SIGPIPE
  struct sigaction ignore = {};
  ignore.sa_handler = SIG_IGN;
  pipe_ignored_ = ::sigaction(SIGPIPE, &ignore, &old_pipe_) == 0;
}

Mp4Pipe::~Mp4Pipe() {
  if (pid_ > 0) ::kill(pid_, SIGTERM);
  cleanup();
}

void Mp4Pipe::add(const std::vector<uint8_t>& rgb) {
  if (rgb.size() != static_cast<size_t>(width_) * height_ * 3) fail("frame of the wrong size");
  MATGAT_CHECK(fd_ >= 0, "Mp4Pipe::add after finish()");
  size_t done = 0;
  while (done < rgb.size()) {
    const ssize_t n = ::write(fd_, rgb.data() + done, rgb.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) fail(cat("ffmpeg stopped reading frames (", std::strerror(errno), ")"));
    done += static_cast<size_t>(n);
  }
  ++frames_;
}

uint64_t Mp4Pipe::finish() {
  MATGAT_CHECK(fd_ >= 0, "Mp4Pipe::finish twice");
  if (frames_ == 0) fail("no frames to encode");
  ::close(fd_);
  fd_ = -1;
  const int status = wait_ffmpeg();
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    fail(WIFEXITED(status) ? cat("exit ", WEXITSTATUS(status)) : cat("signal ", WTERMSIG(status)));
  ::chmod(tmp_.c_str(), 0644);
  if (::rename(tmp_.c_str(), path_.c_str()) != 0) fail(cat("rename to '", path_, "': ", std::strerror(errno)));
  const uint64_t bytes = std::filesystem::file_size(path_);
  cleanup();
  return bytes;
}

void Mp4Pipe::fail(const std::string& what) {
  if (fd_ >= 0) ::close(fd_), fd_ = -1;
  if (pid_ > 0) wait_ffmpeg();
  const std::string msg = cat("ffmpeg could not write '", path_, "': ", what, ": ", last_line(log_));
  cleanup();
  throw Error(msg);
}

int Mp4Pipe::wait_ffmpeg() {
  int status = 0;
  while (::waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  return status;
}

void Mp4Pipe::cleanup() {
  if (fd_ >= 0) ::close(fd_), fd_ = -1;
  if (pid_ > 0) wait_ffmpeg();
  if (!tmp_.empty()) ::unlink(tmp_.c_str());
  if (!log_.empty()) ::unlink(log_.c_str());
  if (pipe_ignored_) ::sigaction(SIGPIPE, &old_pipe_, nullptr);
  pipe_ignored_ = false;
}

}  // namespace matgat::render
