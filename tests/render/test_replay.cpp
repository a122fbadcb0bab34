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
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/config.h"
#include "train/trainer.h"
#endif
#include "tests/support/run_command.h"

namespace matgat::render {
namespace {

using test::run_command;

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

std::string run(const std::string& cmd) { return run_command(cmd).output; }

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
  o.episodes = 20;
  o.seed = 7;
  const Replay r = record_smac_replay(o);
  const auto d = data_of(r.html);
  EXPECT_EQ(d["map"], "3m");
  ASSERT_EQ(d["units"].size(), 6u);
  EXPECT_EQ(d["levels"].size(), 1024u);
  ASSERT_EQ(static_cast<int>(d["frames"].size()), r.frames);
  ASSERT_EQ(d["outcomes"].size(), 20u);
  // Frames of an episode are its steps 0 .. length, the last one its terminal state (marked
  // "end"), where the dead are those the outcome counts.
  for (const auto& oc : d["outcomes"]) {
    int n = 0, ends = 0;
    nlohmann::json last;
    for (const auto& f : d["frames"])
      if (f["ep"] == oc["ep"]) {
        EXPECT_EQ(f["t"].get<int>(), n) << oc.dump();
        ++n;
        ends += f.contains("end");
        last = f;
      }
    EXPECT_EQ(n, oc["t"].get<int>() + 1) << oc.dump();
    EXPECT_EQ(ends, 1);
    ASSERT_TRUE(last.contains("end"));
    int dead_allies = 0, dead_enemies = 0;
    for (size_t u = 0; u < last["hp"].size(); ++u)
      if (last["hp"][u].get<int>() <= 0) (d["units"][u]["side"].get<int>() == 0 ? dead_allies : dead_enemies)++;
    EXPECT_EQ(dead_allies, oc["dead_allies"].get<int>()) << oc.dump();
    EXPECT_EQ(dead_enemies, oc["dead_enemies"].get<int>()) << oc.dump();
  }
  // At the first frame every unit is alive with full health; some volley is fired later.
  const auto& f0 = d["frames"][0];
  for (int u = 0; u < 6; ++u) EXPECT_EQ(f0["hp"][u].get<int>(), 45);
  int volleys = 0;
  for (const auto& f : d["frames"]) volleys += static_cast<int>(f["fire"].size());
  EXPECT_GT(volleys, 0);
  // Marines die only to volleys: each death shows the volley aimed at the dying unit, the
  // killing one of the terminal frame included (its shooter has dropped the dead target).
  int deaths = 0;
  for (size_t k = 1; k < d["frames"].size(); ++k) {
    const auto &f = d["frames"][k], &p = d["frames"][k - 1];
    if (f["ep"] != p["ep"]) continue;
    for (int u = 0; u < 6; ++u) {
      if (!(p["hp"][u].get<int>() > 0 && f["hp"][u].get<int>() <= 0)) continue;
      ++deaths;
      bool shot = false;
      for (const auto& v : f["fire"]) shot |= v[1].get<int>() == u;
      EXPECT_TRUE(shot) << "frame " << k << ": unit " << u << " died without a volley at it";
    }
  }
  EXPECT_GT(deaths, 0);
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

// The page's <pre id="status"> after stepping to `frame` (null when the dump has none).
nlohmann::json page_status(const std::string& dir, const std::string& page, int frame) {
  const std::string dom = run(chromium_cmd(dir, "--dump-dom 'file://" + page + "#frame=" + std::to_string(frame) + "'"));
  const std::string open = "<pre id=\"status\">";
  const size_t b = dom.find(open);
  if (b == std::string::npos) return nullptr;
  return nlohmann::json::parse(dom.substr(b + open.size(), dom.find("</pre>", b) - b - open.size()));
}

TEST(Replay, AutoResetOffKeepsTheTerminalState) {
  // The VecEnv hook the replay relies on: a finished env waits in its terminal state.
  EnvOptions eo;
  eo.id = "smac:3m";
  auto env = make_vecenv(eo, nullptr);
  ASSERT_TRUE(env->set_auto_reset(false));
  std::vector<float> obs(static_cast<size_t>(env->spec().n_agents) * env->spec().obs_dim);
  std::vector<uint8_t> avail(static_cast<size_t>(env->spec().n_agents) * env->spec().action_dim), active(3), term(1), trunc(1);
  std::vector<int32_t> act(3);
  float reward = 0;
  EpisodeInfo info;
  StepOut out;
  out.obs = obs.data(), out.avail = avail.data(), out.active = active.data(), out.reward = &reward;
  out.terminated = term.data(), out.truncated = trunc.data(), out.info = &info;
  env->reset(3, out);
  const combat::CombatSim* sim = combat_sim_of(env.get());
  for (int t = 0; t < 200 && !info.finished; ++t) {
    for (int i = 0; i < 3; ++i) act[static_cast<size_t>(i)] = avail[static_cast<size_t>(i) * env->spec().action_dim + 1] ? 1 : 0;
    ActionsIn in;
    in.discrete = act.data();
    env->step(in, out);
  }
  ASSERT_TRUE(info.finished);  // standing still, 3 marines lose to 3 attacking ones
  int dead = 0;
  for (int u = 0; u < 6; ++u) dead += sim->unit_alive()[u] == 0;
  EXPECT_EQ(dead, info.dead_allies + info.dead_enemies);
  EXPECT_GT(dead, 0);  // an auto-reset would have revived everyone
}

TEST(ReplayPage, ShowsTheTerminalFrameAndTheDeadInChromium) {
  if (chromium().empty()) GTEST_SKIP() << "chromium not installed (apt-get install chromium); page test skipped";
  ReplayOptions o;
  o.map = "3m";
  o.seed = 4;
  o.episodes = 2;
  const Replay r = record_smac_replay(o);
  const auto d = data_of(r.html);
  int k = 0;
  while (!d["frames"][static_cast<size_t>(k)].contains("end")) ++k;  // episode 0's terminal frame
  ASSERT_GT(k, 0);
  const std::string dir = temp_dir(), page = dir + "/replay.html";
  write_file_atomic(page, std::string_view(r.html));
  const auto& f = d["frames"][static_cast<size_t>(k)];
  const auto& p = d["frames"][static_cast<size_t>(k - 1)];
  int alive = 0, dead = 0, killed = 0;
  for (size_t u = 0; u < f["hp"].size(); ++u) {
    const bool a = f["hp"][u].get<int>() > 0;
    alive += a, dead += !a, killed += !a && p["hp"][u].get<int>() > 0;
  }
  const auto st = page_status(dir, page, k);
  ASSERT_FALSE(st.is_null());
  EXPECT_EQ(st["errors"], 0);
  EXPECT_EQ(st["frame"], k);
  EXPECT_EQ(st["terminal"], true);
  EXPECT_EQ(st["units_drawn"], alive);
  EXPECT_EQ(st["dead_drawn"], dead);
  EXPECT_EQ(st["killed_drawn"], killed);
  EXPECT_GT(killed, 0);  // the final volley killed someone
  EXPECT_EQ(st["outcome"].get<std::string>().rfind(d["outcomes"][0]["outcome"].get<std::string>(), 0), 0u) << st.dump();
  // one frame on is the next episode's start: nobody dead, not terminal
  const auto next = page_status(dir, page, k + 1);
  EXPECT_EQ(next["terminal"], false);
  EXPECT_EQ(next["dead_drawn"], 0);
  EXPECT_EQ(next["units_drawn"], 6);
  std::filesystem::remove_all(dir);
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

std::string slurp(const std::string& path) {
  try {
    return read_file(path);
  } catch (const Error&) {
    return "";
  }
}

size_t count_of(const std::string& s, const std::string& what) {
  size_t n = 0;
  for (size_t at = s.find(what); at != std::string::npos; at = s.find(what, at + 1)) ++n;
  return n;
}

TEST(EvalRender, WritesTheEvaluatedEpisodesAndLinksThemFromTheReport) {
  const std::string dir = temp_dir(), runp = dir + "/run", bin = MATGAT_BIN;
  train_tiny_3m(runp);
  ASSERT_TRUE(std::filesystem::exists(runp + "/report.html"));
  const std::string out = run(bin + " eval --checkpoint " + runp + " --episodes 5 --threads 1 --render --json 2>&1");
  nlohmann::json j;
  ASSERT_NO_THROW(j = nlohmann::json::parse(out)) << out;
  const std::string page = runp + "/eval_replay.html";
  EXPECT_EQ(j["render"]["file"], page);
  EXPECT_EQ(j["render"]["episodes"], 5);
  EXPECT_EQ(j["render"]["report"], runp + "/report.html");
  const std::string html = slurp(page);
  ASSERT_FALSE(html.empty());
  EXPECT_EQ(j["render"]["bytes"].get<size_t>(), html.size());
  // The replay holds the very episodes the evaluation scored: same wins, same mean return.
  const auto d = data_of(html);
  ASSERT_EQ(d["outcomes"].size(), 5u);
  double wins = 0, ret = 0;
  for (const auto& oc : d["outcomes"]) wins += oc["outcome"] == "won", ret += oc["return"].get<double>();
  EXPECT_DOUBLE_EQ(wins / 5, j["win_rate"].get<double>());
  EXPECT_NEAR(ret / 5, j["mean_return"].get<double>(), 1e-4);
  EXPECT_NE(d["policy"].get<std::string>().find("(greedy)"), std::string::npos);
  // report.html links it, once, also after a second evaluation.
  run(bin + " eval --checkpoint " + runp + " --episodes 2 --threads 1 --render >/dev/null 2>&1");
  const std::string report = slurp(runp + "/report.html");
  EXPECT_EQ(count_of(report, "id=\"eval-replay\""), 1u) << report.substr(0, 2000);
  EXPECT_NE(report.find("href=\"eval_replay.html\""), std::string::npos);
  EXPECT_NE(report.find("2 of the evaluated episodes"), std::string::npos);
  EXPECT_EQ(data_of(slurp(page))["outcomes"].size(), 2u);
  if (!chromium().empty()) {
    // The link is in the page Chromium shows, and the replay it points at plays without errors.
    const std::string dom = run(chromium_cmd(dir, "--dump-dom 'file://" + runp + "/report.html'"));
    EXPECT_NE(dom.find("id=\"eval-replay\" href=\"eval_replay.html\""), std::string::npos) << dom.substr(0, 3000);
    const auto st = page_status(dir, page, 3);
    ASSERT_FALSE(st.is_null());
    EXPECT_EQ(st["errors"], 0);
    EXPECT_EQ(st["frame"], 3);
  }
  std::filesystem::remove_all(dir);
}

TEST(EvalRender, BadOutputIsAOneLineErrorBeforeTheEvaluation) {
  const std::string dir = temp_dir(), runp = dir + "/run", bin = MATGAT_BIN;
  train_tiny_3m(runp);
  const auto before = std::distance(std::filesystem::directory_iterator(runp), {});
  const std::string outs[][2] = {{dir + "/x.gif", "expected an .html file"},
                                 {dir + "/missing/x.html", "missing/x.html"},
                                 {dir + "/x.mp4", "expected an .html file"}};
  for (const auto& [o, expect] : outs) {
    const std::string out = run(bin + " eval --checkpoint " + runp + " --episodes 2 --render --out " + o + " 2>&1; echo \"exit=$?\"");
    EXPECT_NE(out.find(expect), std::string::npos) << o << "\n" << out;
    EXPECT_NE(out.find("exit=2"), std::string::npos) << out;
    EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 2) << "expected one error line:\n" << out;
  }
  EXPECT_FALSE(std::filesystem::exists(dir + "/x.gif"));
  EXPECT_FALSE(std::filesystem::exists(dir + "/x.mp4"));
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(runp), {}), before);  // nothing new in the run dir
  std::filesystem::remove_all(dir);
}
#endif

}  // namespace
}  // namespace matgat::render
