#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>

#include "core/buffer.h"
#include "tests/support/alloc_counter.h"

namespace matgat {
namespace {

TEST(Buffer, AlignedZeroedAndMovable) {
  Buffer<float> b(1000);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(b.data()) % kAlign, 0u);
  for (float v : b) ASSERT_EQ(v, 0.0f);
  b[3] = 2.5f;
  Buffer<float> c = std::move(b);
  EXPECT_EQ(c[3], 2.5f);
  EXPECT_EQ(b.size(), 0u);
  EXPECT_EQ(b.data(), nullptr);
}

// Large blocks sit on whole 2 MiB pages (for THP); reuse after a free gets zeros again.
TEST(Buffer, LargeBlocksAreHugePageAlignedAndZeroed) {
  const size_t n = kHugeBlockMin / sizeof(float) + 17;  // just past the threshold, not a page multiple
  for (int round = 0; round < 2; ++round) {
    Buffer<float> b(n);
    EXPECT_EQ(reinterpret_cast<uintptr_t>(b.data()) % kHugePage, 0u);
    for (float v : b) ASSERT_EQ(v, 0.0f);
    std::fill(b.begin(), b.end(), 7.0f);  // dirty the pages the next round may get back
    b.resize(n / 4);                      // below the threshold: heap alignment only
    EXPECT_EQ(reinterpret_cast<uintptr_t>(b.data()) % kAlign, 0u);
    for (float v : b) ASSERT_EQ(v, 0.0f);
  }
}

TEST(Arena, MarkResetReusesWithoutAllocation) {
  Arena arena(1 << 16);
  const int grows = arena.grow_count();
  // Warm-up pass sizes nothing further; later passes must not touch the heap at all.
  for (int pass = 0; pass < 3; ++pass) {
    test::AllocationScope scope;
    const size_t m = arena.mark();
    float* a = arena.alloc<float>(100);
    int32_t* b = arena.alloc_zeroed<int32_t>(33);
    EXPECT_EQ(reinterpret_cast<uintptr_t>(a) % kAlign, 0u);
    EXPECT_EQ(reinterpret_cast<uintptr_t>(b) % kAlign, 0u);
    for (int i = 0; i < 33; ++i) ASSERT_EQ(b[i], 0);
    const size_t inner = arena.mark();
    arena.alloc<double>(10);
    arena.reset(inner);
    EXPECT_EQ(arena.mark(), inner);
    arena.reset(m);
    EXPECT_EQ(arena.used(), m);
    EXPECT_EQ(scope.count(), 0);
  }
  EXPECT_EQ(arena.grow_count(), grows);
  EXPECT_GT(arena.high_water(), 0u);
}

TEST(Arena, BytesForMatchesAlloc) {
  Arena arena(Arena::bytes_for<float>(100) + Arena::bytes_for<int32_t>(7));
  arena.alloc<float>(100);
  arena.alloc<int32_t>(7);
  EXPECT_EQ(arena.used(), arena.capacity());
}

TEST(ArenaDeathTest, ExhaustionIsACheckFailure) {
  Arena arena(128);
  EXPECT_DEATH(arena.alloc<float>(1000), "arena exhausted");
}

}  // namespace
}  // namespace matgat
