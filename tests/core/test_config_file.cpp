#include <gtest/gtest.h>

#include "apps/config_file.h"
#include "core/error.h"

namespace matgat {
namespace {

const std::vector<FlagInfo> kFlags = {{"envs", false}, {"seed", false}, {"env", false}, {"json", true}, {"threads", false}};

std::string error_of(const std::string& text) {
  try {
    config_to_args(text, "cfg.json", kFlags);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

TEST(ConfigFile, TurnsKeysIntoFlags) {
  const auto args = config_to_args(R"({"envs": 16, "env": "smac:8m", "json": false, "threads": [1, 2]})", "cfg.json", kFlags);
  // Keys come out in sorted order (they are distinct, so the order does not change the result).
  const std::vector<std::string> want = {"--env", "smac:8m", "--envs", "16", "--no-json", "--threads", "1,2"};
  EXPECT_EQ(args, want);
}

TEST(ConfigFile, UnknownKeySuggestsClosest) {
  const auto m = error_of(R"({"evns": 3})");
  EXPECT_NE(m.find("cfg.json: unknown key 'evns'; did you mean 'envs'?"), std::string::npos) << m;
}

TEST(ConfigFile, RejectsMalformedInputWithOneLine) {
  for (const char* bad : {"{", "[1,2]", "{\"envs\": {\"a\": 1}}", "{\"json\": 1}", "{\"envs\": null}", "",
                          "{\"envs\": []}", "[[[[[[[[[[1]]]]]]]]]]"}) {
    const auto m = error_of(bad);
    EXPECT_FALSE(m.empty()) << bad;
    EXPECT_EQ(m.rfind("cfg.json", 0), 0u) << m;
    EXPECT_EQ(m.find('\n'), std::string::npos) << m;
  }
}

TEST(ConfigFile, RejectsOversizedInput) {
  const std::string big(2 << 20, ' ');
  EXPECT_NE(error_of(big).find("bytes"), std::string::npos);
}

}  // namespace
}  // namespace matgat
