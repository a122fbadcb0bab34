// SMAC battle replays: the recorded data, the page in headless Chromium (stepped through its own
// controls, no script errors, the drawn units match the episode's data), and bad input.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "apps/render/replay.h"
#include "core/atomic_file.h"
#include "core/error.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/config.h"
#include "train/trainer.h"
#endif

namespace matgat::render {
namespace {

std::string temp_dir() {
  char tmpl[] = "/tmp/matgat_replay_XXXXXX";
  return mkdtemp(tmpl);
}

// The replay data embedded in the page.
nlohmann::json data_of(const std::string& html) {
  const std::string open = "id=\"replay-data\">";
  const size_t b = html.find(open) + open.size();
  const size_t e = html.find("</script>", b);
  return nlohmann::json::parse(html.substr(b, e - b));
}

std::string run(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  ::pclose(p);
  return out;
}

std::string chromium() {
  for (const char* c : {"/usr/bin/chromium", "/usr/bin/chromium-browser"})
    if (::access(c, X_OK) == 0) return c;
  return "";
}

std::string chromium_cmd(const std::string& dir, const std::string& what) {
  return chromium() + " --headless --no-sandbox --disable-gpu --no-first-run --disable-background-networking" +
         " --disable-component-update --disable-sync --disable-quic --user-data-dir=" + dir + "/profile" +
         " --window-size=960,700 --virtual-time-budget=3000 " + what + " 2>/dev/null";
}

TEST(Replay, RecordsEveryStepOfEveryEpisode) {
  ReplayOptions o;
  o.map = "3m";
  o.episodes = 2;
  o.seed = 7;
  const Replay r = record_smac_replay(o);
  const auto d = data_of(r.html);
  EXPECT_EQ(d["map"], "3m");
  ASSERT_EQ(d["units"].size(), 6u);
  EXPECT_EQ(d["levels"].size(), 1024u);
  ASSERT_EQ(static_cast<int>(d["frames"].size()), r.frames);
  ASSERT_EQ(d["outcomes"].size(), 2u);
  // Frames of an episode are consecutive steps from 0 up to (its length - 1).
  for (const auto& oc : d["outcomes"]) {
    int n = 0;
    for (const auto& f : d["frames"]) n += f["ep"] == oc["ep"];
    EXPECT_EQ(n, oc["t"].get<int>()) << oc.dump();
  }
  // At the first frame every unit is alive with full health; some volley is fired later.
  const auto& f0 = d["frames"][0];
  for (int u = 0; u < 6; ++u) EXPECT_EQ(f0["hp"][u].get<int>(), 45);
  int volleys = 0;
  for (const auto& f : d["frames"]) volleys += static_cast<int>(f["fire"].size());
  EXPECT_GT(volleys, 0);
  EXPECT_EQ(r.html.find("http://"), std::string::npos);  // self-contained: nothing fetched
  EXPECT_EQ(r.html.find("https://"), std::string::npos);
}

TEST(Replay, MedivacHealsShowAsBeams) {
  ReplayOptions o;
  o.map = "MMM";
  o.episodes = 3;
  const auto d = data_of(record_smac_replay(o).html);
  int heals = 0;
  for (const auto& f : d["frames"]) heals += static_cast<int>(f["heal"].size());
  EXPECT_GT(heals, 0) << "no heal beam in 3 random MMM episodes";
}

TEST(Replay, UnknownMapAndPolicyAreOneLineErrors) {
  ReplayOptions o;
  o.map = "3mm";
  try {
    record_smac_replay(o);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("did you mean '3m'"), std::string::npos) << e.what();
  }
  o.map = "3m";
  o.policy = "charge";
  EXPECT_THROW(record_smac_replay(o), Error);
}

TEST(ReplayPage, DrawsTheFrameItWasSteppedToInChromium) {
  if (chromium().empty()) GTEST_SKIP() << "chromium not installed (apt-get install chromium); page test skipped";
  ReplayOptions o;
  o.map = "MMM2";
  o.seed = 4;
  const Replay r = record_smac_replay(o);
  const auto d = data_of(r.html);
  const std::string dir = temp_dir(), page = dir + "/replay.html";
  write_file_atomic(page, std::string_view(r.html));
  const int k = std::min(10, r.frames - 1);
  const std::string dom = run(chromium_cmd(dir, "--dump-dom 'file://" + page + "#frame=" + std::to_string(k) + "&graph=1'"));
  const std::string open = "<pre id=\"status\">";
  const size_t b = dom.find(open);
  ASSERT_NE(b, std::string::npos) << dom.substr(0, 500);
  const auto status = nlohmann::json::parse(dom.substr(b + open.size(), dom.find("</pre>", b) - b - open.size()));
  EXPECT_EQ(status["errors"], 0);
  EXPECT_EQ(status["frame"], k);
  int alive = 0, allies = 0;
  const auto& f = d["frames"][static_cast<size_t>(k)];
  for (size_t u = 0; u < f["hp"].size(); ++u)
    if (f["hp"][u].get<int>() > 0) ++alive, allies += d["units"][u]["side"].get<int>() == 0;
  EXPECT_EQ(status["units_drawn"], alive);
  EXPECT_EQ(status["allies_drawn"], allies);
  // A screenshot of the same state is a real, non-trivial PNG.
  const std::string png = dir + "/shot.png";
  run(chromium_cmd(dir, "--screenshot=" + png + " 'file://" + page + "#frame=" + std::to_string(k) + "'"));
  ASSERT_TRUE(std::filesystem::exists(png));
  EXPECT_GT(std::filesystem::file_size(png), 10000u);
  std::filesystem::remove_all(dir);
}

TEST(RenderCommand, BadInputLeavesNoFile) {
  const std::string dir = temp_dir();
  const std::string bin = MATGAT_BIN;
  struct Case {
    std::string args, expect;
  };
  const Case cases[] = {
      {"--env smac:3mm --out " + dir + "/a.html", "did you mean '3m'"},
      {"--env smac:3m --out " + dir + "/a.gif", "expected an .html file"},
      {"--env smac:3m --policy charge --out " + dir + "/a.html", "'policy'"},
      {"--env smac:3m --checkpoint " + dir + "/missing.ckpt --out " + dir + "/a.html", "missing.ckpt"},
      {"--env smac:3m --out " + dir + "/no/such/dir/a.html", "no/such/dir/a.html"},
  };
  std::vector<Case> all(std::begin(cases), std::end(cases));
#ifdef MATGAT_HAVE_CHEETAH_RENDER
  all.push_back({"--env cheetah --disable-joint back_knee --out " + dir + "/a.gif", "back_knee"});
#endif
  for (const Case& c : all) {
    const std::string out = run(bin + " render " + c.args + " 2>&1; echo \"exit=$?\"");
    EXPECT_NE(out.find(c.expect), std::string::npos) << c.args << "\n" << out;
    EXPECT_NE(out.find("exit=2"), std::string::npos) << c.args << "\n" << out;
    EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 2) << "expected one error line:\n" << out;
  }
  // Nothing was written, not even a temp file.
  EXPECT_TRUE(std::filesystem::is_empty(dir)) << dir;
  std::filesystem::remove_all(dir);
}

