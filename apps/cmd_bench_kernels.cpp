// `matgat bench kernels [--json] [--quick] [--filter REGEX]`: the kernel benchmarks (Google
// Benchmark underneath, bench/kernels/kernel_bench.cpp), each line as GFLOP/s, GB/s and a fraction
// of the roofline measured in the same run on one core, plus the ratios: fused GAT vs
// GraphBLAS and vs dense attention on the same graphs.
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "apps/cli.h"
#include "core/error.h"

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
  double reread = 0, reread_set = 0;  // bytes a kernel's contract reads again (decode's prefixes), and their set
  bool bf16 = false;                  // multiplies bf16 pairs (vdpbf16ps): held to the bf16 peak, not the fp32 FMA's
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
      l.flop = get("flop"), l.byte = get("byte"), l.nnz = get("nnz"), l.reread = get("reread_byte"),
      l.reread_set = get("reread_set_byte");
      l.bf16 = get("bf16") != 0;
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

// The compute peak a line is held to: the bf16 multiply-add's for the bf16 kernels, else the fp32 FMA's.
double peak_gflops(const Line& l, const Roofline& roof) {
  return l.bf16 ? roof.bf16_gflops_1core : roof.fma_gflops_1core;
}

// Roofline bound with compulsory traffic only: the slower of compute at peak and bytes at triad.
double compulsory_bound(const Line& l, const Roofline& roof) {
  return std::max(l.flop / (peak_gflops(l, roof) * 1e9), l.byte / (roof.triad_gbs * 1e9));
}

// Cache-aware bound: also the re-read bytes, at the L2's read rate when the set they come from fits
// in the L2, else at memory's (they stream from it again; the faster of triad and pure reads).
double cache_aware_bound(const Line& l, const Roofline& roof) {
  const double memory_gbs = std::max(roof.triad_gbs, roof.read_gbs_1core);
  const double level_gbs = l.reread_set <= roof.l2_bytes ? roof.l2_read_gbs_1core : memory_gbs;
  return std::max(compulsory_bound(l, roof), l.reread / (level_gbs * 1e9));
}

// The faster of two probes in each figure: the bound the kernels are held to is the better of the
// host's states seen before and after them (a shared host moves between states within minutes,
// so one probe in a slow state would make every memory-bound line read high).
Roofline best_of(const Roofline& a, const Roofline& b) {
  Roofline r = a;
  r.fma_gflops_1core = std::max(a.fma_gflops_1core, b.fma_gflops_1core);
  r.fma_gflops_all = std::max(a.fma_gflops_all, b.fma_gflops_all);
  r.bf16_gflops_1core = std::max(a.bf16_gflops_1core, b.bf16_gflops_1core);
  r.triad_gbs = std::max(a.triad_gbs, b.triad_gbs);
  r.write_gbs = std::max(a.write_gbs, b.write_gbs);
  r.read_gbs_1core = std::max(a.read_gbs_1core, b.read_gbs_1core);
  r.l2_read_gbs_1core = std::max(a.l2_read_gbs_1core, b.l2_read_gbs_1core);
  return r;
}

nlohmann::ordered_json probe_json(const Roofline& p) {
  return {{"fma_gflops_1core", p.fma_gflops_1core},
          {"bf16_gflops_1core", p.bf16_gflops_1core},
          {"triad_gbs_1core", p.triad_gbs},
          {"read_gbs_1core", p.read_gbs_1core},
          {"l2_read_gbs_1core", p.l2_read_gbs_1core}};
}

