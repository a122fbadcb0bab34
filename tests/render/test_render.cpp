// Cheetah GIF rendering: real MuJoCo frames over OSMesa, encoded with giflib and decoded back.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>

#include "apps/render/cheetah_episode.h"
#include "apps/render/gif.h"
#include "apps/render/video.h"
#include "core/atomic_file.h"
#include "core/error.h"
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_sim.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/config.h"
#include "train/trainer.h"
#endif
#include "tests/support/run_command.h"

namespace matgat::render {
namespace {

using test::run_command;

std::string temp_dir() {
  char tmpl[] = "/tmp/matgat_render_XXXXXX";
  return mkdtemp(tmpl);
}

// Keeps every frame a render sends.
struct Collect final : FrameSink {
  void add(const std::vector<uint8_t>& rgb) override { frames.rgb.push_back(rgb); }
  GifFrames frames;
};

Collect render(const CheetahRenderOptions& o) {
  Collect c;
  c.frames.width = o.width, c.frames.height = o.height;
  render_cheetah(o, c);
  return c;
}

TEST(Gif, RoundTripKeepsSizeFramesAndColours) {
  GifFrames f;
  f.width = 8, f.height = 4;
  for (int k = 0; k < 3; ++k) {
    std::vector<uint8_t> rgb(8 * 4 * 3, 0);
    for (int i = 0; i < 8 * 4; ++i) rgb[3 * i + (k % 3)] = 255;  // red, green, blue frames
    f.rgb.push_back(rgb);
  }
  const std::string dir = temp_dir(), path = dir + "/t.gif";
  const auto bytes = encode_gif(f);
  write_file_atomic(path, std::span<const uint8_t>(bytes));
  const GifInfo info = decode_gif(path);
  EXPECT_EQ(info.width, 8);
  EXPECT_EQ(info.height, 4);
  ASSERT_EQ(info.frames, 3);
  // Each frame is one flat colour, and the three differ.
  std::set<uint8_t> firsts;
  for (const auto& fr : info.indices) {
    EXPECT_EQ(std::set<uint8_t>(fr.begin(), fr.end()).size(), 1u);
    firsts.insert(fr[0]);
  }
  EXPECT_EQ(firsts.size(), 3u);
  struct stat st;
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0644u);  // not giflib's 0600
  std::filesystem::remove_all(dir);
}

TEST(Gif, RejectsEmptyInput) { EXPECT_THROW(encode_gif(GifFrames{}), Error); }

TEST(CheetahRender, FramesAreRealAndMove) {
  CheetahRenderOptions o;
  o.max_steps = 12;
  o.width = 160, o.height = 120;
  o.seed = 3;
  const Collect r = render(o);
  ASSERT_EQ(r.frames.rgb.size(), 12u);
  const std::string dir = temp_dir(), path = dir + "/c.gif";
  const auto bytes = encode_gif(r.frames);
  write_file_atomic(path, std::span<const uint8_t>(bytes));
  const GifInfo info = decode_gif(path);
  EXPECT_EQ(info.width, 160);
  EXPECT_EQ(info.height, 120);
  ASSERT_EQ(info.frames, 12);
  for (const auto& fr : info.indices) EXPECT_GT(std::set<uint8_t>(fr.begin(), fr.end()).size(), 4u) << "blank frame";
  // The cheetah moves under random torques: first and last frames differ in many pixels.
  int changed = 0;
  for (size_t i = 0; i < info.indices[0].size(); ++i) changed += info.indices[0][i] != info.indices[11][i];
  EXPECT_GT(changed, 100);
  std::filesystem::remove_all(dir);
}

TEST(CheetahRender, DisabledJointAndBadPolicy) {
  CheetahRenderOptions o;
  o.max_steps = 3;
  o.width = 64, o.height = 48;
  o.disable_joint = "back_foot";
  EXPECT_EQ(render(o).frames.rgb.size(), 3u);
  o.policy = "dance";
  try {
    render(o);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'policy'"), std::string::npos) << e.what();
  }
}

std::string run(const std::string& cmd) { return run_command(cmd).output; }

bool have_ffmpeg() { return !find_ffmpeg().empty() && ::access("/usr/bin/ffprobe", X_OK) == 0; }

// ffprobe's decoded frame count and size of a video: {frames, width, height}.
std::array<int, 3> probe(const std::string& path) {
  const std::string out = run("ffprobe -v error -count_frames -select_streams v:0 -show_entries "
                              "stream=nb_read_frames,width,height -of json '" + path + "' 2>&1");
  const auto j = nlohmann::json::parse(out);
  const auto& st = j["streams"][0];
  return {std::stoi(st["nb_read_frames"].get<std::string>()), st["width"].get<int>(), st["height"].get<int>()};
}

TEST(CheetahRender, AutoResetOffKeepsTheTerminalState) {
  // The VecEnv hook the render relies on: step 1000 ends the episode and the state stays.
  EnvOptions eo;
  eo.id = "cheetah";
  auto env = make_cheetah_env(eo, nullptr);
  auto* ch = dynamic_cast<cheetah::CheetahEnv*>(env.get());
  ASSERT_TRUE(env->set_auto_reset(false));
  const EnvSpec& sp = env->spec();
  std::vector<float> obs(static_cast<size_t>(sp.n_agents) * sp.obs_dim), act(static_cast<size_t>(sp.n_agents) * sp.action_dim, 0.5f);
  std::vector<uint8_t> active(static_cast<size_t>(sp.n_agents)), term(1), trunc(1);
  float reward = 0;
  EpisodeInfo info;
  StepOut out;
  out.obs = obs.data(), out.active = active.data(), out.reward = &reward, out.terminated = term.data();
  out.truncated = trunc.data(), out.info = &info;
  env->reset(2, out);
  ActionsIn in;
  in.continuous = act.data();
  int t = 0;
  while (!info.finished && t < 2000) env->step(in, out), ++t;
  ASSERT_EQ(t, 1000);
  EXPECT_TRUE(info.timeout);
  EXPECT_NEAR(ch->env_data(0)->time, 1000 * 0.05, 1e-6);  // not reset: the clock ran the whole episode
}

TEST(CheetahRender, Mp4HasEveryFrame) {
  if (!have_ffmpeg()) GTEST_SKIP() << "ffmpeg/ffprobe not installed (apt-get install ffmpeg); MP4 test skipped";
  const std::string dir = temp_dir(), path = dir + "/run.mp4";
  CheetahRenderOptions o;
  o.max_steps = 30;
  o.width = 161, o.height = 120;  // odd width: padded to even for yuv420p
  const CheetahFile f = render_cheetah_file(path, o);
  EXPECT_EQ(f.render.frames, 30);
  ASSERT_TRUE(std::filesystem::exists(path));
  EXPECT_EQ(f.bytes, std::filesystem::file_size(path));
  const auto [frames, w, h] = probe(path);
  EXPECT_EQ(frames, 30);
  EXPECT_EQ(w, 162);
  EXPECT_EQ(h, 120);
  struct stat st;
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0644u);
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir), {}), 1);  // no temp or log file left
  std::filesystem::remove_all(dir);
}

