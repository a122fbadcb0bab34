// Cheetah GIF rendering: real MuJoCo frames over OSMesa, encoded with giflib and decoded back.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <set>

#include "apps/render/cheetah_episode.h"
#include "apps/render/gif.h"
#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat::render {
namespace {

std::string temp_dir() {
  char tmpl[] = "/tmp/matgat_render_XXXXXX";
  return mkdtemp(tmpl);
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
  const CheetahRenderResult r = render_cheetah(o);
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
  EXPECT_EQ(render_cheetah(o).frames.rgb.size(), 3u);
  o.policy = "dance";
  try {
    render_cheetah(o);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'policy'"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace matgat::render
