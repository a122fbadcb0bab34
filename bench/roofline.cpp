#include "bench/roofline.h"

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <unistd.h>

#include "core/buffer.h"
#include "core/cpu.h"
#include "core/thread_pool.h"

namespace matgat {

float fma_probe_avx512(int64_t iters);
float fma_probe_avx2(int64_t iters);
float bf16_probe_avx512(int64_t iters);
float read_probe_avx512(const float* a, const float* b, int64_t n, int reps);
float read_probe_avx2(const float* a, const float* b, int64_t n, int reps);

namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// FLOPs per probe iteration: chains x lanes x 2.
double fma_flops_per_iter(SimdLevel s) { return s == SimdLevel::Avx512 ? 16.0 * 16 * 2 : 12.0 * 8 * 2; }

float run_fma(SimdLevel s, int64_t iters) {
  return s == SimdLevel::Avx512 ? fma_probe_avx512(iters) : fma_probe_avx2(iters);
}

// Best of several timed runs of fn() over `workers` threads, in seconds.
template <typename F>
double best_time(ThreadPool& pool, bool all, int reps, F&& fn) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = Clock::now();
    if (all) {
      auto body = [&](int w) { fn(w); };
      pool.run(FunctionRef<void(int)>(body));
    } else {
      fn(0);
    }
    best = std::min(best, seconds_since(t0));
  }
  return best;
}

volatile float g_sink;

// The L2 per core, from the C library (0 where it does not know it).
double l2_cache_bytes() {
  const long b = sysconf(_SC_LEVEL2_CACHE_SIZE);
  return b > 0 ? double(b) : 0.0;
}

float run_read(SimdLevel s, const float* a, const float* b, int64_t n, int reps) {
  return s == SimdLevel::Avx512 ? read_probe_avx512(a, b, n, reps) : read_probe_avx2(a, b, n, reps);
}

// One core's read rate of a[0, n) and b[0, n) in GB/s: reps grown until a run takes seconds / 4,
// then the best of 3 runs.
double measure_read(SimdLevel s, const float* a, const float* b, int64_t n, double seconds) {
  int reps = 1;
  for (;;) {
    const auto t0 = Clock::now();
    g_sink = run_read(s, a, b, n, reps);
    if (seconds_since(t0) > seconds / 4 || reps > (1 << 24)) break;
    reps *= 2;
  }
  double best = 1e30;
  for (int r = 0; r < 3; ++r) {
    const auto t0 = Clock::now();
    g_sink = run_read(s, a, b, n, reps);
    best = std::min(best, seconds_since(t0));
  }
  return 2.0 * reps * double(n) * sizeof(float) / best * 1e-9;
}

// One core's read rate from a buffer of half the L2 (two streams over its halves).
double measure_l2_read(SimdLevel s, double l2_bytes, double seconds) {
  const int64_t n = std::max<int64_t>(1024, int64_t(l2_bytes / 4 / sizeof(float)) / 128 * 128);  // floats per stream
  Buffer<float> buf(static_cast<size_t>(2 * n));
  for (int64_t i = 0; i < 2 * n; ++i) buf[static_cast<size_t>(i)] = 1.0f;
  return measure_read(s, buf.data(), buf.data() + n, n, seconds);
}

}  // namespace

Roofline measure_roofline(ThreadPool& pool, double seconds) {
  Roofline r;
  const SimdLevel s = active_simd() == SimdLevel::Scalar ? SimdLevel::Avx2 : active_simd();
  r.simd = simd_name(s);
  // FMA: size the iteration count so one run takes ~seconds/12.
  int64_t iters = 1 << 16;
  for (;;) {
    const auto t0 = Clock::now();
    g_sink = run_fma(s, iters);
    if (seconds_since(t0) > seconds / 12 || iters > (int64_t{1} << 34)) break;
    iters *= 2;
  }
  const double flops = fma_flops_per_iter(s) * static_cast<double>(iters);
  r.fma_gflops_1core = flops / best_time(pool, false, 3, [&](int) { g_sink = run_fma(s, iters); }) * 1e-9;
  r.fma_gflops_all = pool.size() * flops / best_time(pool, true, 3, [&](int) { g_sink = run_fma(s, iters); }) * 1e-9;
  // bf16: the same iteration count; 16 chains x 16 lanes x 2 products x 2 flop an iteration
  if (avx512_bf16_available())
    r.bf16_gflops_1core = 1024.0 * static_cast<double>(iters) /
                          best_time(pool, false, 3, [&](int) { g_sink = bf16_probe_avx512(iters); }) * 1e-9;

  // Memory: 3 arrays of 32 MiB each, far past the last-level cache, split by worker.
  const size_t n = (size_t{32} << 20) / sizeof(float);
  Buffer<float> a(n), b(n), c(n);
  for (size_t i = 0; i < n; ++i) b[i] = 1.0f, c[i] = 2.0f;
  const int W = pool.size();
  const double triad = best_time(pool, true, 5, [&](int w) {
    const auto [lo, hi] = static_chunk(static_cast<int64_t>(n), W, w);
    float* pa = a.data();
    const float* pb = b.data();
    const float* pc = c.data();
    for (int64_t i = lo; i < hi; ++i) pa[i] = pb[i] + 3.0f * pc[i];
  });
  r.triad_gbs = 3.0 * n * sizeof(float) / triad * 1e-9;
  // Pure stores into 256 MiB: one 32 MiB array fits a Zen 5 CCD's 32 MiB L3, and its memset read
  // 234 GB/s there (session 21; 42-43 GB/s from memory, as bench env's streaming probe reads)
  const size_t nw = (size_t{256} << 20) / sizeof(float);
  Buffer<float> wbuf(nw);
  const double write = best_time(pool, true, 5, [&](int w) {
    const auto [lo, hi] = static_chunk(static_cast<int64_t>(nw), W, w);
    std::memset(wbuf.data() + lo, w + 1, static_cast<size_t>(hi - lo) * sizeof(float));
  });
  r.write_gbs = 1.0 * nw * sizeof(float) / write * 1e-9;
  const double l2 = l2_cache_bytes();
  r.l2_bytes = l2 > 0 ? l2 : 512.0 * 1024;
  r.l2_read_gbs_1core = measure_l2_read(s, r.l2_bytes, seconds / 8);
  r.read_gbs_1core = measure_read(s, b.data(), c.data(), static_cast<int64_t>(n) / 128 * 128, seconds / 8);
  g_sink = a[n / 2];
  return r;
}

}  // namespace matgat
