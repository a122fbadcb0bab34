// `matgat bench kernels [--json] [--quick] [--filter REGEX]`: the kernel benchmarks (Google
// Benchmark underneath, bench/kernels/kernel_bench.cpp), each line as GFLOP/s, GB/s and a fraction
// of the roofline measured in the same run on one core, plus the ratios: fused GAT vs
// GraphBLAS and vs dense attention on the same graphs.
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "apps/cli.h"

#ifdef MATGAT_HAVE_KERNEL_BENCH
#include <benchmark/benchmark.h>

#include <algorithm>
#include <map>
#include <vector>

#include "bench/kernels/kernel_bench.h"
#include "bench/roofline.h"
#include "core/cpu.h"
#include "core/thread_pool.h"
#endif

namespace matgat {
namespace {

struct KernelBenchArgs {
  bool json = false;
  bool quick = false;
  double min_time = 0.2;
  std::string filter = ".";
};

#ifdef MATGAT_HAVE_KERNEL_BENCH

struct Line {
  std::string name;
  double seconds = 0, flop = 0, byte = 0, nnz = 0;
};

// Collects the iteration runs Google Benchmark reports.
class Collector : public benchmark::BenchmarkReporter {
 public:
  std::vector<Line> lines;
  bool ReportContext(const Context&) override { return true; }
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& r : runs) {
      if (r.error_occurred || r.run_type != Run::RT_Iteration || r.iterations == 0) continue;
      Line l;
      l.name = r.benchmark_name();
      l.name = l.name.substr(0, l.name.find("/min_time:"));  // drop Google Benchmark's suffix
      l.seconds = r.real_accumulated_time / double(r.iterations);
      auto get = [&](const char* k) { auto it = r.counters.find(k); return it == r.counters.end() ? 0.0 : double(it->second); };
      l.flop = get("flop"), l.byte = get("byte"), l.nnz = get("nnz");
      lines.push_back(l);
      std::fprintf(stderr, "  %-58s %10.1f us\n", l.name.c_str(), l.seconds * 1e6);
    }
  }
};

// "gat_fused_fwd_bwd/E32/A27/H1/sight" -> "/E32/A27/H1/sight" when it starts with prefix
bool shape_of(const std::string& name, const std::string& prefix, std::string& shape) {
  if (name.rfind(prefix, 0) != 0) return false;
  shape = name.substr(prefix.size());
  return true;
}

