// Runs a shell command from a test and captures what it prints (stdout; append " 2>&1" to the
// command for stderr too) and its exit code.
#pragma once

#include <sys/wait.h>

#include <cstdio>
#include <string>

namespace matgat::test {

struct CommandResult {
  int exit_code = -1;  // the command's exit status; 128 when it died by a signal, -1 if it never ran
  std::string output;
};

inline CommandResult run_command(const std::string& cmd) {
  CommandResult r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) r.output.append(buf, n);
  const int rc = ::pclose(p);
  r.exit_code = WIFEXITED(rc) ? WEXITSTATUS(rc) : 128;
  return r;
}

}  // namespace matgat::test
