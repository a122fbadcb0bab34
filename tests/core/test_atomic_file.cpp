#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>

#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat {
namespace {

std::string temp_dir() {
  char tmpl[] = "/tmp/matgat_test_XXXXXX";
  return mkdtemp(tmpl);
}

TEST(AtomicFile, WritesAndReplaces) {
  const std::string dir = temp_dir(), path = dir + "/f.bin";
  write_file_atomic(path, std::string_view("first"));
  EXPECT_EQ(read_file(path), "first");
  write_file_atomic(path, std::string_view("second, longer"));
  EXPECT_EQ(read_file(path), "second, longer");
  // No temp files left behind.
  int n = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) n += e.is_regular_file();
  EXPECT_EQ(n, 1);
  std::filesystem::remove_all(dir);
}

TEST(AtomicFile, FailureLeavesOldFileIntact) {
  const std::string dir = temp_dir(), path = dir + "/f.bin";
  write_file_atomic(path, std::string_view("good"));
  ASSERT_EQ(::chmod(dir.c_str(), 0500), 0);  // folder read-only: the temp file cannot be made
  if (::geteuid() != 0) {
    EXPECT_THROW(write_file_atomic(path, std::string_view("bad")), Error);
    EXPECT_EQ(read_file(path), "good");
  }
  ::chmod(dir.c_str(), 0700);
  // Writing into a missing folder fails with the path named.
  try {
    write_file_atomic(dir + "/missing/x", std::string_view("x"));
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("missing/x"), std::string::npos);
  }
  EXPECT_EQ(read_file(path), "good");
  std::filesystem::remove_all(dir);
}

TEST(Crc32c, KnownAnswers) {
  // RFC 3720 test vectors.
  EXPECT_EQ(crc32c("123456789", 9), 0xE3069283u);
  const std::string zeros(32, '\0');
  EXPECT_EQ(crc32c(zeros.data(), zeros.size()), 0x8A9136AAu);
  // Incremental equals one-shot.
  EXPECT_EQ(crc32c("6789", 4, crc32c("12345", 5)), 0xE3069283u);
}

}  // namespace
}  // namespace matgat