int run_kernel_bench(const KernelBenchArgs& a) {
  KernelBenchOptions o;
  o.quick = a.quick;
  o.min_time = a.min_time;
  register_kernel_benchmarks(o);
  int argc = 1;
  char arg0[] = "matgat";
  char* argv[] = {arg0, nullptr};
  benchmark::Initialize(&argc, argv);
  ThreadPool one(1);
  std::fprintf(stderr, "measuring the roofline (1 core), before the kernels...\n");
  const Roofline before = measure_roofline(one, 1.0);
  Collector collect;
  if (benchmark::RunSpecifiedBenchmarks(&collect, a.filter) == 0)
    throw_config_error("filter", "'" + a.filter + "'", "a regex matching at least one kernel benchmark name");
  std::fprintf(stderr, "measuring the roofline (1 core), after the kernels...\n");
  const Roofline after = measure_roofline(one, 1.0);
  const Roofline roof = best_of(before, after);

  nlohmann::ordered_json j;
  j["simd"] = simd_name(active_simd());
  j["cpu"] = cpu_model_name();
  j["threads"] = 1;
  j["roofline"] = {{"fma_gflops_1core", roof.fma_gflops_1core},
                   {"bf16_gflops_1core", roof.bf16_gflops_1core},
                   {"triad_gbs_1core", roof.triad_gbs},
                   {"read_gbs_1core", roof.read_gbs_1core},
                   {"l2_read_gbs_1core", roof.l2_read_gbs_1core},
                   {"l2_bytes", roof.l2_bytes},
                   {"simd", roof.simd},
                   {"probes", {probe_json(before), probe_json(after)}}};
  nlohmann::ordered_json ks = nlohmann::ordered_json::array();
  std::map<std::string, double> fused, graphblas, dense, fast, reference;
  for (const Line& l : collect.lines) {
    const double gflops = l.flop / l.seconds * 1e-9, gbs = l.byte / l.seconds * 1e-9;
    const double bound = cache_aware_bound(l, roof);
    nlohmann::ordered_json k;
    k["name"] = l.name;
    k["us"] = l.seconds * 1e6;
    k["gflops"] = gflops;
    k["gbs"] = gbs;
    k["frac_fma_peak"] = gflops / peak_gflops(l, roof);  // of the bf16 peak for a bf16 line
    k["peak"] = l.bf16 ? "bf16" : "fp32";
    k["frac_roofline"] = bound / l.seconds;
    if (l.reread > 0) {
      k["reread_byte"] = l.reread;
      k["frac_roofline_compulsory"] = compulsory_bound(l, roof) / l.seconds;
    }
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
  std::printf("simd %s, 1 thread; roofline (the better of a probe before and one after the kernels): FMA %.1f GFLOP/s "
              "(%.1f / %.1f), triad %.1f GB/s (%.1f / %.1f), read %.1f GB/s, L2 read %.1f GB/s\n",
              simd_name(active_simd()), roof.fma_gflops_1core, before.fma_gflops_1core, after.fma_gflops_1core,
              roof.triad_gbs, before.triad_gbs, after.triad_gbs, roof.read_gbs_1core, roof.l2_read_gbs_1core);
  if (roof.bf16_gflops_1core > 0)
    std::printf("bf16 multiply-add peak (vdpbf16ps) %.1f GFLOP/s: the _bf16 lines' %%peak and %%roof are of it\n",
                roof.bf16_gflops_1core);
  std::printf("%-58s %10s %8s %8s %7s %7s %7s\n", "kernel", "us", "GFLOP/s", "GB/s", "%peak", "%roof", "%comp");
  for (const auto& k : ks) {
    char comp[16] = "      -";
    if (k.contains("frac_roofline_compulsory"))
      std::snprintf(comp, sizeof comp, "%6.1f%%", 100 * k["frac_roofline_compulsory"].get<double>());
    std::printf("%-58s %10.1f %8.2f %8.2f %6.1f%% %6.1f%% %s\n", k["name"].get<std::string>().c_str(),
                k["us"].get<double>(), k["gflops"].get<double>(), k["gbs"].get<double>(),
                100 * k["frac_fma_peak"].get<double>(), 100 * k["frac_roofline"].get<double>(), comp);
  }
  std::printf("(%%roof: where a kernel's contract re-reads data (decode's prefixes), also those bytes at the L2's\n"
              " or memory's read rate; %%comp: compulsory bytes only, shown where the two differ)\n");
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
