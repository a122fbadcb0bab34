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

// Watchdog for hung ranks: each phase (rollout, update, allreduce, checkpoint) is entered with
// enter(name); if one phase lasts longer than the timeout, the watchdog prints one line naming
// the rank and the phase and ends the job non-zero.
class Watchdog {
 public:
  Watchdog(Communicator& comm, double timeout_seconds);
  ~Watchdog();
  void enter(const char* phase);
  void idle() { enter(nullptr); }

 private:
  void run();
  Communicator& comm_;
  double timeout_;
  std::atomic<const char*> phase_{nullptr};
  std::atomic<int64_t> since_ns_{0};
  std::atomic<bool> stop_{false};
  void* thread_ = nullptr;  // std::thread, kept out of the header
};

}  // namespace matgat
