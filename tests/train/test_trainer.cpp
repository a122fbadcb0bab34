// The trainer loop on a real simulator and model: an update lowers the PPO loss, runs are the
// same at 1 and 2 threads, checkpoints round-trip byte-identically, the loop does not allocate,
// evaluation plays the asked episodes, and a non-finite loss stops the update naming it.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <vector>

#include "core/atomic_file.h"
#include "core/cpu.h"
#include "core/error.h"
#include "tests/support/alloc_counter.h"
#include "tests/train/trainer_fixture.h"
#include "train/tb_writer.h"
#include "train/trainer.h"

namespace matgat {
namespace {

void iterate(Trainer& t) {
  t.collect_rollout();
  t.compute_targets();
  t.update();
  t.finish_iteration();
}

TEST(Trainer, OneUpdateLowersTheLossOnItsBatch) {
  MATGAT_NEED_ENV(env);
  TrainConfig c = test::tiny_config(env, 2);
  c.lr = 1e-3f;
  c.num_mini_batch = 1;
  Trainer t(c, "");
  t.collect_rollout();
  t.compute_targets();
  const std::vector<float> before(t.policy().params().begin(), t.policy().params().end());
  t.update();
  const std::vector<float> after(t.policy().params().begin(), t.policy().params().end());
  ASSERT_NE(before, after);
  const double loss_after = t.batch_loss();
  std::memcpy(t.policy().params().data(), before.data(), before.size() * sizeof(float));
  const double loss_before = t.batch_loss();
  EXPECT_LT(loss_after, loss_before) << "before " << loss_before << " after " << loss_after;
}

std::vector<float> params_after(const TrainConfig& c, int updates, double* vn_mean) {
  Trainer t(c, "");
  for (int u = 0; u < updates; ++u) iterate(t);
  if (vn_mean) *vn_mean = t.value_norm().running_mean;
  return {t.policy().params().begin(), t.policy().params().end()};
}

TEST(Trainer, SameResultAtOneAndTwoThreads) {
  MATGAT_NEED_ENV(env);
  double m1 = 0, m2 = 0;
  const auto p1 = params_after(test::tiny_config(env, 1), 2, &m1);
  const auto p2 = params_after(test::tiny_config(env, 2), 2, &m2);
  ASSERT_EQ(p1.size(), p2.size());
  EXPECT_EQ(std::memcmp(p1.data(), p2.data(), p1.size() * sizeof(float)), 0);
  EXPECT_EQ(m1, m2);
  // and a different seed gives a different run
  TrainConfig other = test::tiny_config(env, 2);
  other.seed = 12;
  EXPECT_NE(params_after(other, 2, nullptr), p2);
}

// update_precision: a config key (config.json round trip, one-line errors naming it); a bf16 run is
// bit-identical at 1 and 2 threads, and its first update lands near the fp32 one's (act() is fp32,
// so the rollouts are the same; only the update's linear layers round to bf16).
TEST(Trainer, UpdatePrecisionIsAConfigKey) {
  MATGAT_NEED_ENV(env);
  TrainConfig c = test::tiny_config(env, 1);
  EXPECT_EQ(c.update_precision, "fp32");
  c.update_precision = "fp16";
  try {
    validate(c);
    ADD_FAILURE() << "fp16 accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("unknown update-precision 'fp16'"), std::string::npos) << e.what();
  }
  c.update_precision = "bf16";
  if (!avx512_bf16_available()) {
    EXPECT_THROW(validate(c), Error);
    GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  }
  EXPECT_EQ(config_from_json(config_to_json(c), "test").update_precision, "bf16");
  set_simd_override(SimdLevel::Avx2);
  try {
    validate(c);
    ADD_FAILURE() << "bf16 accepted under avx2";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("config key 'update-precision': got bf16"), std::string::npos) << e.what();
  }
  clear_simd_override();
}

TEST(Trainer, Bf16UpdateSameAtOneAndTwoThreadsAndNearFp32) {
  MATGAT_NEED_ENV(env);
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  TrainConfig b1 = test::tiny_config(env, 1), b2 = test::tiny_config(env, 2), f = test::tiny_config(env, 2);
  b1.update_precision = b2.update_precision = "bf16";
  const auto p1 = params_after(b1, 2, nullptr), p2 = params_after(b2, 2, nullptr);
  ASSERT_EQ(p1.size(), p2.size());
  EXPECT_EQ(std::memcmp(p1.data(), p2.data(), p1.size() * sizeof(float)), 0);
  const auto p0 = params_after(f, 0, nullptr), pf = params_after(f, 1, nullptr), pb = params_after(b2, 1, nullptr);
  double step = 0, diff = 0;
  for (size_t i = 0; i < p0.size(); ++i)
    step += double(pf[i] - p0[i]) * (pf[i] - p0[i]), diff += double(pb[i] - pf[i]) * (pb[i] - pf[i]);
  std::printf("one update: |bf16 - fp32| / |fp32 step| = %.3e\n", std::sqrt(diff / step));
  EXPECT_GT(step, 0);
  EXPECT_LT(std::sqrt(diff / step), 0.05);  // measured 5e-3
}

// The PPO ratio's noise: at the first epoch of each update the ratio is exp(logp_eval - logp_act),
// where act() (always fp32) gave logp_act with the same parameters. In fp32 the two differ by
// rounding only; in bf16 by the update's bf16 rounding, which must stay far inside the clip. Runs
// `updates` updates of `env` in `precision` and returns |logp_eval - logp_act| over the active
// agents (all updates), printing median / p99 / max and the share over the clip.
std::vector<double> ratio_noise(const std::string& env, const std::string& precision, int updates, double* clip) {
  TrainConfig c = default_config(env);
  c.update_precision = precision;
  c.eval_episodes = 0, c.progress = false, c.threads = 2, c.seed = 1;
  c.steps = c.samples_per_update() * updates;
  *clip = c.clip;
  if (c.num_mini_batch != 1) ADD_FAILURE() << "batch_loss() leaves the whole batch in the minibatch only then";
  Trainer t(c, "");
  std::vector<double> all;
  for (int u = 0; u < updates; ++u) {
    t.collect_rollout();
    t.compute_targets();
    t.batch_loss();  // evaluate over the whole batch with the parameters act() had
    const Minibatch& mb = t.minibatch();
    const size_t BA = static_cast<size_t>(mb.batch()) * t.env_spec().n_agents;
    const size_t kd = t.env_spec().discrete ? 1 : t.env_spec().action_dim;
    for (size_t i = 0; i < BA; ++i)
      if (mb.active[i])
        for (size_t k = 0; k < kd; ++k) all.push_back(std::fabs(double(mb.logp[i * kd + k]) - mb.old_logp[i * kd + k]));
    t.update();
    t.finish_iteration();
  }
  std::sort(all.begin(), all.end());
  const auto q = [&](double f) { return all[std::min(all.size() - 1, static_cast<size_t>(f * all.size()))]; };
  size_t over = 0;
  for (double x : all) over += std::fabs(std::exp(x) - 1) > c.clip;
  std::printf("%s %s, %d updates: n %zu |dlogp| median %.2e p99 %.2e max %.2e; |ratio - 1| > clip %.2f: %.4f%%\n",
              env.c_str(), precision.c_str(), updates, all.size(), q(0.5), q(0.99), all.back(), c.clip,
              100.0 * over / all.size());
  return all;
}

// MATGAT_RATIO_ENV / _UPDATES set a longer measurement (3m's whole 250-update run measured bf16
// median 6.7e-4, p99 9.9e-3, max 4.7e-2 against the clip 0.05: docs/training.md); by default 8
// updates of 3m, where bf16 measured max ~1e-3 and fp32 ~1e-6.
TEST(Trainer, RatioNoiseAtTheFirstEpochStaysInsideTheClip) {
  const char* e = std::getenv("MATGAT_RATIO_ENV");
  const char* n = std::getenv("MATGAT_RATIO_UPDATES");
  const std::string map = e ? e : "smac:3m";
  const auto ids = vecenv_ids();
  if (std::find(ids.begin(), ids.end(), map) == ids.end()) GTEST_SKIP() << "no " << map << " in this build";
  const int updates = n ? std::atoi(n) : 8;
  double clip = 0;
  const auto fp32 = ratio_noise(map, "fp32", updates, &clip);
  ASSERT_FALSE(fp32.empty());
  EXPECT_LT(fp32.back(), 1e-4);  // rounding only
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  const auto bf16 = ratio_noise(map, "bf16", updates, &clip);
  ASSERT_FALSE(bf16.empty());
  EXPECT_GT(bf16.back(), fp32.back());  // the bf16 path did run
  EXPECT_LT(bf16[bf16.size() / 2], 0.01 * clip);
  EXPECT_LT(bf16.back(), clip);
}

// The env's nonzeros form of the observations (StepOut::obs_rows) carries the dense rows' values,
// so a run that takes it - the rollout and the minibatches keep the nonzeros, the policy takes
// them as they are (EvalIn::obs_rows) - trains bit-identically to one that takes dense rows.
TEST(Trainer, ObsRowsTrainExactlyAsDenseRows) {
  MATGAT_NEED_ENV(env);
  TrainConfig rows = test::tiny_config(env, 2), dense = rows;
  rows.obs = "rows", dense.obs = "dense";  // 3m's auto is dense (obs_rows_chosen)
  {
    if (env == "cheetah") GTEST_SKIP() << env << " writes dense observations only";
    Trainer t(rows, "");
    ASSERT_TRUE(t.buffer().shape().obs_rows());
    ASSERT_EQ(t.minibatch().eval_in().obs, nullptr);
    ASSERT_NE(t.minibatch().eval_in().obs_rows.row_ptr, nullptr);
    Trainer d(dense, "");
    ASSERT_FALSE(d.buffer().shape().obs_rows());
    ASSERT_NE(d.minibatch().eval_in().obs, nullptr);
  }
  double m1 = 0, m2 = 0;
  const auto p1 = params_after(rows, 2, &m1), p2 = params_after(dense, 2, &m2);
  ASSERT_EQ(p1.size(), p2.size());
  EXPECT_EQ(std::memcmp(p1.data(), p2.data(), p1.size() * sizeof(float)), 0);
  EXPECT_EQ(m1, m2);
}

// The same on the maps whose rows form is the default ("auto") and whose minibatches' obs chunks
// take the sparse embedding from the nonzeros (27m_vs_30m ~8% nonzeros, MMM2 ~14%), and at 1
// thread as at 2.
TEST(Trainer, ObsRowsTrainExactlyAsDenseRowsOnTheRowsMaps) {
  const auto ids = vecenv_ids();
  for (const char* env : {"smac:MMM2", "smac:27m_vs_30m"}) {
    if (std::find(ids.begin(), ids.end(), env) == ids.end()) GTEST_SKIP() << "no " << env << " in this build";
    TrainConfig rows = test::tiny_config(env, 2), dense = rows;
    dense.obs = "dense";
    {
      Trainer t(rows, "");
      ASSERT_TRUE(t.buffer().shape().obs_rows()) << env;
      ASSERT_EQ(t.minibatch().eval_in().obs, nullptr) << env;
    }
    TrainConfig rows1 = rows;
    rows1.threads = 1;
    double m1 = 0, m2 = 0, m3 = 0;
    const auto p1 = params_after(rows, 2, &m1), p2 = params_after(dense, 2, &m2), p3 = params_after(rows1, 2, &m3);
    ASSERT_EQ(p1.size(), p2.size());
    EXPECT_EQ(std::memcmp(p1.data(), p2.data(), p1.size() * sizeof(float)), 0) << env;
    EXPECT_EQ(m1, m2) << env;
    EXPECT_EQ(p1, p3) << env << ": 1 thread against 2";
    EXPECT_EQ(m1, m3) << env;
  }
}

TEST(Trainer, CheckpointRoundTripIsByteIdentical) {
  MATGAT_NEED_ENV(env);
  const TrainConfig c = test::tiny_config(env, 2);
  Trainer a(c, "");
  iterate(a);
  const auto bytes = encode_checkpoint(a.snapshot());
  Trainer b(c, "");
  b.restore(decode_checkpoint(std::string(bytes.begin(), bytes.end()), "mem"));
  EXPECT_EQ(encode_checkpoint(b.snapshot()), bytes);
  // and the restored trainer continues exactly like the original does from the same episode
  // starts (a restore resets the envs to the checkpoint's reset number, as a run does after saving)
  a.reset_envs();
  iterate(a);
  iterate(b);
  EXPECT_EQ(encode_checkpoint(a.snapshot()), encode_checkpoint(b.snapshot()));
}

TEST(Trainer, LoopDoesNotAllocateAfterWarmup) {
  MATGAT_NEED_ENV(env);
  Trainer t(test::tiny_config(env, 2), "");
  iterate(t);
  test::AllocationScope scope;
  iterate(t);
  EXPECT_EQ(scope.count(), 0);
}

TEST(Trainer, EvaluationPlaysTheAskedEpisodes) {
  MATGAT_NEED_ENV(env);
  TrainConfig c = test::tiny_config(env, 2);
  c.eval_episodes = 3;
  Trainer t(c, "");
  const EvalSummary s = t.evaluate(3);
  EXPECT_EQ(s.episodes, 3);
  EXPECT_GT(s.mean_length, 0);
  EXPECT_GE(s.win_rate, 0);
  EXPECT_LE(s.win_rate, 1);
}

TEST(Trainer, NonFiniteLossStopsTheUpdateNamingIt) {
  MATGAT_NEED_ENV(env);
  Trainer t(test::tiny_config(env, 2), "");
  t.collect_rollout();
  t.compute_targets();
  const auto& tensors = t.policy().tensors();
  // poison a trained tensor
  for (const auto& pt : tensors)
    if (pt.trained) {
      for (size_t i = 0; i < pt.size; ++i) t.policy().params()[pt.offset + i] = NAN;
      break;
    }
  try {
    t.update();
    FAIL() << "update accepted NaN parameters";
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("non-finite"), std::string::npos) << msg;
    EXPECT_NE(msg.find("update 1"), std::string::npos) << msg;
  }
}

