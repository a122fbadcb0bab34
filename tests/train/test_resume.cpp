// Kill -9 and resume: a run killed after its checkpoint at update 2 (mid-way through update 3)
// and resumed reaches update 4 with parameters, Adam moments and value-normaliser state
// bit-identical to an uninterrupted run.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>

#include "core/cpu.h"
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

// The update precision is a run setting, not part of the checkpoint: an fp32 run resumes in bf16
// and back (resume_trainer's override, `matgat train --resume DIR --update-precision ...`), and
// without the override a resumed run keeps its config's precision.
TEST(Resume, EitherUpdatePrecisionResumesTheCheckpoint) {
  MATGAT_NEED_ENV(env);
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  const TrainConfig c = test::tiny_config(env, 2);
  const std::string dir = fresh_dir("matgat_precision");
  Trainer(c, dir).run();  // 4 updates in fp32
  const int64_t per = c.samples_per_update();
  auto b = resume_trainer(dir, 6 * per, 0, "bf16");
  EXPECT_EQ(b->config().update_precision, "bf16");
  EXPECT_EQ(b->policy().config().update_precision, "bf16");
  EXPECT_EQ(b->update_count(), 4);
  b->run();
  EXPECT_EQ(b->update_count(), 6);
  auto kept = resume_trainer(dir, 7 * per, 0);  // the checkpoint's config now says bf16
  EXPECT_EQ(kept->policy().config().update_precision, "bf16");
  kept.reset();
  auto f = resume_trainer(dir, 8 * per, 0, "fp32");
  EXPECT_EQ(f->policy().config().update_precision, "fp32");
  f->run();
  EXPECT_EQ(f->update_count(), 8);
  for (float p : f->policy().params()) ASSERT_TRUE(std::isfinite(p));
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace matgat
