// The machine's own limits, measured in the same run as every benchmark so each figure can be
// printed as a fraction of them (shared, noisy machines make absolute numbers meaningless).
#pragma once

namespace matgat {

class ThreadPool;

struct Roofline {
  double fma_gflops_1core = 0;  // fp32 FMA peak of one core at the active SIMD level
  double fma_gflops_all = 0;    // the same on every worker of the pool at once
  double bf16_gflops_1core = 0; // bf16 multiply-add peak of one core (vdpbf16ps, AVX512-BF16; 0 without it)
  double triad_gbs = 0;         // STREAM-style triad a = b + s*c, all workers (bytes read + written)
  double write_gbs = 0;         // pure stores, all workers
  double read_gbs_1core = 0;    // reads of two of the triad's arrays on one core (no writes)
  double l2_read_gbs_1core = 0; // reads of a buffer of half the L2 on one core (the cache-aware bound's level)
  double l2_bytes = 0;          // the L2 size the probe sized its buffer from (sysconf, or 512 KiB if unknown)
  const char* simd = "";
};

// Takes about `seconds` in all. Uses the pool's workers for the "all" figures.
Roofline measure_roofline(ThreadPool& pool, double seconds = 1.0);

}  // namespace matgat
