# Kernel benchmarks: the cases as a library (also linked by `matgat bench kernels`) and the
# standalone Google Benchmark program.
matgat_library(matgat_bench_kernels
  SOURCES kernel_bench.cpp
  DEPS matgat_kernels matgat_kernels_oracle benchmark::benchmark)
target_compile_definitions(matgat_bench_kernels PUBLIC MATGAT_HAVE_KERNEL_BENCH=1)
matgat_benchmark(bench_kernels SOURCES bench_kernels_main.cpp DEPS matgat_bench_kernels)
