// The process group: single-process behaviour in this binary, and 2-rank behaviour by running
// dist_worker under mpirun (allreduce, agreement on stop, a dead rank, a hung rank).
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>
#include <thread>

#include "core/build_info.h"
#include "train/dist/comm.h"

namespace matgat {
namespace {

struct RunResult {
  int exit_code = -1;
  double seconds = 0;
  std::string output;
};

std::string mpirun_prefix() {
  return std::string(MATGAT_MPIEXEC) + " --allow-run-as-root --oversubscribe --mca btl self,vader -np 2 ";
}

bool have_mpirun() { return MATGAT_HAVE_MPI && std::string(MATGAT_MPIEXEC).size() > 0 && ::access(MATGAT_MPIEXEC, X_OK) == 0; }

// Runs `cmd` through the shell, capturing stdout+stderr; if `sigterm_after` > 0, sends SIGTERM
// to the launched mpirun after that many seconds.
RunResult run(const std::string& cmd, double sigterm_after = 0) {
  int pipefd[2];
  EXPECT_EQ(::pipe(pipefd), 0);
  const auto t0 = std::chrono::steady_clock::now();
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::dup2(pipefd[1], 1);
    ::dup2(pipefd[1], 2);
    ::close(pipefd[0]);
    ::execl("/bin/sh", "sh", "-c", ("exec " + cmd).c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ::close(pipefd[1]);
  std::thread killer;
  if (sigterm_after > 0)
    killer = std::thread([pid, sigterm_after] {
      std::this_thread::sleep_for(std::chrono::duration<double>(sigterm_after));
      ::kill(pid, SIGTERM);
    });
  RunResult r;
  char buf[4096];
  ssize_t n;
  while ((n = ::read(pipefd[0], buf, sizeof buf)) > 0) r.output.append(buf, static_cast<size_t>(n));
  ::close(pipefd[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  if (killer.joinable()) killer.join();
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return r;
}

TEST(Communicator, SingleProcessIsIdentity) {
  Communicator& c = Communicator::world();
  EXPECT_EQ(c.rank(), 0);
  EXPECT_EQ(c.size(), 1);
  EXPECT_TRUE(c.is_root());
  std::vector<float> g = {1.5f, -2.0f};
  c.allreduce_mean(g.data(), g.size());
  EXPECT_EQ(g[0], 1.5f);
  EXPECT_EQ(g[1], -2.0f);
  EXPECT_TRUE(c.any(true));
  EXPECT_FALSE(c.any(false));
  EXPECT_FALSE(c.mode().empty());
}

TEST(Communicator, StopFlag) {
  EXPECT_FALSE(stop_requested());
  request_stop();
  EXPECT_TRUE(stop_requested());
}

class TwoRanks : public testing::Test {
 protected:
  void SetUp() override {
    if (!have_mpirun()) GTEST_SKIP() << "mpirun not found (install openmpi-bin); 2-rank tests skipped";
  }
};

TEST_F(TwoRanks, AllreduceMeanAndSums) {
  const RunResult r = run(mpirun_prefix() + MATGAT_DIST_WORKER + " allreduce");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("rank 0/2: allreduce ok"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("rank 1/2: allreduce ok"), std::string::npos) << r.output;
}

TEST_F(TwoRanks, SigtermStopsEveryRankAtTheSameUpdate) {
  const RunResult r = run(mpirun_prefix() + MATGAT_DIST_WORKER + " stop", 2.0);
  // Both ranks report the same update number.
  int u0 = -1, u1 = -1;
  for (size_t p = 0; (p = r.output.find("stopped at update ", p)) != std::string::npos; ++p) {
    const size_t line = r.output.rfind("rank ", p);
    const int rank = std::atoi(r.output.c_str() + line + 5);
    const int upd = std::atoi(r.output.c_str() + p + 18);
    (rank == 0 ? u0 : u1) = upd;
  }
  EXPECT_GE(u0, 0) << r.output;
  EXPECT_EQ(u0, u1) << r.output;
  // Each rank returned 0 after agreeing to stop. Open MPI 4.1's mpirun itself still reports 1
  // after it was signalled (it forwards SIGTERM to the ranks and counts itself as aborted), so
  // the launcher's code is checked only for "not killed": both ranks finished on their own.
  EXPECT_TRUE(r.exit_code == 0 || r.exit_code == 1) << r.exit_code << "\n" << r.output;
  std::printf("sigterm: both ranks stopped at update %d; mpirun exit code %d\n", u0, r.exit_code);
}

TEST_F(TwoRanks, DeadRankEndsTheJobNonZero) {
  const RunResult r = run("timeout 60 " + mpirun_prefix() + MATGAT_DIST_WORKER + " die");
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.exit_code, 124) << "the job hung until the 60 s timeout:\n" << r.output;
  EXPECT_LT(r.seconds, 30.0) << r.output;
  std::printf("dead rank: job ended with code %d after %.2f s\n", r.exit_code, r.seconds);
}

TEST_F(TwoRanks, WatchdogNamesTheHungRankAndPhase) {
  const RunResult r = run("timeout 60 " + mpirun_prefix() + MATGAT_DIST_WORKER + " hang");
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.exit_code, 124) << r.output;
  EXPECT_NE(r.output.find("rank 1 stuck in phase 'rollout'"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace matgat
