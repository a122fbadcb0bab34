#include "train/dist/comm.h"

#include <signal.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <thread>
#include <vector>

#include "core/build_info.h"
#include "core/error.h"

#if MATGAT_HAVE_MPI
// C API only: Open MPI's deprecated C++ bindings would need libmpi_cxx.
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

namespace matgat {
namespace {

std::atomic<bool> g_stop{false};

extern "C" void on_stop_signal(int) { g_stop.store(true, std::memory_order_relaxed); }

int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

#if MATGAT_HAVE_MPI
void mpi_check(int rc, const char* what) {
  if (rc != MPI_SUCCESS) {
    char msg[MPI_MAX_ERROR_STRING];
    int len = 0;
    MPI_Error_string(rc, msg, &len);
    throw Error(cat("MPI ", what, " failed: ", std::string(msg, static_cast<size_t>(len))));
  }
}
#endif

}  // namespace

Communicator& Communicator::world() {
  static Communicator c;
  return c;
}

Communicator::Communicator() {
#if MATGAT_HAVE_MPI
  // Launched by mpirun/srun if the launcher's rank variables are set; otherwise stay out of MPI
  // entirely (a singleton MPI_Init would still try to reach a runtime).
  launched_ = std::getenv("OMPI_COMM_WORLD_SIZE") || std::getenv("PMIX_RANK") || std::getenv("PMI_RANK");
  if (!launched_) return;
  int provided = 0;
  mpi_check(MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided), "MPI_Init_thread");
  mpi_ = true;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
  MPI_Comm_size(MPI_COMM_WORLD, &size_);
  // A failed collective ends the job with MPI's own message (the default, stated explicitly).
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_ARE_FATAL);
#endif
}

Communicator::~Communicator() {
#if MATGAT_HAVE_MPI
  if (mpi_) {
    int finalized = 0;
    MPI_Finalized(&finalized);
    if (!finalized) MPI_Finalize();
  }
#endif
}

std::string Communicator::mode() const {
#if MATGAT_HAVE_MPI
  if (mpi_) return cat("mpi: ", size_, size_ == 1 ? " rank" : " ranks");
  return "mpi: built; single process (no mpirun)";
#else
  return "no mpi (compiled out)";
#endif
}

void Communicator::allreduce_mean(float* data, size_t n) {
  if (size_ == 1 || n == 0) return;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Allreduce(MPI_IN_PLACE, data, static_cast<int>(n), MPI_FLOAT, MPI_SUM, MPI_COMM_WORLD), "MPI_Allreduce");
  const float inv = 1.0f / static_cast<float>(size_);
  for (size_t i = 0; i < n; ++i) data[i] *= inv;
#endif
}

void Communicator::allreduce_sum(double* data, size_t n) {
  if (size_ == 1 || n == 0) return;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Allreduce(MPI_IN_PLACE, data, static_cast<int>(n), MPI_DOUBLE, MPI_SUM, MPI_COMM_WORLD), "MPI_Allreduce");
#endif
}

void Communicator::allreduce_sum(int64_t* data, size_t n) {
  if (size_ == 1 || n == 0) return;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Allreduce(MPI_IN_PLACE, data, static_cast<int>(n), MPI_INT64_T, MPI_SUM, MPI_COMM_WORLD), "MPI_Allreduce");
#endif
}

bool Communicator::any(bool flag) {
  if (size_ == 1) return flag;
  int v = flag ? 1 : 0;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Allreduce(MPI_IN_PLACE, &v, 1, MPI_INT, MPI_MAX, MPI_COMM_WORLD), "MPI_Allreduce");
#endif
  return v != 0;
}

void Communicator::broadcast(void* data, size_t bytes, int root) {
  if (size_ == 1 || bytes == 0) return;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Bcast(data, static_cast<int>(bytes), MPI_BYTE, root, MPI_COMM_WORLD), "MPI_Bcast");
#else
  (void)data, (void)root;
#endif
}

void Communicator::barrier() {
  if (size_ == 1) return;
#if MATGAT_HAVE_MPI
  mpi_check(MPI_Barrier(MPI_COMM_WORLD), "MPI_Barrier");
#endif
}

void Communicator::abort(int code) {
  std::fflush(stdout);
  std::fflush(stderr);
#if MATGAT_HAVE_MPI
  if (mpi_) MPI_Abort(MPI_COMM_WORLD, code);
#endif
  std::_Exit(code);
}

void install_stop_signal_handlers() {
  struct sigaction sa = {};
  sa.sa_handler = on_stop_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
}

bool stop_requested() { return g_stop.load(std::memory_order_relaxed); }
void request_stop() { g_stop.store(true, std::memory_order_relaxed); }

