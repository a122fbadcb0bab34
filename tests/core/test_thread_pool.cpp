#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <string>
#include <chrono>
#include <thread>
#include <vector>

#include "core/error.h"
#include "core/thread_pool.h"
#include "tests/support/alloc_counter.h"

namespace matgat {
namespace {

TEST(StaticChunk, PartitionsExactly) {
  for (int64_t n = 0; n < 50; ++n)
    for (int parts = 1; parts < 9; ++parts) {
      int64_t next = 0;
      for (int i = 0; i < parts; ++i) {
        const auto [b, e] = static_chunk(n, parts, i);
        ASSERT_EQ(b, next);
        ASSERT_GE(e, b);
        ASSERT_LE(e - b, n / parts + 1);
        next = e;
      }
      ASSERT_EQ(next, n);
    }
}

TEST(ThreadPool, ParallelForCoversEveryIndexOnce) {
  for (int workers : {1, 2, 3, 4, 7}) {
    ThreadPool pool(workers);
    ASSERT_EQ(pool.size(), workers);
    for (int64_t n : {0, 1, 2, 3, 5, 8, 13, 100, 1000, 4097}) {
      std::vector<std::atomic<int>> hits(static_cast<size_t>(n));
      pool.parallel_for(n, [&](int w, int64_t b, int64_t e) {
        ASSERT_GE(w, 0);
        ASSERT_LT(w, workers);
        for (int64_t i = b; i < e; ++i) hits[static_cast<size_t>(i)].fetch_add(1);
      });
      for (int64_t i = 0; i < n; ++i) ASSERT_EQ(hits[static_cast<size_t>(i)].load(), 1) << "n=" << n << " i=" << i;
    }
  }
}

TEST(ThreadPool, PartitionIsStatic) {
  // The same n always gives worker w the same range: results never depend on timing.
  ThreadPool pool(2);
  std::vector<int> owner_a(1000), owner_b(1000);
  for (auto* owner : {&owner_a, &owner_b})
    pool.parallel_for(1000, [&](int w, int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) (*owner)[static_cast<size_t>(i)] = w;
    });
  EXPECT_EQ(owner_a, owner_b);
  EXPECT_EQ(owner_a.front(), 0);
  EXPECT_EQ(owner_a.back(), 1);
}

TEST(ThreadPool, ManyShortJobsAndNesting) {
  ThreadPool pool(2);
  std::atomic<int64_t> total{0};
  for (int rep = 0; rep < 2000; ++rep)
    pool.parallel_for(4, [&](int, int64_t b, int64_t e) {
      // A nested call runs inline on the calling worker.
      pool.parallel_for(e - b, [&](int, int64_t nb, int64_t ne) { total.fetch_add(ne - nb); });
    });
  EXPECT_EQ(total.load(), 2000 * 4);
}

TEST(ThreadPool, NoAllocationPerCall) {
  ThreadPool pool(2);
  std::atomic<int> sink{0};
  pool.parallel_for(10, [&](int, int64_t, int64_t) { sink.fetch_add(1); });  // warm-up
  test::AllocationScope scope;
  for (int i = 0; i < 100; ++i) pool.parallel_for(10, [&](int, int64_t, int64_t) { sink.fetch_add(1); });
  EXPECT_EQ(scope.count(), 0);
}

TEST(ThreadPool, BalancedForCoversEveryIndexOnce) {
  for (int workers : {1, 2, 3, 4, 7}) {
    ThreadPool pool(workers);
    for (int64_t n : {0, 1, 2, 3, 5, 8, 13, 100, 1000, 4097}) {
      std::vector<std::atomic<int>> hits(static_cast<size_t>(n));
      pool.parallel_for_balanced(n, [&](int w, int64_t i) {
        ASSERT_GE(w, 0);
        ASSERT_LT(w, workers);
        hits[static_cast<size_t>(i)].fetch_add(1);
      });
      for (int64_t i = 0; i < n; ++i) ASSERT_EQ(hits[static_cast<size_t>(i)].load(), 1) << "n=" << n << " i=" << i;
    }
  }
}

TEST(ThreadPool, BalancedForHandsAStalledWorkersItemsToTheOthers) {
  // Worker 0 holds its first item until worker 1 has run an item of worker 0's static chunk,
  // which only stealing can give it; without stealing this would wait out the deadline.
  ThreadPool pool(2);
  const int64_t n = 64;
  std::atomic<bool> stolen{false};
  std::vector<int> runner(static_cast<size_t>(n), -1);
  pool.parallel_for_balanced(n, [&](int w, int64_t i) {
    runner[static_cast<size_t>(i)] = w;
    if (w == 1 && i < n / 2) stolen.store(true);
    if (w == 0 && i == 0) {
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
      while (!stolen.load() && std::chrono::steady_clock::now() < deadline) std::this_thread::yield();
    }
  });
  EXPECT_TRUE(stolen.load());
  EXPECT_EQ(runner[0], 0);                 // a worker starts at the front of its own chunk
  EXPECT_EQ(runner[n / 2 - 1], 1);         // and steals from the back of the others'
  for (int64_t i = n / 2; i < n; ++i) EXPECT_EQ(runner[static_cast<size_t>(i)], 1) << i;
}

TEST(ThreadPool, BalancedForNestsInlineAndDoesNotAllocate) {
  ThreadPool pool(2);
  std::atomic<int64_t> total{0};
  pool.parallel_for_balanced(8, [&](int, int64_t) {});  // warm-up
  test::AllocationScope scope;
  for (int rep = 0; rep < 200; ++rep)
    pool.parallel_for_balanced(6, [&](int w, int64_t) {
      pool.parallel_for_balanced(3, [&](int inner, int64_t) {
        EXPECT_EQ(inner, w);
        total.fetch_add(1);
      });
    });
  EXPECT_EQ(scope.count(), 0);
  EXPECT_EQ(total.load(), 200 * 6 * 3);
}

TEST(ThreadPool, PhasedForRunsEveryPhaseInOrder) {
  // Every prologue before any item, every item once and before any epilogue, on every pool size.
  for (int workers : {1, 2, 3, 4}) {
    ThreadPool pool(workers);
    for (int64_t n : {0, 1, 2, 5, 64, 1000}) {
      std::atomic<int> pro{0}, epi{0};
      std::vector<std::atomic<int>> hits(static_cast<size_t>(n));
      std::vector<int> pro_seen(static_cast<size_t>(workers), 0), epi_seen(static_cast<size_t>(workers), 0);
      const bool ok = pool.parallel_for_balanced_phased(
          n,
          [&](int w) {
            pro_seen[static_cast<size_t>(w)] += 1;
            pro.fetch_add(1);
            return true;
          },
          [&](int w, int64_t i) {
            EXPECT_EQ(pro.load(), workers) << "an item ran before every prologue";
            EXPECT_EQ(epi.load(), 0) << "an item ran after an epilogue";
            EXPECT_LT(w, workers);
            hits[static_cast<size_t>(i)].fetch_add(1);
          },
          [&](int w) {
            for (int64_t i = 0; i < n; ++i) EXPECT_EQ(hits[static_cast<size_t>(i)].load(), 1) << "epilogue before item " << i;
            epi_seen[static_cast<size_t>(w)] += 1;
            epi.fetch_add(1);
          });
      EXPECT_TRUE(ok);
      EXPECT_EQ(epi.load(), workers);
      for (int w = 0; w < workers; ++w) EXPECT_EQ(pro_seen[static_cast<size_t>(w)], 1) << "workers " << workers << " w " << w;
      for (int w = 0; w < workers; ++w) EXPECT_EQ(epi_seen[static_cast<size_t>(w)], 1) << "workers " << workers << " w " << w;
    }
  }
}

TEST(ThreadPool, PhasedForStopsWhenAPrologueRefuses) {
  // Any one worker refusing stops the items and epilogues of all; the next call runs normally.
  for (int workers : {1, 2, 3}) {
    ThreadPool pool(workers);
    for (int refuser = 0; refuser < workers; ++refuser) {
      std::atomic<int> items{0}, epis{0};
      const bool ok = pool.parallel_for_balanced_phased(
          100, [&](int w) { return w != refuser; }, [&](int, int64_t) { items.fetch_add(1); }, [&](int) { epis.fetch_add(1); });
      EXPECT_FALSE(ok) << "refuser " << refuser;
      EXPECT_EQ(items.load(), 0);
      EXPECT_EQ(epis.load(), 0);
      const bool ok2 = pool.parallel_for_balanced_phased(
          100, [](int) { return true; }, [&](int, int64_t) { items.fetch_add(1); }, [&](int) { epis.fetch_add(1); });
      EXPECT_TRUE(ok2);
      EXPECT_EQ(items.load(), 100);
      EXPECT_EQ(epis.load(), workers);
    }
  }
}

TEST(ThreadPool, PhasedForEpilogueSeesTheOthersItems) {
  // Plain (non-atomic) writes of the items are visible to every epilogue: the barrier orders them.
  ThreadPool pool(2);
  const int64_t n = 4096;
  std::vector<int64_t> v(static_cast<size_t>(n));
  std::atomic<int> bad{0};
  for (int rep = 0; rep < 300; ++rep) {
    pool.parallel_for_balanced_phased(
        n, [](int) { return true; }, [&](int, int64_t i) { v[static_cast<size_t>(i)] = rep * n + i; },
        [&](int w) {
          int64_t sum = 0;
          for (int64_t i = w; i < n; i += 2) sum += v[static_cast<size_t>(i)] - rep * n - i;
          if (sum != 0) bad.fetch_add(1);
        });
  }
  EXPECT_EQ(bad.load(), 0);
}

TEST(ThreadPool, PhasedForNestsInlineAndDoesNotAllocate) {
  ThreadPool pool(2);
  std::atomic<int64_t> total{0};
  auto yes = [](int) { return true; };
  auto none = [](int) {};
  pool.parallel_for_balanced_phased(8, yes, [](int, int64_t) {}, none);  // warm-up
  test::AllocationScope scope;
  for (int rep = 0; rep < 200; ++rep)
    pool.parallel_for_balanced_phased(
        6, yes,
        [&](int w, int64_t) {
          // inline on the calling worker: both prologues, the items, both epilogues
          pool.parallel_for_balanced_phased(
              3, yes,
              [&](int inner, int64_t) {
                EXPECT_EQ(inner, w);
                total.fetch_add(1);
              },
              [&](int) { total.fetch_add(100); });
        },
        none);
  EXPECT_EQ(scope.count(), 0);
  EXPECT_EQ(total.load(), 200 * 6 * (3 + 2 * 100));
}

// Sets MATGAT_SPIN_US for one scope and restores the previous value.
class SpinEnv {
 public:
  explicit SpinEnv(const char* v) {
    if (const char* old = std::getenv("MATGAT_SPIN_US")) old_ = old, had_ = true;
    ::setenv("MATGAT_SPIN_US", v, 1);
  }
  ~SpinEnv() { had_ ? ::setenv("MATGAT_SPIN_US", old_.c_str(), 1) : ::unsetenv("MATGAT_SPIN_US"); }

