#include "apps/render/video.h"

#include <fcntl.h>
#include <poll.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>

#include "core/atomic_file.h"
#include "core/error.h"

extern char** environ;

namespace matgat::render {
namespace {

// The last non-empty line of ffmpeg's messages (its error), or a note that it printed none.
std::string last_line(const std::string& text) {
  std::string last, line;
  for (char c : text + "\n") {
    if (c != '\n') {
      line += c;
      continue;
    }
    if (!line.empty()) last = line;
    line.clear();
  }
  return last.empty() ? "(no message)" : last;
}

// Reads `out` (into bytes) and `err` (into text) until both are closed.
void drain(int out, int err, std::vector<uint8_t>* bytes, std::string* text) {
  pollfd fds[2] = {{out, POLLIN, 0}, {err, POLLIN, 0}};
  int open = 2;
  char buf[1 << 16];
  while (open > 0) {
    if (::poll(fds, 2, -1) < 0) {
      if (errno == EINTR) continue;
      break;
    }
    for (pollfd& p : fds) {
      if (p.fd < 0 || !(p.revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const ssize_t n = ::read(p.fd, buf, sizeof buf);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) {
        ::close(p.fd);
        p.fd = -1;
        --open;
        continue;
      }
      if (&p == &fds[0]) bytes->insert(bytes->end(), buf, buf + n);
      else text->append(buf, static_cast<size_t>(n));
    }
  }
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

Mp4Pipe::Mp4Pipe(const std::string& path, int width, int height, int fps) : path_(path), width_(width), height_(height) {
  const std::string ffmpeg = find_ffmpeg();
  if (ffmpeg.empty()) throw Error(cat("--out '", path, "': MP4 output needs ffmpeg, which is not on PATH: apt-get install ffmpeg"));
  std::string folder = std::filesystem::path(path).parent_path().string();
  if (folder.empty()) folder = ".";
  if (::access(folder.c_str(), W_OK) != 0) throw Error(cat("cannot write '", path, "': ", std::strerror(errno)));
  int in[2], out[2], err[2];
  if (::pipe2(in, O_CLOEXEC) != 0) throw Error(cat("pipe for ffmpeg: ", std::strerror(errno)));
  if (::pipe2(out, O_CLOEXEC) != 0 || ::pipe2(err, O_CLOEXEC) != 0) {
    const int e = errno;
    for (int fd : {in[0], in[1], out[0], out[1]}) ::close(fd);
    throw Error(cat("pipe for ffmpeg: ", std::strerror(e)));
  }
  // ffmpeg: raw RGB on stdin, a fragmented MP4 (it cannot seek back in a pipe) on stdout
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, in[0], 0);
  posix_spawn_file_actions_adddup2(&fa, out[1], 1);
  posix_spawn_file_actions_adddup2(&fa, err[1], 2);
  const std::string size = cat(width, "x", height), rate = cat(fps);
  const char* argv[] = {ffmpeg.c_str(), "-nostdin", "-hide_banner", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt",
                        "rgb24", "-video_size", size.c_str(), "-framerate", rate.c_str(), "-i", "pipe:0", "-vf",
                        "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
                        "-movflags", "frag_keyframe+empty_moov+default_base_moof", "-f", "mp4", "pipe:1", nullptr};
  const int rc = ::posix_spawn(&pid_, ffmpeg.c_str(), &fa, nullptr, const_cast<char* const*>(argv), environ);
  posix_spawn_file_actions_destroy(&fa);
  for (int fd : {in[0], out[1], err[1]}) ::close(fd);
  if (rc != 0) {
    for (int fd : {in[1], out[0], err[0]}) ::close(fd);
    pid_ = -1;
    throw Error(cat("cannot start ", ffmpeg, ": ", std::strerror(rc)));
  }
  in_fd_ = in[1];
  reader_ = std::thread(drain, out[0], err[0], &mp4_, &messages_);
  // a dead ffmpeg must show as EPIPE on write, not kill us with SIGPIPE
  struct sigaction ignore = {};
  ignore.sa_handler = SIG_IGN;
  pipe_ignored_ = ::sigaction(SIGPIPE, &ignore, &old_pipe_) == 0;
}

Mp4Pipe::~Mp4Pipe() {
  if (pid_ > 0) ::kill(pid_, SIGTERM);
  if (pid_ > 0 || reader_.joinable()) stop_ffmpeg();
}

void Mp4Pipe::add(const std::vector<uint8_t>& rgb) {
  if (rgb.size() != static_cast<size_t>(width_) * height_ * 3) fail("frame of the wrong size");
  MATGAT_CHECK(in_fd_ >= 0, "Mp4Pipe::add after finish()");
  size_t done = 0;
  while (done < rgb.size()) {
    const ssize_t n = ::write(in_fd_, rgb.data() + done, rgb.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) fail(cat("ffmpeg stopped reading frames (", std::strerror(errno), ")"));
    done += static_cast<size_t>(n);
  }
  ++frames_;
}

uint64_t Mp4Pipe::finish() {
  MATGAT_CHECK(pid_ > 0, "Mp4Pipe::finish twice");
  if (frames_ == 0) fail("no frames to encode");
  const int status = stop_ffmpeg();
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw Error(cat("ffmpeg could not encode '", path_, "' (", WIFEXITED(status) ? cat("exit ", WEXITSTATUS(status)) :
                    cat("signal ", WTERMSIG(status)), "): ", last_line(messages_)));
  write_file_atomic(path_, std::span<const uint8_t>(mp4_));
  return mp4_.size();
}

void Mp4Pipe::fail(const std::string& what) {
  if (pid_ > 0) stop_ffmpeg();
  throw Error(cat("ffmpeg could not encode '", path_, "': ", what, ": ", last_line(messages_)));
}

int Mp4Pipe::stop_ffmpeg() {
  if (in_fd_ >= 0) ::close(in_fd_), in_fd_ = -1;
  if (reader_.joinable()) reader_.join();
  int status = 0;
  if (pid_ > 0)
    while (::waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
    }
  pid_ = -1;
  if (pipe_ignored_) ::sigaction(SIGPIPE, &old_pipe_, nullptr);
  pipe_ignored_ = false;
  return status;
}

}  // namespace matgat::render
