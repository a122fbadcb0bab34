// Files a run writes: checkpoints (round trip, rejection, fallback), TensorBoard events (read
// back), progress.csv, the report and the config.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "core/atomic_file.h"
#include "core/error.h"
#include "train/checkpoint.h"
#include "train/config.h"
#include "train/metrics.h"
#include "train/tb_writer.h"

namespace matgat {
namespace {

std::string temp_dir(const std::string& name) {
  const auto d = std::filesystem::temp_directory_path() / (name + "." + std::to_string(::getpid()));
  std::filesystem::remove_all(d);
  std::filesystem::create_directories(d / "checkpoints");
  return d.string();
}

CheckpointData sample_checkpoint() {
  CheckpointData d;
  d.config_json = config_to_json(default_config("smac:3m"));
  d.update = 12, d.env_steps = 9600, d.episodes = 77, d.env_resets = 2, d.seed = 42, d.wall_seconds = 3.5;
  d.adam_step = 180, d.vn_mean = 0.25, d.vn_mean_sq = 1.5, d.vn_debias = 0.002;
  for (int i = 0; i < 1000; ++i) {
    d.params.push_back(std::sin(i * 0.1f));
    d.adam_m.push_back(i * 1e-4f);
    d.adam_v.push_back(i * 1e-6f);
  }
  return d;
}

TEST(Checkpoint, RoundTripIsByteIdentical) {
  const std::string dir = temp_dir("matgat_ckpt_rt");
  const CheckpointData d = sample_checkpoint();
  const std::string path = checkpoint_path(dir, d.update);
  save_checkpoint(path, d);
  const CheckpointData e = load_checkpoint(path);
  EXPECT_EQ(e.params, d.params);
  EXPECT_EQ(e.adam_v, d.adam_v);
  EXPECT_EQ(e.update, 12);
  EXPECT_EQ(e.seed, 42u);
  EXPECT_EQ(e.vn_debias, 0.002);
  EXPECT_EQ(e.config_json, d.config_json);
  const std::string path2 = dir + "/again.bin";
  save_checkpoint(path2, e);
  EXPECT_EQ(read_file(path), read_file(path2));
  std::filesystem::remove_all(dir);
}

void expect_rejected(const std::string& bytes, const std::string& reason) {
  try {
    decode_checkpoint(bytes, "x/ckpt.bin");
    FAIL() << "accepted a bad checkpoint, expected: " << reason;
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("x/ckpt.bin"), std::string::npos) << msg;
    EXPECT_NE(msg.find(reason), std::string::npos) << msg;
  }
}

TEST(Checkpoint, CorruptAndTruncatedAreRejectedWithFileAndReason) {
  const auto b = encode_checkpoint(sample_checkpoint());
  const std::string good(b.begin(), b.end());
  expect_rejected(good.substr(0, 10), "truncated");
  expect_rejected(good.substr(0, good.size() - 100), "CRC mismatch");
  std::string flipped = good;
  flipped[good.size() / 2] ^= 0x10;
  expect_rejected(flipped, "CRC mismatch");
  std::string magic = good;
  magic[0] = 'X';
  expect_rejected(magic, "bad magic");
  EXPECT_NO_THROW(decode_checkpoint(good, "ok"));
}

TEST(Checkpoint, FallsBackToThePreviousOneAndPrunes) {
  const std::string dir = temp_dir("matgat_ckpt_fb");
  CheckpointData d = sample_checkpoint();
  for (int u : {10, 20, 30}) {
    d.update = u;
    save_checkpoint(checkpoint_path(dir, u), d);
  }
  // newest is corrupted by a partial overwrite
  {
    std::fstream f(checkpoint_path(dir, 30), std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(40);
    f.write("garbage!", 8);
  }
  static std::vector<std::string> warnings;
  warnings.clear();
  std::string chosen;
  const CheckpointData e = load_latest_checkpoint(dir, &chosen, [](const std::string& w) { warnings.push_back(w); });
  EXPECT_EQ(e.update, 20);
  EXPECT_EQ(chosen, checkpoint_path(dir, 20));
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_NE(warnings[0].find("ckpt_00000030.bin"), std::string::npos);
  EXPECT_NE(warnings[0].find("CRC mismatch"), std::string::npos);
  prune_checkpoints(dir, 2);
  EXPECT_EQ(list_checkpoints(dir).size(), 2u);
  EXPECT_FALSE(std::filesystem::exists(checkpoint_path(dir, 10)));
  std::filesystem::remove_all(dir);
  EXPECT_THROW(load_latest_checkpoint(dir, nullptr, nullptr), Error);
}

TEST(TensorBoard, EventsReadBackWithValidCrcs) {
  const std::string dir = temp_dir("matgat_tb");
  std::string path;
  {
    TbWriter w;
    w.open(dir);
    path = w.path();
    w.add_scalar("charts/episodic_return", 3200, 12.5f, 1.7e9);
    w.add_scalar("losses/value_loss", 3200, 0.25f, 1.7e9 + 1);
    w.add_scalar("charts/win_rate", 300000000000LL, -1.0f, 1.7e9 + 2);  // a multi-byte varint step
  }
  const auto ev = read_tb_events(path);
  ASSERT_EQ(ev.size(), 4u);
  EXPECT_EQ(ev[0].file_version, "brain.Event:2");
  ASSERT_EQ(ev[1].scalars.size(), 1u);
  EXPECT_EQ(ev[1].scalars[0].first, "charts/episodic_return");
  EXPECT_EQ(ev[1].scalars[0].second, 12.5f);
  EXPECT_EQ(ev[1].step, 3200);
  EXPECT_EQ(ev[1].wall_time, 1.7e9);
  EXPECT_EQ(ev[2].scalars[0].first, "losses/value_loss");
  EXPECT_EQ(ev[3].step, 300000000000LL);
  EXPECT_EQ(ev[3].scalars[0].second, -1.0f);
  // the framing: a flipped payload byte fails its CRC
  std::string bytes = read_file(path);
  bytes[bytes.size() - 10] ^= 1;
  write_file_atomic(path, bytes);
  EXPECT_THROW(read_tb_events(path), Error);
  std::filesystem::remove_all(dir);
}

TEST(TensorBoard, MaskedCrcOfKnownInput) {
  // crc32c("123456789") = 0xE3069283 (the standard check value); masked per TFRecord
  const uint32_t c = 0xE3069283u;
  EXPECT_EQ(masked_crc32c("123456789", 9), ((c >> 15) | (c << 17)) + 0xa282ead8u);
}

TEST(Progress, CsvRoundTripAndResumeTruncation) {
  const std::string dir = temp_dir("matgat_csv");
  const std::string path = dir + "/progress.csv";
  {
    ProgressCsv csv;
    csv.open(path);
    for (int u = 1; u <= 4; ++u) {
      MetricsRow r;
      r.update = u, r.env_steps = u * 800, r.win_rate = 0.25 * u, r.eval_win_rate = u == 2 ? 0.5 : NAN;
      csv.append(r);
    }
  }
  const auto rows = read_progress_csv(path, 3);
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[2].env_steps, 2400);
  EXPECT_NEAR(rows[1].win_rate, 0.5, 1e-9);
  EXPECT_NEAR(rows[1].eval_win_rate, 0.5, 1e-9);
  EXPECT_TRUE(std::isnan(rows[0].eval_win_rate));
  write_progress_csv(path, rows);
  EXPECT_EQ(read_progress_csv(path, 100).size(), 3u);
  const std::string html = render_report("run", config_to_json(default_config("smac:3m")), rows, nullptr, 10.0);
  EXPECT_NE(html.find("<svg"), std::string::npos);
  EXPECT_NE(html.find("polyline"), std::string::npos);
  EXPECT_NE(html.find("ppo-epoch"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);
  std::filesystem::remove_all(dir);
}

TEST(EvalSummary, WilsonIntervalAndReturnCi) {
  const auto s = summarize_episodes({1, 2, 3, 4}, {1, 1, 1, 0}, {10, 10, 20, 20});
  EXPECT_NEAR(s.win_rate, 0.75, 1e-12);
  EXPECT_LT(s.win_lo, 0.75);
  EXPECT_GT(s.win_hi, 0.75);
  EXPECT_NEAR(s.win_lo, 0.30064, 1e-4);  // Wilson 95% for 3 of 4
  EXPECT_NEAR(s.mean_return, 2.5, 1e-12);
  EXPECT_NEAR(s.return_ci95, 1.959963984540054 * std::sqrt(5.0 / 3.0) / 2.0, 1e-9);
}

TEST(Config, DefaultsTableAndValidation) {
  const TrainConfig smac = default_config("smac:8m");
  EXPECT_EQ(smac.envs, 32);
  EXPECT_EQ(smac.ppo_epoch, 15);
  EXPECT_FLOAT_EQ(smac.clip, 0.05f);
  EXPECT_FALSE(smac.value_active_masks);
  EXPECT_TRUE(smac.policy_active_masks);
  const TrainConfig ch = default_config("cheetah");
  EXPECT_EQ(ch.num_mini_batch, 40);
  EXPECT_FLOAT_EQ(ch.lr, 5e-5f);
  EXPECT_FLOAT_EQ(ch.max_grad_norm, 0.5f);
  EXPECT_FALSE(ch.policy_active_masks);
  EXPECT_THROW(default_config("cheeta"), Error);
  TrainConfig bad = smac;
  bad.envs = 0;
  try {
    validate(bad);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("envs"), std::string::npos);
  }
  // JSON round trip
  TrainConfig c = ch;
  c.disable_joint = {"bthigh"};
  c.seed = 9;
  const TrainConfig back = config_from_json(config_to_json(c), "mem");
  EXPECT_EQ(config_to_json(back), config_to_json(c));
  EXPECT_THROW(config_from_json("{\"env\": \"smac:3m\", \"envs\": \"x\"}", "f.json"), Error);
}

}  // namespace
}  // namespace matgat
