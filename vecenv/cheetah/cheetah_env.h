// Multi-agent MuJoCo half-cheetah 6x1 behind the batched env interface (spec §8, §9.1, §10.2;
// docs/cheetah.md). E mjData share one const mjModel and are stepped by the thread pool.
#pragma once

#include <memory>

#include "vecenv/vecenv.h"

namespace matgat {

class ThreadPool;

// Builds the cheetah env (opts.id == "cheetah"); options in opts.kv, see docs/cheetah.md.
std::unique_ptr<VecEnv> make_cheetah_env(const EnvOptions& opts, ThreadPool* pool);

// The physical limit: a plain loop of mj_step on the same compiled model, one mjData per worker
// of `pool`, for about `seconds`; returns total mj_step calls per second over the pool.
double cheetah_raw_mj_step_rate(ThreadPool& pool, double seconds);

}  // namespace matgat