TEST(CheetahRender, Mp4WithoutFfmpegIsAOneLineErrorAndNoFile) {
  const std::string dir = temp_dir(), bin = MATGAT_BIN;
  const std::string out =
      run("env PATH=" + dir + " " + bin + " render --env cheetah --steps 3 --out " + dir + "/a.mp4 2>&1; echo \"exit=$?\"");
  EXPECT_NE(out.find("needs ffmpeg"), std::string::npos) << out;
  EXPECT_NE(out.find("apt-get install ffmpeg"), std::string::npos) << out;
  EXPECT_NE(out.find("exit=2"), std::string::npos) << out;
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 2) << out;
  EXPECT_TRUE(std::filesystem::is_empty(dir));
  std::filesystem::remove_all(dir);
}

TEST(CheetahRender, FfmpegFailureLeavesNoFile) {
  if (!have_ffmpeg()) GTEST_SKIP() << "ffmpeg not installed (apt-get install ffmpeg); MP4 failure test skipped";
  // A fake ffmpeg on PATH that reads a little and fails: the error names it, nothing is left.
  const std::string dir = temp_dir(), fake = dir + "/bin/ffmpeg";
  std::filesystem::create_directory(dir + "/bin");
  write_file_atomic(fake, std::string_view("#!/bin/sh\nhead -c 100 >/dev/null\necho 'Unknown encoder libx264' >&2\nexit 1\n"));
  ::chmod(fake.c_str(), 0755);
  std::filesystem::create_directory(dir + "/out");
  const std::string out = run("env PATH=" + dir + "/bin:/usr/bin:/bin " + std::string(MATGAT_BIN) +
                              " render --env cheetah --steps 5 --width 64 --height 48 --out " + dir + "/out/a.mp4 2>&1; echo \"exit=$?\"");
  EXPECT_NE(out.find("Unknown encoder libx264"), std::string::npos) << out;
  EXPECT_NE(out.find("exit=2"), std::string::npos) << out;
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 2) << out;
  EXPECT_TRUE(std::filesystem::is_empty(dir + "/out"));
  std::filesystem::remove_all(dir);
}

