// The one thread pool of the process: a fixed number of workers, static deterministic
// partitions (and a balanced form for independent items), no allocation per call. The caller's
// thread is worker 0.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <thread>
#include <utility>
#include <vector>

namespace matgat {

// A non-owning reference to a callable: no allocation, valid for the duration of the call.
template <typename Sig>
class FunctionRef;
template <typename R, typename... Args>
class FunctionRef<R(Args...)> {
 public:
  template <typename F>
  FunctionRef(F& f) : obj_(static_cast<void*>(&f)), call_([](void* o, Args... a) -> R {  // NOLINT
                       return (*static_cast<F*>(o))(std::forward<Args>(a)...);
                     }) {}
  R operator()(Args... a) const { return call_(obj_, std::forward<Args>(a)...); }

 private:
  void* obj_;
  R (*call_)(void*, Args...);
};

// [begin, end) of part i when n items are cut into `parts` contiguous near-equal chunks.
inline std::pair<int64_t, int64_t> static_chunk(int64_t n, int parts, int i) {
  const int64_t base = n / parts, rem = n % parts;
  const int64_t b = i * base + (i < rem ? i : rem);
  return {b, b + base + (i < rem ? 1 : 0)};
}

class ThreadPool {
 public:
  // workers <= 0: one per hardware core. A thread waiting for work (or for the others to finish)
  // spins for spin_us() microseconds before it sleeps on a futex.
  explicit ThreadPool(int workers = 0);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return n_; }

  // fn(worker) once on every worker; returns when all are done.
  void run(FunctionRef<void(int)> fn);

  // fn(worker, begin, end) over the static partition of [0, n) into size() chunks (empty chunks
  // are skipped). Called from inside a worker, runs inline on that thread as one chunk.
  template <typename F>
  void parallel_for(int64_t n, F&& fn) {
    if (n <= 0) return;
    if (n_ == 1 || in_worker_ || n == 1) {
      fn(in_worker_ ? worker_id_ : 0, int64_t{0}, n);
      return;
    }
    auto body = [&](int w) {
      const auto [b, e] = static_chunk(n, n_, w);
      if (b < e) fn(w, b, e);
    };
    run(FunctionRef<void(int)>(body));
  }

  // fn(worker, i) once for every i in [0, n), for items whose results do not depend on which
  // worker runs them (each writes only its own outputs). Worker w starts on its static chunk,
  // front to back; a worker that runs out takes the remaining items of the others from the back,
  // so one slow core (a shared VM, a longer episode) no longer holds up the whole batch. Which
  // worker runs an item depends on timing; what the item computes must not. Called from inside a
  // worker, runs every item inline on that thread.
  template <typename F>
  void parallel_for_balanced(int64_t n, F&& fn) {
    if (n <= 0) return;
    if (n_ == 1 || in_worker_ || n == 1) {
      for (int64_t i = 0; i < n; ++i) fn(in_worker_ ? worker_id_ : 0, i);
      return;
    }
    deal_ranges(n);
    auto body = [&](int w) { run_items(w, fn); };
    run(FunctionRef<void(int)>(body));
  }

  // One region in three phases, for a step whose items need a check before and a pass after:
  // prologue(w) on every worker; once all are done, if every prologue returned true, the n items
  // as parallel_for_balanced runs them (fn(w, i)); once all items are done, epilogue(w) on every
  // worker. Returns whether every prologue returned true (if not, no item and no epilogue ran).
  // The phases meet at barriers inside the region: one hand-off to the workers where three calls
  // cost three, and the barriers' wake-ups make a futex call only when a thread sleeps (as run's).
  // Called from inside a worker, runs every prologue, item and epilogue inline.
  template <typename Pro, typename F, typename Epi>
  bool parallel_for_balanced_phased(int64_t n, Pro&& prologue, F&& fn, Epi&& epilogue) {
    if (n_ == 1 || in_worker_) {
      bool ok = true;
      for (int w = 0; w < n_; ++w) ok = prologue(w) && ok;
      if (!ok) return false;
      for (int64_t i = 0; i < n; ++i) fn(in_worker_ ? worker_id_ : 0, i);
      for (int w = 0; w < n_; ++w) epilogue(w);
      return true;
    }
    deal_ranges(n);
    sync_->refused.store(false, std::memory_order_relaxed);
    auto body = [&](int w) {
      if (!prologue(w)) sync_->refused.store(true, std::memory_order_relaxed);
      region_barrier();
      if (sync_->refused.load(std::memory_order_relaxed)) return;
      run_items(w, fn);
      region_barrier();
      epilogue(w);
    };
    run(FunctionRef<void(int)>(body));
    return !sync_->refused.load(std::memory_order_relaxed);
  }

  static int hardware_cores();
  // The spin budget: MATGAT_SPIN_US (an integer 0..100000) or 50; a bad value is an Error.
  static int64_t spin_us();

 private:
  // A worker's unclaimed items [lo, hi) as one word (lo low, hi high 32 bits), on its own line.
  struct alignas(64) StealRange {
    std::atomic<uint64_t> lo_hi{0};
  };
  static uint64_t pack_range(int64_t lo, int64_t hi) {
    return static_cast<uint64_t>(lo) | (static_cast<uint64_t>(hi) << 32);
  }
  // The barrier of a phased region: the last of the n_ workers to arrive opens the next phase.
  // One line: arrivals, the phase the waiters spin on, how many of them sleep on it, and whether
  // a prologue refused.
  struct alignas(64) RegionSync {
    std::atomic<int> arrived{0};
    std::atomic<uint32_t> phase{0};
    std::atomic<int> sleepers{0};
    std::atomic<bool> refused{false};
  };
  static void check_balanced_size(int64_t n);
  // Each worker's static chunk of [0, n) as its range of unclaimed items (balanced calls).
  void deal_ranges(int64_t n) {
    check_balanced_size(n);
    for (int w = 0; w < n_; ++w) {
      const auto [b, e] = static_chunk(n, n_, w);
      ranges_[w].lo_hi.store(pack_range(b, e), std::memory_order_relaxed);
    }
  }
  // Worker w's share of a balanced call: its own range front to back, then the others' from the back.
  template <typename F>
  void run_items(int w, F& fn) {
    for (int64_t i; (i = claim(w, false)) >= 0;) fn(w, i);
    for (int k = 1; k < n_; ++k)
      for (int64_t i; (i = claim((w + k) % n_, true)) >= 0;) fn(w, i);
  }
  // Waits until all n_ workers of the running region have called it (spin, then futex).
  void region_barrier();
  // The lowest (or, from_back, the highest) unclaimed item of range w, or -1 when none is left.
  int64_t claim(int w, bool from_back);
  void worker_loop(int id);

  int n_ = 1;
  int64_t spin_ns_ = 0;
  std::vector<std::thread> threads_;
  std::unique_ptr<StealRange[]> ranges_;  // (workers) for parallel_for_balanced
  FunctionRef<void(int)>* job_ = nullptr;
  std::atomic<uint64_t> generation_{0};
  std::atomic<int> pending_{0};
  std::atomic<bool> stop_{false};
  // who sleeps, so run's wake-ups notify only then (after the members above, which keep their offsets)
  std::atomic<int> sleepers_{0};            // workers asleep on generation_
  std::atomic<bool> caller_sleeps_{false};  // run's caller asleep on pending_
  std::unique_ptr<RegionSync> sync_ = std::make_unique<RegionSync>();  // parallel_for_balanced_phased's barriers
  inline static thread_local bool in_worker_ = false;
  inline static thread_local int worker_id_ = 0;
};

}  // namespace matgat
