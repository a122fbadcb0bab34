// `matgat bench machine`: the roofline every other bench reports against.
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/thread_pool.h"

namespace matgat {
namespace {

struct MachineArgs {
  int threads = 0;
  double seconds = 1.0;
  bool json = false;
};

void add_bench_machine(CLI::App& bench, CommandTable& table) {
  auto a = std::make_shared<MachineArgs>();
  CLI::App* cmd = bench.add_subcommand("machine", "Measure fp32 FMA peak and memory bandwidth (the roofline)");
  cmd->add_option("--threads", a->threads, "Worker threads (0 = one per core)")->check(CLI::Range(0, 1024));
  cmd->add_option("--seconds", a->seconds, "Time budget")->check(CLI::Range(0.05, 60.0));
  add_bool_flag(*cmd, "json", a->json, "Print JSON");
  table.run[cmd] = [a] {
    ThreadPool pool(a->threads);
    const Roofline r = measure_roofline(pool, a->seconds);
    nlohmann::ordered_json j;
    j["threads"] = pool.size();
    j["simd"] = r.simd;
    j["fma_gflops_1core"] = r.fma_gflops_1core;
    j["fma_gflops_all"] = r.fma_gflops_all;
    j["bf16_gflops_1core"] = r.bf16_gflops_1core;  // 0 without AVX512-BF16
    j["triad_gbs"] = r.triad_gbs;
    j["write_gbs"] = r.write_gbs;
    j["read_gbs_1core"] = r.read_gbs_1core;
    j["l2_read_gbs_1core"] = r.l2_read_gbs_1core;
    j["l2_bytes"] = r.l2_bytes;
    if (a->json) {
      std::printf("%s\n", j.dump(2).c_str());
    } else {
      std::printf("threads %d  simd %s\n", pool.size(), r.simd);
      std::printf("fp32 FMA peak: %.1f GFLOP/s (1 core), %.1f GFLOP/s (all)\n", r.fma_gflops_1core, r.fma_gflops_all);
      if (r.bf16_gflops_1core > 0) std::printf("bf16 multiply-add peak (vdpbf16ps): %.1f GFLOP/s (1 core)\n", r.bf16_gflops_1core);
      std::printf("memory: triad %.1f GB/s, write %.1f GB/s\n", r.triad_gbs, r.write_gbs);
      std::printf("1 core reads: memory %.1f GB/s, L2 (%.0f KiB) %.1f GB/s\n", r.read_gbs_1core, r.l2_bytes / 1024,
                  r.l2_read_gbs_1core);
    }
    return 0;
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 0, matgat::add_bench_machine);