Watchdog::Watchdog(Communicator& comm, double timeout_seconds) : comm_(comm), timeout_(timeout_seconds) {
  if (timeout_ > 0) thread_ = new std::thread([this] { run(); });
}

Watchdog::~Watchdog() {
  stop_.store(true);
  if (thread_) {
    auto* t = static_cast<std::thread*>(thread_);
    t->join();
    delete t;
  }
}

void Watchdog::set(const char* phase, bool waits) {
  // phase last: the watchdog thread reads phase first, then the start time and the kind
  phase_.store(nullptr, std::memory_order_release);
  since_ns_.store(now_ns(), std::memory_order_relaxed);
  waits_.store(waits, std::memory_order_relaxed);
  phase_.store(phase, std::memory_order_release);
}

void Watchdog::run() {
  const int64_t limit = static_cast<int64_t>(timeout_ * 1e9);
  while (!stop_.load()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    const char* phase = phase_.load(std::memory_order_acquire);
    if (!phase) continue;
    const bool waits = waits_.load(std::memory_order_relaxed);
    if (now_ns() - since_ns_.load(std::memory_order_relaxed) <= (waits ? 2 * limit : limit)) continue;
    if (waits)
      std::fprintf(stderr,
                   "matgat: error: watchdog: rank %d waited more than %.1f s for the other ranks in phase '%s' "
                   "(another rank is stuck or dead); ending the job\n",
                   comm_.rank(), 2 * timeout_, phase);
    else
      std::fprintf(stderr, "matgat: error: watchdog: rank %d stuck in phase '%s' for more than %.1f s; ending the job\n",
                   comm_.rank(), phase, timeout_);
    comm_.abort(4);
  }
}

#if MATGAT_HAVE_MPI
struct RolloutRace::Impl {
  std::vector<MPI_Request> recv, send;  // (size - 1) each
  std::vector<int> recv_buf;            // (size - 1)
  std::vector<int> index;               // (size - 1) MPI_Testsome's completed indices
  int send_buf = 1;
};
constexpr int kDoneTag = 7301;  // point-to-point tag of "rollout done" (collectives never match it)
#else
struct RolloutRace::Impl {};
#endif

RolloutRace::RolloutRace(Communicator& comm) : comm_(comm) {
#if MATGAT_HAVE_MPI
  if (comm_.size() == 1) return;
  const size_t others = static_cast<size_t>(comm_.size() - 1);
  impl_ = new Impl{std::vector<MPI_Request>(others, MPI_REQUEST_NULL), std::vector<MPI_Request>(others, MPI_REQUEST_NULL),
                   std::vector<int>(others, 0), std::vector<int>(others, 0)};
#endif
}

RolloutRace::~RolloutRace() { delete impl_; }

void RolloutRace::begin() {
  done_ = 0;
#if MATGAT_HAVE_MPI
  if (!impl_) return;
  for (int r = 0, k = 0; r < comm_.size(); ++r) {
    if (r == comm_.rank()) continue;
    mpi_check(MPI_Irecv(&impl_->recv_buf[static_cast<size_t>(k)], 1, MPI_INT, r, kDoneTag, MPI_COMM_WORLD,
                        &impl_->recv[static_cast<size_t>(k)]),
              "MPI_Irecv");
    ++k;
  }
#endif
}

int RolloutRace::done_ranks() {
#if MATGAT_HAVE_MPI
  if (!impl_ || done_ == comm_.size() - 1) return done_;
  // completed receives become MPI_REQUEST_NULL, so each rank is counted once
  int completed = 0;
  mpi_check(MPI_Testsome(static_cast<int>(impl_->recv.size()), impl_->recv.data(), &completed, impl_->index.data(),
                         MPI_STATUSES_IGNORE),
            "MPI_Testsome");
  if (completed != MPI_UNDEFINED) done_ += completed;
#endif
  return done_;
}

void RolloutRace::announce() {
#if MATGAT_HAVE_MPI
  if (!impl_) return;
  for (int r = 0, k = 0; r < comm_.size(); ++r) {
    if (r == comm_.rank()) continue;
    mpi_check(MPI_Isend(&impl_->send_buf, 1, MPI_INT, r, kDoneTag, MPI_COMM_WORLD, &impl_->send[static_cast<size_t>(k)]),
              "MPI_Isend");
    ++k;
  }
#endif
}

void RolloutRace::finish() {
#if MATGAT_HAVE_MPI
  if (!impl_) return;
  mpi_check(MPI_Waitall(static_cast<int>(impl_->recv.size()), impl_->recv.data(), MPI_STATUSES_IGNORE), "MPI_Waitall");
  mpi_check(MPI_Waitall(static_cast<int>(impl_->send.size()), impl_->send.data(), MPI_STATUSES_IGNORE), "MPI_Waitall");
  done_ = comm_.size() - 1;
#endif
}

}  // namespace matgat
