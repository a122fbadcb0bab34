// The physical limit of the cheetah env: a plain loop of mj_step on the same compiled model.
#include <chrono>
#include <vector>

#include "core/rng.h"
#include "core/thread_pool.h"
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_model.h"

namespace matgat {
namespace {

// One worker's loop: the env's work without the env (new random ctrl every frame_skip steps,
// a fresh noisy start every episode), timed on its own clock.
double raw_loop(const mjModel* m, int worker, double seconds) {
  using clock = std::chrono::steady_clock;
  cheetah::DataPtr d(mj_makeData(m));
  Rng rng(7, rng_stream(RngDomain::Test, 1000 + worker));
  constexpr int kTable = 4096;
  std::vector<double> ctrl(kTable * cheetah::kAgents);  // (kTable, A) controls replayed in a cycle
  for (auto& c : ctrl) c = 2.0 * rng.uniform_double() - 1.0;
  auto restart = [&] {
    mj_resetData(m, d.get());
    for (int i = 0; i < m->nq; ++i) d->qpos[i] = m->qpos0[i] + 0.1 * (2.0 * rng.uniform_double() - 1.0);
    for (int i = 0; i < m->nv; ++i) d->qvel[i] = 0.1 * rng.normal();
  };
  restart();
  const auto t0 = clock::now();
  int64_t steps = 0, env_steps = 0;
  double elapsed = 0;
  while (elapsed < seconds) {
    for (int k = 0; k < 200; ++k, ++env_steps) {
      if (env_steps % cheetah::kEpisodeLimit == 0) restart();
      const double* c = &ctrl[(env_steps % kTable) * cheetah::kAgents];
      for (int u = 0; u < cheetah::kAgents; ++u) d->ctrl[u] = c[u];
      for (int f = 0; f < cheetah::kFrameSkip; ++f) mj_step(m, d.get());
      steps += cheetah::kFrameSkip;
    }
    elapsed = std::chrono::duration<double>(clock::now() - t0).count();
  }
  return static_cast<double>(steps) / elapsed;
}

}  // namespace

double cheetah_raw_mj_step_rate(ThreadPool& pool, double seconds) {
  const mjModel* m = cheetah::half_cheetah_model();
  std::vector<double> rate(pool.size(), 0.0);  // (workers) mj_step/s of each worker
  auto body = [&](int w) { rate[w] = raw_loop(m, w, seconds); };
  pool.run(FunctionRef<void(int)>(body));
  double total = 0;
  for (double r : rate) total += r;
  return total;
}

}  // namespace matgat
