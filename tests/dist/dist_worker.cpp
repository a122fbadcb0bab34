// A small program run under mpirun by the dist tests: exercises the process group the way the
// trainer does (allreduce per minibatch, agreement on stop at update boundaries, watchdog).
//   dist_worker allreduce          every rank checks the mean of rank-dependent buffers
//   dist_worker stop               loops "updates" until a SIGTERM reaches any rank; all ranks
//                                  must stop at the same update (printed by each rank)
//   dist_worker die                rank 1 kills itself with SIGKILL mid-run; the job must end
//   dist_worker hang               rank 1 hangs in phase 'rollout'; the watchdog must end the job
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>
#include <vector>

#include "train/dist/comm.h"

using namespace matgat;

namespace {

int run_allreduce(Communicator& c) {
  // Sizes around the model's gradient size, with a remainder.
  for (size_t n : {size_t{1}, size_t{1000}, size_t{81610}, size_t{165877}}) {
    std::vector<float> g(n);
    for (size_t i = 0; i < n; ++i) g[i] = static_cast<float>(c.rank() + 1) * 0.25f + static_cast<float>(i % 7);
    c.allreduce_mean(g.data(), n);
    // mean over ranks r of (r+1)/4 = (size+1)/8
    const float want_base = static_cast<float>(c.size() + 1) * 0.125f;
    for (size_t i = 0; i < n; ++i) {
      const float want = want_base + static_cast<float>(i % 7);
      if (std::fabs(g[i] - want) > 1e-5f * std::fabs(want) + 1e-6f) {
        std::fprintf(stderr, "rank %d: element %zu of %zu = %.8g, expected %.8g\n", c.rank(), i, n, g[i], want);
        return 1;
      }
    }
  }
  std::vector<double> stats = {1.0 * c.rank(), 2.0};
  c.allreduce_sum(stats.data(), stats.size());
  const double want0 = c.size() * (c.size() - 1) / 2.0;
  if (stats[0] != want0 || stats[1] != 2.0 * c.size()) {
    std::fprintf(stderr, "rank %d: stats sum wrong\n", c.rank());
    return 1;
  }
  if (c.any(c.rank() == c.size() - 1) != true || c.any(false) != false) return 1;
  std::printf("rank %d/%d: allreduce ok\n", c.rank(), c.size());
  return 0;
}

int run_stop(Communicator& c) {
  install_stop_signal_handlers();
  std::vector<float> g(4096, 1.0f);
  std::printf("rank %d ready\n", c.rank());
  std::fflush(stdout);
  for (int update = 0; update < 1000000; ++update) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20 + 10 * c.rank()));  // uneven ranks
    c.allreduce_mean(g.data(), g.size());
    if (c.any(stop_requested())) {
      std::printf("rank %d stopped at update %d\n", c.rank(), update);
      std::fflush(stdout);
      return 0;
    }
  }
  return 1;
}

int run_die(Communicator& c) {
  std::vector<float> g(1024, 1.0f);
  for (int update = 0;; ++update) {
    if (c.rank() == 1 && update == 5) ::raise(SIGKILL);
    c.allreduce_mean(g.data(), g.size());
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

int run_hang(Communicator& c) {
  // The hung rank's own watchdog fires first; the waiting rank's is slower, so the job's one line
  // names the rank that hangs (in production every rank runs the same timeout and whichever fires
  // first ends the job, naming itself and its phase).
  Watchdog dog(c, c.rank() == 1 ? 1.0 : 20.0);
  std::vector<float> g(16, 1.0f);
  for (int update = 0;; ++update) {
    dog.enter("rollout");
    if (c.rank() == 1 && update == 3) std::this_thread::sleep_for(std::chrono::hours(1));
    dog.enter("allreduce");
    c.allreduce_mean(g.data(), g.size());
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: dist_worker allreduce|stop|die|hang\n");
    return 2;
  }
  Communicator& c = Communicator::world();
  const char* mode = argv[1];
  if (!std::strcmp(mode, "allreduce")) return run_allreduce(c);
  if (!std::strcmp(mode, "stop")) return run_stop(c);
  if (!std::strcmp(mode, "die")) return run_die(c);
  if (!std::strcmp(mode, "hang")) return run_hang(c);
  std::fprintf(stderr, "dist_worker: unknown mode '%s'\n", mode);
  return 2;
}
