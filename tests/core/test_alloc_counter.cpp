// The allocation counter the hot-path tests rely on: it must see operator new and, outside
// AddressSanitizer builds, the C allocator too (a library's malloc in a hot path is a defect).
#include <gtest/gtest.h>

#include <cstdlib>
#include <memory>

#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

void* volatile g_sink;  // keeps the compiler from eliding an allocation / free pair

TEST(AllocationCounter, CountsOperatorNew) {
  AllocationScope s;
  auto p = std::make_unique<int[]>(17);
  g_sink = p.get();
  EXPECT_EQ(s.count(), 1);
}

TEST(AllocationCounter, CountsTheCAllocatorOutsideAsan) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "under AddressSanitizer the runtime owns malloc; only operator new is counted";
#else
  AllocationScope s;
  void* a = std::malloc(100);
  g_sink = a;
  void* b = std::calloc(3, 40);
  g_sink = b;
  a = std::realloc(a, 4000);
  g_sink = a;
  void* c = nullptr;
  ASSERT_EQ(posix_memalign(&c, 64, 256), 0);
  g_sink = c;
  void* d = std::aligned_alloc(64, 128);
  g_sink = d;
  EXPECT_EQ(s.count(), 5);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(c) % 64, 0u);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(d) % 64, 0u);
  std::free(a);
  std::free(b);
  std::free(c);
  std::free(d);
  // a bad alignment is refused, as POSIX says, and allocates nothing
  AllocationScope bad;
  void* e = nullptr;
  EXPECT_NE(posix_memalign(&e, 3, 64), 0);
  EXPECT_EQ(bad.count(), 0);
#endif
}

}  // namespace
}  // namespace matgat::test