 private:
  std::string old_;
  bool had_ = false;
};

TEST(ThreadPool, SpinBudgetComesFromTheEnvironment) {
  {
    SpinEnv e("");
    EXPECT_EQ(ThreadPool::spin_us(), 50);
  }
  SpinEnv e("250");
  EXPECT_EQ(ThreadPool::spin_us(), 250);
}

TEST(ThreadPool, BadSpinBudgetIsAnErrorNamingTheVariable) {
  for (const char* bad : {"abc", "-1", "12us", "100001", "1e3"}) {
    SpinEnv e(bad);
    try {
      ThreadPool pool(2);
      ADD_FAILURE() << "accepted MATGAT_SPIN_US=" << bad;
    } catch (const Error& err) {
      EXPECT_NE(std::string(err.what()).find("MATGAT_SPIN_US"), std::string::npos) << err.what();
    }
  }
}

TEST(ThreadPool, ZeroAndLongSpinBudgetsRunEveryJob) {
  // 0: every wait goes straight to the futex; 100000: every wait is a spin.
  for (const char* us : {"0", "100000"}) {
    SpinEnv e(us);
    ThreadPool pool(2);
    std::atomic<int64_t> total{0};
    for (int rep = 0; rep < 300; ++rep) {
      pool.parallel_for(10, [&](int, int64_t b, int64_t end) { total.fetch_add(end - b); });
      if (rep % 100 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(2));  // the worker sleeps
    }
    EXPECT_EQ(total.load(), 300 * 10) << "MATGAT_SPIN_US=" << us;
    // the phased region's quiet wake-ups: the worker asleep at the start, a slow worker at the
    // barrier and at the join (with 0, every such wait sleeps on the futex)
    std::atomic<int64_t> phased{0};
    for (int rep = 0; rep < 300; ++rep) {
      const int slow = rep % 3;  // 0: none, 1: worker 0, 2: worker 1 holds up its phase
      auto nap = [&](int w) {
        if (slow == w + 1 && rep % 10 == 0) std::this_thread::sleep_for(std::chrono::microseconds(300));
      };
      pool.parallel_for_balanced_phased(
          10,
          [&](int w) {
            nap(w);
            return true;
          },
          [&](int, int64_t) { phased.fetch_add(1); },
          [&](int w) {
            nap(w);
            phased.fetch_add(1000);
          });
      if (rep % 100 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(2));  // the worker sleeps
    }
    EXPECT_EQ(phased.load(), 300 * (10 + 2 * 1000)) << "MATGAT_SPIN_US=" << us;
  }
}

}  // namespace
}  // namespace matgat
