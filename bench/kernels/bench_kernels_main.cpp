// Standalone Google Benchmark program for the kernels: bench_kernels [--quick] [gbench flags].
#include <benchmark/benchmark.h>

#include <cstring>

#include "bench/kernels/kernel_bench.h"

int main(int argc, char** argv) {
  matgat::KernelBenchOptions o;
  int kept = 1;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--quick") == 0)
      o.quick = true;
    else
      argv[kept++] = argv[i];
  }
  argc = kept;
  matgat::register_kernel_benchmarks(o);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
