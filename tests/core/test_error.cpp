#include <gtest/gtest.h>

#include "core/error.h"

namespace matgat {
namespace {

TEST(Error, EditDistance) {
  EXPECT_EQ(edit_distance("kitten", "sitting"), 3);
  EXPECT_EQ(edit_distance("3m", "3M"), 0);
  EXPECT_EQ(edit_distance("", "abc"), 3);
}

TEST(Error, ClosestName) {
  const std::vector<std::string> maps = {"3m", "8m", "MMM", "MMM2", "27m_vs_30m"};
  EXPECT_EQ(closest_name("mmm3", maps), "MMM");
  EXPECT_EQ(closest_name("27m_vs_31m", maps), "27m_vs_30m");
}

TEST(Error, UnknownNameMessageNamesItAndTheClosest) {
  try {
    throw_unknown_name("map", "8n", {"3m", "8m"});
    FAIL();
  } catch (const Error& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("unknown map '8n'"), std::string::npos) << m;
    EXPECT_NE(m.find("did you mean '8m'"), std::string::npos) << m;
    EXPECT_EQ(m.find('\n'), std::string::npos);
  }
}

TEST(Error, ConfigErrorNamesKeyValueExpectation) {
  try {
    throw_config_error("envs", "-3", "an integer in [1, 65536]");
    FAIL();
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "config key 'envs': got -3, expected an integer in [1, 65536]");
  }
}

TEST(CheckDeathTest, NamesFileLineAndCondition) {
  EXPECT_DEATH(MATGAT_CHECK(1 + 1 == 3, "math is ", "broken"), "test_error.cpp:[0-9]+: check failed: 1 \\+ 1 == 3: math is broken");
}

}  // namespace
}  // namespace matgat