TEST(Trainer, RunWritesConfigCsvEventsCheckpointsAndReport) {
  MATGAT_NEED_ENV(env);
  const std::string dir = (std::filesystem::temp_directory_path() / ("matgat_run." + std::to_string(::getpid()))).string();
  std::filesystem::remove_all(dir);
  TrainConfig c = test::tiny_config(env, 2);
  c.eval_episodes = 2;
  c.eval_interval = 2;
  Trainer t(c, dir);
  t.run();
  EXPECT_TRUE(std::filesystem::exists(dir + "/config.json"));
  EXPECT_EQ(read_progress_csv(dir + "/progress.csv", 1000).size(), 4u);
  EXPECT_EQ(list_checkpoints(dir).size(), 2u);
  const std::string html = read_file(dir + "/report.html");
  EXPECT_NE(html.find("<svg"), std::string::npos);
  std::string events;
  for (const auto& e : std::filesystem::directory_iterator(dir))
    if (e.path().filename().string().rfind("events.out.tfevents.", 0) == 0) events = e.path().string();
  ASSERT_FALSE(events.empty());
  const auto ev = read_tb_events(events);
  bool saw_value_loss = false, saw_sps = false;
  for (const auto& e : ev)
    for (const auto& [tag, v] : e.scalars) saw_value_loss |= tag == "losses/value_loss", saw_sps |= tag == "charts/SPS";
  EXPECT_TRUE(saw_value_loss);
  EXPECT_TRUE(saw_sps);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace matgat
