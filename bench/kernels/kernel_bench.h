// The kernel benchmarks, registered with Google Benchmark by one function so the standalone
// program (bench_kernels) and `matgat bench kernels` run the same cases. Every case sets two
// per-iteration counters, "flop" and "byte" (the formulas are in docs/kernels.md), which the
// reporters turn into GFLOP/s, GB/s and a fraction of the measured roofline.
#pragma once

namespace matgat {

struct KernelBenchOptions {
  bool quick = false;       // small shapes only, short minimum time (CI smoke run)
  double min_time = 0.2;    // seconds per case
};

// Registers every case once per process (later calls do nothing).
void register_kernel_benchmarks(const KernelBenchOptions& options);

}  // namespace matgat
