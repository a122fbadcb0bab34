// Data-parallel training end to end: `matgat train` under mpirun with 2 ranks.
//  - one update of 2 ranks x E envs equals one update of 1 rank with the same 2E envs
//  - SIGTERM to the ranks mid-run: both stop at the same update with a checkpoint; resuming continues
//    exactly as an uninterrupted run
//  - kill -9 of one rank ends the job non-zero within seconds, and the last checkpoint loads
//  - DD-PPO preemption: with nothing cut, the results are bit-identical to preemption off; a slow
//    rank (test hook MATGAT_TEST_SLOW) is cut short, the job finishes, the replicas stay identical
//  - the watchdog (test hook MATGAT_TEST_HANG) ends a job with a hung rank, naming rank and phase
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "core/atomic_file.h"
#include "core/build_info.h"
#include "train/checkpoint.h"
#include "tests/support/run_command.h"

namespace matgat {
namespace {

using test::CommandResult;
using test::run_command;

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

std::string temp_dir() {
  char tmpl[] = "/tmp/matgat_dist_XXXXXX";
  return mkdtemp(tmpl);
}

bool have_mpirun() { return MATGAT_HAVE_MPI && ::access(MATGAT_MPIEXEC, X_OK) == 0; }

std::string mpirun(int np) {
  return std::string(MATGAT_MPIEXEC) + " --allow-run-as-root --oversubscribe --mca btl self,vader -np " +
         std::to_string(np) + " ";
}

// A tiny cheetah run (no dead agents: every rank's loss averages the same number of entries, so
// averaging the ranks' gradients equals the gradient over all their samples).
std::string train_cmd(int envs, const std::string& run_dir, int64_t steps, const std::string& extra = "",
                      int minibatches = 1) {
  return std::string(MATGAT_BIN) + " train --env cheetah --envs " + std::to_string(envs) + " --rollout 8 --steps " +
         std::to_string(steps) + " --threads 1 --seed 3 --n-embd 16 --ppo-epoch 2 --num-mini-batch " +
         std::to_string(minibatches) +
         " --eval-episodes 0 --checkpoint-interval 1 --no-progress --run-dir " + run_dir + " " + extra;
}

int run_quiet(const std::string& cmd) { return run_command(cmd + " > /dev/null 2>&1").exit_code; }

// Runs `cmd` with the environment assignments `env` ("A=1 B=2", may be empty), at most 120 s;
// the output is stdout and stderr of every rank.
CommandResult run_captured(const std::string& env, const std::string& cmd) {
  return run_command("timeout 120 env " + env + " " + cmd + " 2>&1");
}

// The summary line every rank prints at the end of a multi-rank run.
struct RankLine {
  long long updates = -1, cut = -1;
  int kept_percent = -1;
  unsigned crc = 0;
};

RankLine rank_line(const std::string& out, int rank) {
  RankLine l;
  const std::string key = "rank " + std::to_string(rank) + "/2: ";
  const size_t p = out.find(key);
  if (p != std::string::npos)
    std::sscanf(out.c_str() + p + key.size(),
                "%lld updates, %lld rollouts cut by preemption (%d%% of their steps kept), parameters crc32c %x",
                &l.updates, &l.cut, &l.kept_percent, &l.crc);
  return l;
}

CheckpointData newest(const std::string& run_dir) {
  std::string chosen;
  return load_latest_checkpoint(run_dir, &chosen, [](const std::string&) {});
}

// Starts a long 2-rank run writing into `run` (the caller stops it); returns mpirun's pid.
pid_t start_long_run(const std::string& run) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::execl("/bin/sh", "sh", "-c", ("exec " + mpirun(2) + train_cmd(2, run, 100000 * 32) + " > /dev/null 2>&1").c_str(),
            static_cast<char*>(nullptr));
    ::_exit(127);
  }
  return pid;
}

