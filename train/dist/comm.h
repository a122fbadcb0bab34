// The process group of a data-parallel run (DESIGN.md "Scale-out"): decentralised distributed
// PPO over Open MPI. Every rank owns its envs, rollout and model replica; after each minibatch's
// backward the flat gradient buffer is averaged in place with one MPI_Allreduce, then every rank
// applies the same clip and Adam step, so parameters stay identical without being broadcast.
//
// Without mpirun (or when MPI is compiled out) the group is one process and every collective is
// the identity, so single-process training runs the same code unchanged.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>

namespace matgat {

class Communicator {
 public:
  // The world group; initialises MPI on first use when the binary was built with it.
  static Communicator& world();

  int rank() const { return rank_; }
  int size() const { return size_; }
  bool is_root() const { return rank_ == 0; }
  // "mpi: 2 ranks", "mpi: singleton (no mpirun)" or "no mpi (compiled out)".
  std::string mode() const;

  // In-place element-wise mean over ranks (sum, then × 1/size). Deterministic for a fixed rank
  // count: ranks add in the order Open MPI's algorithm fixes, the same on every rank.
  void allreduce_mean(float* data, size_t n);
  // In-place element-wise sums, for episode statistics.
  void allreduce_sum(double* data, size_t n);
  void allreduce_sum(int64_t* data, size_t n);
  // True on every rank when `flag` is true on any rank (stop requests, NaN guards).
  bool any(bool flag);
  void broadcast(void* data, size_t bytes, int root = 0);
  void barrier();
  // Ends the whole job with `code` (MPI_Abort under mpirun, exit otherwise).
  [[noreturn]] void abort(int code);

  Communicator(const Communicator&) = delete;
  Communicator& operator=(const Communicator&) = delete;

 private:
  Communicator();
  ~Communicator();
  int rank_ = 0;
  int size_ = 1;
  bool mpi_ = false;
  bool launched_ = false;  // started by mpirun (more than a singleton)
};

// SIGTERM / SIGINT handling: the handler only sets a flag; the trainer polls stop_requested()
// at update boundaries and agrees across ranks with Communicator::any, so every rank stops at
// the same update and rank 0 writes the checkpoint.
void install_stop_signal_handlers();
bool stop_requested();
void request_stop();  // for tests

// Watchdog for hung ranks: each phase (rollout, update, checkpoint ...) is entered with
// enter(name); if one phase lasts longer than the timeout, the watchdog prints one line naming
// the rank and the phase and ends the job non-zero. Phases that wait for the other ranks (a
// collective) are entered with wait(name) and get twice the timeout, so the hung rank's own
// watchdog fires first and the job's message names the rank that hangs, not the ones waiting.
class Watchdog {
 public:
  Watchdog(Communicator& comm, double timeout_seconds);
  ~Watchdog();
  void enter(const char* phase) { set(phase, false); }
  void wait(const char* phase) { set(phase, true); }
  void idle() { set(nullptr, false); }

 private:
  void set(const char* phase, bool waits);
  void run();
  Communicator& comm_;
  double timeout_;
  std::atomic<const char*> phase_{nullptr};
  std::atomic<bool> waits_{false};
  std::atomic<int64_t> since_ns_{0};
  std::atomic<bool> stop_{false};
  void* thread_ = nullptr;  // std::thread, kept out of the header
};

// DD-PPO's preemption of stragglers (Wijmans et al., arXiv:1911.00357, "preemption threshold";
// facebookresearch/habitat-lab habitat_baselines/rl/ddppo: sync_frac 0.6, short rollouts keep
// >= 25% of the steps): when its rollout is done a rank tells every other rank with a small
// point-to-point message; a rank still collecting polls the messages between steps (never
// blocking) and stops early once enough ranks are done. habitat-lab counts them in a TCP store;
// here they are MPI messages, so no extra service is needed.
// begin() before the first step, done_ranks() between steps, announce() after the last step,
// finish() when this rank has nothing left to do alone (it waits until every rank of the group
// has announced). One-process groups: no-ops.
class RolloutRace {
 public:
  explicit RolloutRace(Communicator& comm);
  ~RolloutRace();
  void begin();      // post one receive per other rank
  int done_ranks();  // other ranks whose rollout is done (non-blocking)
  void announce();   // tell every other rank this rank's rollout is done (non-blocking)
  void finish();     // wait until every other rank has announced

  RolloutRace(const RolloutRace&) = delete;
  RolloutRace& operator=(const RolloutRace&) = delete;

 private:
  struct Impl;
  Communicator& comm_;
  Impl* impl_ = nullptr;  // MPI requests and buffers, kept out of the header
  int done_ = 0;
};

}  // namespace matgat