TEST(CheetahRender, KilledMidMp4LeavesNoFile) {
  // A fake ffmpeg that has already written part of a file when matgat is killed (kill -9, no
  // clean-up can run): the output folder stays empty, as nothing is on disk before the end.
  const std::string dir = temp_dir(), fake = dir + "/bin/ffmpeg", started = dir + "/started";
  std::filesystem::create_directory(dir + "/bin");
  std::filesystem::create_directory(dir + "/out");
  // it stops reading, so matgat blocks on the full pipe and cannot finish before the kill
  write_file_atomic(fake, std::string_view("#!/bin/sh\nprintf 'partial mp4 bytes'\necho $$ > " + started + ".tmp\nmv " +
                                           started + ".tmp " + started + "\nexec sleep 600\n"));
  ::chmod(fake.c_str(), 0755);
  std::string pid = run("env PATH=" + dir + "/bin:/usr/bin:/bin " + std::string(MATGAT_BIN) +
                              " render --env cheetah --steps 1000 --width 64 --height 48 --out " + dir +
                              "/out/a.mp4 >/dev/null 2>&1 & echo $!");
  while (!pid.empty() && (pid.back() == '\n' || pid.back() == ' ')) pid.pop_back();
  for (int i = 0; i < 6000 && !std::filesystem::exists(started); ++i) ::usleep(10000);  // wait for the event
  ASSERT_TRUE(std::filesystem::exists(started)) << "the fake ffmpeg never started";
  run("kill -9 " + pid + "; while kill -0 " + pid + " 2>/dev/null; do sleep 0.05; done");
  EXPECT_TRUE(std::filesystem::is_empty(dir + "/out"));
  std::string fake_pid = read_file(started);
  while (!fake_pid.empty() && fake_pid.back() == '\n') fake_pid.pop_back();
  run("kill " + fake_pid);  // the fake ffmpeg, by its pid
  std::filesystem::remove_all(dir);
}

#ifdef MATGAT_HAVE_TRAINER
TEST(EvalRender, CheetahGifAndMp4OfTheEvaluatedEpisode) {
  const std::string dir = temp_dir(), runp = dir + "/run", bin = MATGAT_BIN;
  {
    TrainConfig c = default_config("cheetah");
    c.envs = 2, c.rollout = 8, c.steps = 16, c.ppo_epoch = 1, c.num_mini_batch = 1, c.threads = 1;
    c.n_embd = 16, c.eval_episodes = 0, c.checkpoint_interval = 1, c.progress = false, c.seed = 5;
    Trainer t(c, runp);
    t.run();
  }
  const std::string common = " eval --checkpoint " + runp + " --episodes 2 --threads 1 --render --render-steps 25 --width 64 --height 48";
  const std::string out = run(bin + common + " --json 2>&1");
  nlohmann::json j;
  ASSERT_NO_THROW(j = nlohmann::json::parse(out)) << out;
  const std::string gif = runp + "/eval_cheetah.gif";
  EXPECT_EQ(j["render"]["file"], gif);
  EXPECT_EQ(j["render"]["frames"], 25);
  const GifInfo info = decode_gif(gif);
  EXPECT_EQ(info.frames, 25);
  EXPECT_EQ(info.width, 64);
  const std::string report = read_file(runp + "/report.html");
  EXPECT_NE(report.find("<img src=\"eval_cheetah.gif\""), std::string::npos);
  // A whole evaluated episode drawn: its return is the one the evaluation scored.
  const auto full = nlohmann::json::parse(run(bin + " eval --checkpoint " + runp +
                                              " --episodes 1 --threads 1 --render --width 32 --height 24 --json"));
  EXPECT_EQ(full["render"]["frames"], 1000);
  EXPECT_NEAR(full["render"]["return"].get<double>(), full["mean_return"].get<double>(), 1e-2) << full.dump();
  if (have_ffmpeg()) {
    run(bin + common + " --out " + runp + "/eval.mp4 >/dev/null 2>&1");
    EXPECT_EQ(probe(runp + "/eval.mp4")[0], 25);
    EXPECT_NE(read_file(runp + "/report.html").find("<video src=\"eval.mp4\""), std::string::npos);
  }
  std::filesystem::remove_all(dir);
}
#endif

}  // namespace
}  // namespace matgat::render