// Waits (up to 60 s) until the run has written at least `n` checkpoints.
void wait_for_checkpoints(const std::string& run, size_t n) {
  const auto t0 = Clock::now();
  while (Clock::now() - t0 < std::chrono::seconds(60)) {
    if (fs::exists(run + "/checkpoints") && list_checkpoints(run).size() >= n) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

// The pids of the ranks of the run writing into `run`: processes whose command line starts with
// the matgat binary and names the run (mpirun's own command line starts with mpirun).
std::vector<long> rank_pids(const std::string& run) {
  const std::string cmd = "pgrep -f '^" + std::string(MATGAT_BIN) + " train .*" + run + "'";
  std::vector<long> pids;
  std::istringstream out(run_command(cmd).output);
  for (long pid = 0; out >> pid;) pids.push_back(pid);
  return pids;
}

class TwoRankTraining : public testing::Test {
 protected:
  void SetUp() override {
    if (!have_mpirun()) GTEST_SKIP() << "mpirun not found (install openmpi-bin); 2-rank training tests skipped";
    dir_ = temp_dir();
  }
  void TearDown() override {
    if (!dir_.empty()) fs::remove_all(dir_);
  }
  std::string dir_;
};

TEST_F(TwoRankTraining, TwoRanksOfEEnvsEqualOneRankOf2E) {
  ASSERT_EQ(run_quiet(train_cmd(4, dir_ + "/one", 32)), 0);
  ASSERT_EQ(run_quiet(mpirun(2) + train_cmd(2, dir_ + "/two", 32)), 0);
  const CheckpointData a = newest(dir_ + "/one"), b = newest(dir_ + "/two");
  ASSERT_EQ(a.update, 1);
  ASSERT_EQ(b.update, 1);
  EXPECT_EQ(a.env_steps, b.env_steps);
  ASSERT_EQ(a.params.size(), b.params.size());
  // The data are the same (rank r's envs are global envs r*E ...); only the order of float sums
  // differs. Adam divides each gradient by its own RMS, so a parameter whose gradient is pure
  // rounding noise can move by up to 2 lr in either run: allow that for a handful, require the
  // rest to agree to float precision.
  const double lr = 5e-5;  // cheetah's learning rate (MAT's train_mujoco.sh)
  size_t loose = 0;
  double worst = 0;
  for (size_t i = 0; i < a.params.size(); ++i) {
    const double d = std::fabs(static_cast<double>(a.params[i]) - b.params[i]);
    worst = std::max(worst, d);
    ASSERT_LE(d, 4 * lr + 1e-6) << "parameter " << i;
    loose += d > 1e-6 + 1e-5 * std::fabs(a.params[i]);
  }
  EXPECT_LE(loose, a.params.size() / 1000) << "of " << a.params.size() << " parameters";
  EXPECT_NEAR(a.vn_mean, b.vn_mean, 1e-6 * (1 + std::fabs(a.vn_mean)));
  std::printf("1 rank x 4 envs vs 2 ranks x 2 envs: max |dparam| %.3g, %zu of %zu beyond float tolerance\n", worst,
              loose, a.params.size());
}

TEST_F(TwoRankTraining, SigtermStopsBothRanksAndResumeContinuesExactly) {
  constexpr int kUpdates = 300;
  // Uninterrupted reference: 150 updates (tiny updates take ~20 ms, so the stop lands well before).
  ASSERT_EQ(run_quiet(mpirun(2) + train_cmd(2, dir_ + "/ref", kUpdates * 32)), 0);
  // Interrupted: SIGTERM to mpirun while training a much longer run, then resume to 12 updates.
  const std::string run = dir_ + "/cut";
  const pid_t pid = start_long_run(run);
  wait_for_checkpoints(run, 2);  // a few updates in, then stop the job
  // SIGTERM to every rank at once, as SLURM's scancel does (mpirun's own forwarding of SIGTERM
  // is tested in test_dist.cpp); the ranks agree on the update they stop at.
  const std::vector<long> ranks = rank_pids(run);
  ASSERT_EQ(ranks.size(), 2u);
  for (long r : ranks) ::kill(static_cast<pid_t>(r), SIGTERM);
  int status = 0;
  ::waitpid(pid, &status, 0);
  const CheckpointData cut = newest(run);
  ASSERT_GE(cut.update, 2);
  ASSERT_LT(cut.update, kUpdates) << "the run went past the reference before it was stopped";
  ASSERT_EQ(run_quiet(mpirun(2) + std::string(MATGAT_BIN) + " train --resume " + run + " --steps " +
                      std::to_string(kUpdates * 32) + " --threads 1 --no-progress"),
            0);
  const CheckpointData ref = newest(dir_ + "/ref"), res = newest(run);
  ASSERT_EQ(res.update, kUpdates);
  EXPECT_EQ(ref.params, res.params) << "resumed after update " << cut.update;
  EXPECT_EQ(ref.adam_m, res.adam_m);
  EXPECT_EQ(ref.vn_mean, res.vn_mean);
  std::printf("SIGTERM: stopped with a checkpoint at update %lld; resumed to %d, bit-identical\n",
              static_cast<long long>(cut.update), kUpdates);
}

TEST_F(TwoRankTraining, KilledRankEndsTheJobAndTheCheckpointLoads) {
  const std::string run = dir_ + "/killed";
  const pid_t pid = start_long_run(run);
  wait_for_checkpoints(run, 1);
  const std::vector<long> ranks = rank_pids(run);
  ASSERT_EQ(ranks.size(), 2u);
  const long rank_pid = ranks.back();
  const auto t_kill = Clock::now();
  ASSERT_EQ(::kill(static_cast<pid_t>(rank_pid), SIGKILL), 0);
  int status = 0;
  ::waitpid(pid, &status, 0);
  const double seconds = std::chrono::duration<double>(Clock::now() - t_kill).count();
  EXPECT_FALSE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "the job ended successfully after a rank died";
  EXPECT_LE(seconds, 10.0);
  const CheckpointData d = newest(run);  // throws if no checkpoint is usable
  EXPECT_GE(d.update, 1);
  std::printf("kill -9 of a rank: job ended in %.2f s; newest checkpoint (update %lld) loads\n", seconds,
              static_cast<long long>(d.update));
}

TEST_F(TwoRankTraining, RandomSeedIsDrawnOnceAndSharedByEveryRank) {
  // --seed -1 draws the seed at random: rank 0 draws it and every rank uses it, so the replicas
  // start equal and the end-of-run check passes; the run's header is printed once, not per rank
  std::string cmd = train_cmd(2, dir_ + "/random", 32);
  cmd.replace(cmd.find(" --seed 3 "), 10, " --seed -1 ");
  const CommandResult c = run_captured("", mpirun(2) + cmd);
  ASSERT_EQ(c.exit_code, 0) << c.output;
  auto count = [&](const std::string& key) {
    size_t n = 0;
    for (size_t p = c.output.find(key); p != std::string::npos; p = c.output.find(key, p + 1)) ++n;
    return n;
  };
  EXPECT_EQ(count("(drawn at random)"), 1u) << c.output;
  EXPECT_EQ(count("matgat train: "), 1u) << c.output;
  const RankLine r0 = rank_line(c.output, 0), r1 = rank_line(c.output, 1);
  ASSERT_EQ(r0.updates, 1) << c.output;
  EXPECT_EQ(r0.crc, r1.crc) << c.output;
}

TEST_F(TwoRankTraining, PreemptionWithNothingCutChangesNothing) {
  // 16 minibatches of 16 samples per rank: a cut rollout would have to keep all 8 steps, so no cut
  // can happen, but every rollout still runs the whole protocol (done messages, agreement)
  ASSERT_EQ(run_quiet(mpirun(2) + train_cmd(2, dir_ + "/off", 3 * 32, "--preempt-fraction 0", 16)), 0);
  const CommandResult on = run_captured("", mpirun(2) + train_cmd(2, dir_ + "/on", 3 * 32, "--preempt-fraction 0.5", 16));
  ASSERT_EQ(on.exit_code, 0) << on.output;
  EXPECT_EQ(rank_line(on.output, 0).cut, 0) << on.output;
  EXPECT_EQ(rank_line(on.output, 1).cut, 0) << on.output;
  const CheckpointData a = newest(dir_ + "/off"), b = newest(dir_ + "/on");
  ASSERT_EQ(a.update, 3);
  ASSERT_EQ(b.update, 3);
  EXPECT_EQ(a.env_steps, b.env_steps);
  EXPECT_EQ(a.params, b.params);
  EXPECT_EQ(a.adam_m, b.adam_m);
  EXPECT_EQ(a.vn_mean, b.vn_mean);
}

TEST_F(TwoRankTraining, SlowRankIsPreemptedAndTheReplicasStayIdentical) {
  // rank 1 sleeps 20 ms per env step; once rank 0 (1 of 2 ranks = 0.5) is done, rank 1 stops,
  // keeping >= 4 of its 16 steps; 2 minibatches per epoch on both ranks, of different sizes
  const std::string run = dir_ + "/slow";
  const int64_t steps = 6 * 64;  // 6 uncut updates' worth
  const CommandResult c = run_captured("MATGAT_TEST_SLOW=1:20", mpirun(2) +
                                  std::string(MATGAT_BIN) + " train --env cheetah --envs 2 --rollout 16 --steps " +
                                  std::to_string(steps) + " --threads 1 --seed 3 --n-embd 16 --ppo-epoch 2" +
                                  " --num-mini-batch 2 --eval-episodes 0 --checkpoint-interval 1 --no-progress" +
                                  " --preempt-fraction 0.5 --run-dir " + run);
  ASSERT_EQ(c.exit_code, 0) << c.output;
  const RankLine fast = rank_line(c.output, 0), slow = rank_line(c.output, 1);
  ASSERT_GE(fast.updates, 6) << c.output;
  EXPECT_EQ(fast.updates, slow.updates) << c.output;
  EXPECT_GE(slow.cut, 1) << c.output;
  EXPECT_GE(slow.kept_percent, 25) << c.output;
  EXPECT_LT(slow.kept_percent, 100) << c.output;
  // the replicas agree, and with the parameters rank 0 checkpointed
  EXPECT_EQ(fast.crc, slow.crc) << c.output;
  const CheckpointData d = newest(run);
  EXPECT_EQ(d.update, fast.updates);
  EXPECT_EQ(crc32c(d.params.data(), d.params.size() * sizeof(float)), fast.crc);
  // env steps count what was collected: a full rollout of rank 0 per update, part of rank 1's
  EXPECT_GE(d.env_steps, steps);
  EXPECT_LT(d.env_steps, d.update * 64);
  EXPECT_GE(d.env_steps, d.update * (32 + 8));
  std::printf("slow rank: %lld of %lld rollouts cut (%d%% of their steps kept); %lld env steps in %lld updates; "
              "replicas crc32c %08x on both ranks\n",
              slow.cut, slow.updates, slow.kept_percent, static_cast<long long>(d.env_steps),
              static_cast<long long>(d.update), fast.crc);
}

TEST_F(TwoRankTraining, WatchdogEndsTheJobNamingTheHungRankAndPhase) {
  // rank 1 hangs in its second rollout; rank 0 waits for it in a collective (twice the timeout),
  // so rank 1's own watchdog fires first and names it
  const CommandResult r = run_captured("MATGAT_TEST_HANG=1:rollout:2", mpirun(2) +
                                  train_cmd(2, dir_ + "/hang", 100 * 32, "--watchdog-seconds 2"));
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.exit_code, 124) << "the job hung until the test's timeout:\n" << r.output;
  EXPECT_NE(r.output.find("watchdog: rank 1 stuck in phase 'rollout' for more than 2.0 s"), std::string::npos)
      << r.output;
  // rank 0 hangs while writing its checkpoint
  const CommandResult c = run_captured("MATGAT_TEST_HANG=0:checkpoint:1", mpirun(2) +
                                  train_cmd(2, dir_ + "/hang0", 100 * 32, "--watchdog-seconds 1"));
  EXPECT_NE(c.exit_code, 0) << c.output;
  EXPECT_NE(c.exit_code, 124) << c.output;
  EXPECT_NE(c.output.find("watchdog: rank 0 stuck in phase 'checkpoint' for more than 1.0 s"), std::string::npos)
      << c.output;
}

TEST(SingleProcessTraining, WatchdogEndsAHungRun) {
  const std::string dir = temp_dir();
  const CommandResult r =
      run_captured("MATGAT_TEST_HANG=0:update:1", train_cmd(2, dir + "/one", 100 * 32, "--watchdog-seconds 1"));
  EXPECT_EQ(r.exit_code, 4) << r.output;
  EXPECT_NE(r.output.find("watchdog: rank 0 stuck in phase 'update' for more than 1.0 s"), std::string::npos)
      << r.output;
  fs::remove_all(dir);
}

TEST(SingleProcessTraining, MalformedTestHookIsAOneLineError) {
  const std::string dir = temp_dir();
  const CommandResult r = run_captured("MATGAT_TEST_SLOW=fast", train_cmd(2, dir + "/run", 32));
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("MATGAT_TEST_SLOW='fast': expected RANK:MILLISECONDS"), std::string::npos) << r.output;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace matgat