#ifdef MATGAT_HAVE_TRAINER
// A few real PPO updates on 3m, checkpointed into `dir`.
void train_tiny_3m(const std::string& dir) {
  TrainConfig c = default_config("smac:3m");
  c.envs = 2, c.rollout = 8, c.steps = 32, c.ppo_epoch = 2, c.num_mini_batch = 1, c.threads = 1;
  c.n_embd = 16, c.eval_episodes = 0, c.checkpoint_interval = 1, c.progress = false, c.seed = 5;
  Trainer t(c, dir);
  t.run();
}

TEST(Replay, PlaysACheckpointGreedilyAndRejectsBadOnes) {
  const std::string dir = temp_dir();
  train_tiny_3m(dir + "/run");
  ReplayOptions o;
  o.map = "3m";
  o.checkpoint = dir + "/run";
  const Replay a = record_smac_replay(o), b = record_smac_replay(o);
  EXPECT_GT(a.frames, 1);
  EXPECT_EQ(a.html, b.html);  // greedy play is deterministic
  EXPECT_NE(data_of(a.html)["policy"].get<std::string>().find("checkpoint"), std::string::npos);
  // Another map than the one trained on.
  o.map = "8m";
  try {
    record_smac_replay(o);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("trained on smac:3m, not smac:8m"), std::string::npos) << e.what();
  }
  // A corrupt checkpoint file is named in the error.
  const std::string bad = dir + "/bad.bin";
  write_file_atomic(bad, std::string_view("MATGATCK this is not a checkpoint"));
  o.map = "3m";
  o.checkpoint = bad;
  try {
    record_smac_replay(o);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("bad.bin"), std::string::npos) << e.what();
  }
  std::filesystem::remove_all(dir);
}
#endif

}  // namespace
}  // namespace matgat::render
