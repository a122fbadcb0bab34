#include "core/thread_pool.h"

#include <sched.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

#include "core/error.h"

namespace matgat {
namespace {

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#endif
}

// Polls ready() for up to budget_ns (clock read every 16 polls); true once it holds.
template <typename Ready>
bool spin_until(Ready ready, int64_t budget_ns) {
  using clock = std::chrono::steady_clock;
  const clock::time_point t0 = clock::now();
  for (;;) {
    for (int i = 0; i < 16; ++i) {
      if (ready()) return true;
      cpu_relax();
    }
    if (std::chrono::duration_cast<std::chrono::nanoseconds>(clock::now() - t0).count() >= budget_ns) return ready();
  }
}

int64_t parse_spin_us(const char* v) {
  char* end = nullptr;
  const long long us = std::strtoll(v, &end, 10);
  if (end == v || *end != '\0' || us < 0 || us > 100000)
    throw Error(cat("MATGAT_SPIN_US=\"", v, "\": expected an integer number of microseconds, 0 to 100000"));
  return us;
}

}  // namespace


int64_t ThreadPool::spin_us() {
  // 50 us covers the serial work between an env step's parallel regions (3m: ~300 us a step).
  const char* v = std::getenv("MATGAT_SPIN_US");
  return v && *v ? parse_spin_us(v) : 50;
}

int ThreadPool::hardware_cores() {
  cpu_set_t set;
  if (sched_getaffinity(0, sizeof(set), &set) == 0) return CPU_COUNT(&set);
  const unsigned n = std::thread::hardware_concurrency();
  return n ? static_cast<int>(n) : 1;
}

ThreadPool::ThreadPool(int workers)
    : n_(workers > 0 ? workers : hardware_cores()), spin_ns_(spin_us() * 1000), ranges_(std::make_unique<StealRange[]>(n_)) {
  threads_.reserve(n_ - 1);
  for (int i = 1; i < n_; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
}

ThreadPool::~ThreadPool() {
  stop_.store(true, std::memory_order_release);
  generation_.fetch_add(1, std::memory_order_acq_rel);
  generation_.notify_all();
  for (auto& t : threads_) t.join();
}

void ThreadPool::run(FunctionRef<void(int)> fn) {
  if (n_ == 1 || in_worker_) {
    for (int w = 0; w < n_; ++w) fn(w);
    return;
  }
  // The start and the end wake a thread only when it sleeps: std::atomic's notify makes a futex
  // call whenever any thread of the process sleeps on an address of the same slot of libstdc++'s
  // 16-slot waiter table - another pool's idle worker does (bench env's roofline pool): ~1.7 us a
  // call on this VM (session 19).
  job_ = &fn;
  pending_.store(n_ - 1, std::memory_order_relaxed);
  // seq_cst pairs with worker_loop's: a worker that missed the new generation counted itself asleep
  generation_.fetch_add(1, std::memory_order_seq_cst);
  if (sleepers_.load(std::memory_order_seq_cst) > 0) generation_.notify_all();
  // The caller is worker 0.
  in_worker_ = true;
  worker_id_ = 0;
  fn(0);
  in_worker_ = false;
  // Spin for the others (jobs are short), then sleep on the counter (the last worker sees caller_sleeps_)
  spin_until([&] { return pending_.load(std::memory_order_acquire) == 0; }, spin_ns_);
  if (pending_.load(std::memory_order_acquire) != 0) {
    caller_sleeps_.store(true, std::memory_order_seq_cst);
    for (int p; (p = pending_.load(std::memory_order_seq_cst)) != 0;) pending_.wait(p, std::memory_order_acquire);
    caller_sleeps_.store(false, std::memory_order_relaxed);
  }
  job_ = nullptr;
}

void ThreadPool::check_balanced_size(int64_t n) {
  if (n >= (int64_t{1} << 31)) throw Error(cat("ThreadPool::parallel_for_balanced: ", n, " items; at most 2^31 - 1"));
}

void ThreadPool::region_barrier() {
  RegionSync& s = *sync_;
  // the phase before this worker's arrival cannot move on until it has arrived
  const uint32_t ph = s.phase.load(std::memory_order_acquire);
  if (s.arrived.fetch_add(1, std::memory_order_acq_rel) == n_ - 1) {
    s.arrived.store(0, std::memory_order_relaxed);
    s.phase.store(ph + 1, std::memory_order_seq_cst);
    if (s.sleepers.load(std::memory_order_seq_cst) > 0) s.phase.notify_all();
    return;
  }
  spin_until([&] { return s.phase.load(std::memory_order_acquire) != ph; }, spin_ns_);
  // seq_cst pairs with the opener's: it either sees this sleeper or this thread sees the new phase
  while (s.phase.load(std::memory_order_acquire) == ph) {
    s.sleepers.fetch_add(1, std::memory_order_seq_cst);
    if (s.phase.load(std::memory_order_seq_cst) == ph) s.phase.wait(ph, std::memory_order_acquire);
    s.sleepers.fetch_sub(1, std::memory_order_relaxed);
  }
}

int64_t ThreadPool::claim(int w, bool from_back) {
  std::atomic<uint64_t>& r = ranges_[w].lo_hi;
  uint64_t x = r.load(std::memory_order_relaxed);
  for (;;) {
    const int64_t lo = static_cast<int64_t>(x & 0xffffffffu), hi = static_cast<int64_t>(x >> 32);
    if (lo >= hi) return -1;
    const uint64_t rest = from_back ? pack_range(lo, hi - 1) : pack_range(lo + 1, hi);
    if (r.compare_exchange_weak(x, rest, std::memory_order_relaxed)) return from_back ? hi - 1 : lo;
  }
}

void ThreadPool::worker_loop(int id) {
  in_worker_ = true;
  worker_id_ = id;
  uint64_t seen = 0;
  for (;;) {
    // Spin for the next job, then sleep on the generation counter.
    uint64_t g = seen;
    spin_until([&] { return (g = generation_.load(std::memory_order_acquire)) != seen; }, spin_ns_);
    // counted asleep (seq_cst, as run's check) before the last look at the counter
    while (g == seen) {
      sleepers_.fetch_add(1, std::memory_order_seq_cst);
      if (generation_.load(std::memory_order_seq_cst) == seen) generation_.wait(seen, std::memory_order_acquire);
      sleepers_.fetch_sub(1, std::memory_order_relaxed);
      g = generation_.load(std::memory_order_acquire);
    }
    seen = g;
    if (stop_.load(std::memory_order_acquire)) return;
    (*job_)(id);
    // the last one wakes the caller if it sleeps (seq_cst pairs with its flag)
    if (pending_.fetch_sub(1, std::memory_order_seq_cst) == 1 && caller_sleeps_.load(std::memory_order_seq_cst))
      pending_.notify_one();
  }
}

}  // namespace matgat