int run_kernel_bench(const KernelBenchArgs& a) {
  ThreadPool one(1);
  std::fprintf(stderr, "measuring the roofline (1 core)...\n");
  const Roofline roof = measure_roofline(one, 1.0);
  KernelBenchOptions o;
  o.quick = a.quick;
  o.min_time = a.min_time;
  register_kernel_benchmarks(o);
  int argc = 1;
  char arg0[] = "matgat";
  char* argv[] = {arg0, nullptr};
  benchmark::Initialize(&argc, argv);
  Collector collect;
  benchmark::RunSpecifiedBenchmarks(&collect, a.filter);

  nlohmann::ordered_json j;
  j["simd"] = simd_name(active_simd());
  j["cpu"] = cpu_model_name();
  j["threads"] = 1;
  j["roofline"] = {{"fma_gflops_1core", roof.fma_gflops_1core}, {"triad_gbs_1core", roof.triad_gbs}, {"simd", roof.simd}};
  nlohmann::ordered_json ks = nlohmann::ordered_json::array();
  std::map<std::string, double> fused, graphblas, dense, fast, reference;
  for (const Line& l : collect.lines) {
    const double gflops = l.flop / l.seconds * 1e-9, gbs = l.byte / l.seconds * 1e-9;
    // roofline bound: the slower of compute at peak and traffic at stream bandwidth
    const double bound = std::max(l.flop / (roof.fma_gflops_1core * 1e9), l.byte / (roof.triad_gbs * 1e9));
    nlohmann::ordered_json k;
    k["name"] = l.name;
    k["us"] = l.seconds * 1e6;
    k["gflops"] = gflops;
    k["gbs"] = gbs;
    k["frac_fma_peak"] = gflops / roof.fma_gflops_1core;
    k["frac_roofline"] = bound / l.seconds;
    if (l.nnz > 0) k["nnz"] = l.nnz;
    ks.push_back(k);
    std::string shape;
    if (shape_of(l.name, "gat_fused_fwd_bwd", shape)) fused[shape] = l.seconds;
    if (shape_of(l.name, "gat_graphblas_fwd_bwd", shape)) graphblas[shape] = l.seconds;
    if (shape_of(l.name, "gat_dense_attention_fwd_bwd", shape)) dense[shape] = l.seconds;
    // "<kernel>_ref/<shape>" is the plain reference of "<kernel>/<shape>", timed in the same run
    const size_t slash = l.name.find('/');
    const std::string kernel = l.name.substr(0, slash), rest = slash == std::string::npos ? "" : l.name.substr(slash);
    if (kernel.size() > 4 && kernel.compare(kernel.size() - 4, 4, "_ref") == 0)
      reference[kernel.substr(0, kernel.size() - 4) + rest] = l.seconds;
    else
      fast[l.name] = l.seconds;
  }
  j["kernels"] = ks;
  nlohmann::ordered_json ratios = nlohmann::ordered_json::array();
  for (const auto& [shape, t] : fused) {
    nlohmann::ordered_json r;
    r["shape"] = shape;
    if (graphblas.count(shape)) r["fused_speedup_vs_graphblas"] = graphblas[shape] / t;
    if (dense.count(shape)) r["fused_speedup_vs_dense_attention"] = dense[shape] / t;
    ratios.push_back(r);
  }
  j["gat_ratios"] = ratios;
  nlohmann::ordered_json speedups = nlohmann::ordered_json::array();
  for (const auto& [name, t] : reference)
    if (fast.count(name)) speedups.push_back({{"name", name}, {"speedup_vs_reference", t / fast[name]}});
  j["simd_speedups"] = speedups;

  if (a.json) {
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  std::printf("simd %s, 1 thread; roofline: FMA %.1f GFLOP/s, triad %.1f GB/s\n", simd_name(active_simd()),
              roof.fma_gflops_1core, roof.triad_gbs);
  std::printf("%-58s %10s %8s %8s %7s %7s\n", "kernel", "us", "GFLOP/s", "GB/s", "%peak", "%roof");
  for (const auto& k : ks)
    std::printf("%-58s %10.1f %8.2f %8.2f %6.1f%% %6.1f%%\n", k["name"].get<std::string>().c_str(), k["us"].get<double>(),
                k["gflops"].get<double>(), k["gbs"].get<double>(), 100 * k["frac_fma_peak"].get<double>(),
                100 * k["frac_roofline"].get<double>());
  std::printf("\n%-32s %14s %14s\n", "GAT shape", "x GraphBLAS", "x dense attn");
  for (const auto& r : ratios)
    std::printf("%-32s %14.2f %14.2f\n", r["shape"].get<std::string>().c_str(),
                r.contains("fused_speedup_vs_graphblas") ? r["fused_speedup_vs_graphblas"].get<double>() : 0.0,
                r.contains("fused_speedup_vs_dense_attention") ? r["fused_speedup_vs_dense_attention"].get<double>() : 0.0);
  std::printf("\n%-58s %14s\n", "SIMD kernel", "x reference");
  for (const auto& r : speedups)
    std::printf("%-58s %14.2f\n", r["name"].get<std::string>().c_str(), r["speedup_vs_reference"].get<double>());
  return 0;
}
#endif

void add_bench_kernels(CLI::App& bench, CommandTable& table) {
  auto a = std::make_shared<KernelBenchArgs>();
  CLI::App* cmd = bench.add_subcommand("kernels", "Kernel GFLOP/s and GB/s against the measured roofline (1 core)");
  add_bool_flag(*cmd, "json", a->json, "Print JSON");
  add_bool_flag(*cmd, "quick", a->quick, "Small shapes only, short runs (smoke test)");
  cmd->add_option("--min-time", a->min_time, "Seconds per case")->check(CLI::Range(0.01, 10.0));
  cmd->add_option("--filter", a->filter, "Regex over case names (Google Benchmark --benchmark_filter)");
  table.run[cmd] = [a] {
#ifdef MATGAT_HAVE_KERNEL_BENCH
    return run_kernel_bench(*a);
#else
    return not_built_yet("bench kernels", "3 (configure with MATGAT_BUILD_BENCH=ON)");
#endif
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 10, matgat::add_bench_kernels);
