// Kill -9 and resume: a run killed after its checkpoint at update 2 (mid-way through update 3)
// and resumed reaches update 4 with parameters, Adam moments and value-normaliser state
// bit-identical to an uninterrupted run.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>

#include "tests/train/trainer_fixture.h"
#include "train/trainer.h"

namespace matgat {
namespace {

std::string fresh_dir(const char* name) {
  const auto d = std::filesystem::temp_directory_path() / (std::string(name) + "." + std::to_string(::getpid()));
  std::filesystem::remove_all(d);
  return d.string();
}

TEST(Resume, KilledRunResumesBitIdentical) {
  MATGAT_NEED_ENV(env);
  const TrainConfig c = test::tiny_config(env, 2);
  const std::string killed = fresh_dir("matgat_killed"), whole = fresh_dir("matgat_whole");
  // the run that gets killed, in a child process: SIGKILL in the middle of update 3
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    Trainer t(c, killed);
    t.run([&](int64_t u) {
      if (u == 2) {
        t.collect_rollout();  // half of the next iteration, then the kill
        ::raise(SIGKILL);
      }
    });
    ::_exit(3);  // never reached
  }
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFSIGNALED(status)) << "child exited with " << status;
  ASSERT_EQ(WTERMSIG(status), SIGKILL);
  ASSERT_EQ(list_checkpoints(killed).size(), 1u);
  // resumed
  auto r = resume_trainer(killed, 0, 0);
  EXPECT_EQ(r->update_count(), 2);
  r->run();
  // uninterrupted
  Trainer w(c, whole);
  w.run();
  CheckpointData a = r->snapshot(), b = w.snapshot();
  EXPECT_EQ(a.update, 4);
  EXPECT_EQ(a.update, b.update);
  EXPECT_EQ(a.env_steps, b.env_steps);
  EXPECT_EQ(a.params, b.params);
  EXPECT_EQ(a.adam_m, b.adam_m);
  EXPECT_EQ(a.adam_v, b.adam_v);
  EXPECT_EQ(a.vn_mean, b.vn_mean);
  EXPECT_EQ(a.vn_mean_sq, b.vn_mean_sq);
  EXPECT_EQ(a.adam_step, b.adam_step);
  // the final checkpoints on disk hold the same state too (wall time aside)
  CheckpointData fa = load_checkpoint(checkpoint_path(killed, 4)), fb = load_checkpoint(checkpoint_path(whole, 4));
  fa.wall_seconds = fb.wall_seconds = 0;
  fa.config_json = fb.config_json = "";
  EXPECT_EQ(encode_checkpoint(fa), encode_checkpoint(fb));
  // progress.csv of the resumed run has each update once
  EXPECT_EQ(read_progress_csv(killed + "/progress.csv", 1000).size(), 4u);
  std::filesystem::remove_all(killed);
  std::filesystem::remove_all(whole);
}

}  // namespace
}  // namespace matgat
