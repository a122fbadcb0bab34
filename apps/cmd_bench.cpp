// `matgat bench`: the parent of the throughput benchmarks. Each part registers its own
// `matgat bench <part>` under it (apps/cmd_bench_*.cpp).
#include "apps/cli.h"

namespace matgat {
namespace {

void add_bench(CLI::App& root, CommandTable&) {
  CLI::App* cmd = root.add_subcommand("bench", "Throughput benchmarks: kernels, env, model, train (JSON with --json)");
  cmd->require_subcommand(1);
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 30, matgat::add_bench);
