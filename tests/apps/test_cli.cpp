// The command line as a user runs it: `matgat bench env`, `bench machine`, `bench kernels` and
// `matgat info` print what they promise,
// and bad input gives a one-line error and a non-zero exit before anything is measured.
#include <gtest/gtest.h>

#include <algorithm>

#include <nlohmann/json.hpp>
#include <string>

#include "tests/support/run_command.h"

namespace matgat {
namespace {

using test::run_command;

const std::string kBin = MATGAT_BIN;

nlohmann::json run_json(const std::string& args) {
  const auto r = run_command(kBin + " " + args);
  EXPECT_EQ(r.exit_code, 0) << args << "\n" << r.output;
  return nlohmann::json::parse(r.output);
}

#if MATGAT_HAVE_CHEETAH_TESTS
TEST(BenchEnvCli, CheetahReportsItsRatiosFromInterleavedRounds) {
  const auto j = run_json("bench env --env cheetah --envs 2 --threads 1,2 --seconds 0.05 --steps 4 --json");
  ASSERT_EQ(j["results"].size(), 2u);
  for (const auto& r : j["results"]) {
    EXPECT_EQ(r["env"], "cheetah");
    EXPECT_EQ(r["envs"], 2);
    EXPECT_GT(r["env_steps_per_s"].get<double>(), 0);
    EXPECT_EQ(r["agent_steps_per_s"].get<double>(), 6 * r["env_steps_per_s"].get<double>());
    EXPECT_GT(r["raw_mj_step_per_s"].get<double>(), 0);
    EXPECT_GE(r["rounds"].get<int>(), 1);
    // env steps x frame_skip over mj_step/s: a real ratio, not a placeholder
    EXPECT_GT(r["env_vs_raw_mj_step"].get<double>(), 0.01);
    EXPECT_LT(r["env_vs_raw_mj_step"].get<double>(), 100.0);
  }
  EXPECT_EQ(j["results"][0]["threads"], 1);
  EXPECT_EQ(j["results"][1]["threads"], 2);
  EXPECT_EQ(j["results"][0]["ratio_to_first_thread_count"], 1.0);
  EXPECT_GT(j["results"][1]["ratio_to_first_thread_count"].get<double>(), 0);
  EXPECT_EQ(j["results"][0]["rounds"], j["results"][1]["rounds"]);  // measured in the same rounds
}

TEST(BenchEnvCli, TextTableHasOneRowPerPointAndTheBandwidthLine) {
  const auto r = run_command(kBin + " bench env --env cheetah --envs 2,3 --threads 1 --seconds 0.02 --steps 2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  size_t rows = 0;
  for (size_t p = 0; (p = r.output.find("\ncheetah ", p)) != std::string::npos; ++p) ++rows;
  EXPECT_EQ(rows, 2u) << r.output;
  EXPECT_NE(r.output.find("medians over the rounds"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("machine write bandwidth"), std::string::npos) << r.output;
}
#endif

#if MATGAT_HAVE_COMBAT_TESTS
TEST(BenchEnvCli, CombatPointReportsThroughputAndEmbreeShare) {
  const auto j = run_json("bench env --map 3m --obs dense --envs 8 --threads 1 --seconds 0.02 --steps 4 --json");
  ASSERT_EQ(j["results"].size(), 1u);
  const auto& r = j["results"][0];
  EXPECT_EQ(r["env"], "smac:3m");
  EXPECT_EQ(r["obs_form"], "dense");
  EXPECT_EQ(r["obs_dim"], 64);  // MAT's layout for 3m
  EXPECT_GT(r["env_steps_per_s"].get<double>(), 0);
  EXPECT_GE(r["embree_share_of_step"].get<double>(), 0);
  EXPECT_GT(j["machine"]["write_gbs"].get<double>(), 0);
  // the write-bandwidth ceiling: 3 x 64 obs + 48 state floats per env step
  EXPECT_EQ(r["obs_state_bytes_per_env_step"].get<double>(), (3 * 64 + 48) * 4.0);
  const double wr = r["write_gbs_at_threads"].get<double>(), ceiling = r["write_ceiling_env_steps_per_s"].get<double>();
  EXPECT_GT(wr, 0);
  EXPECT_NEAR(ceiling, wr * 1e9 / 960.0, 1e-6 * ceiling);
  EXPECT_NEAR(r["fraction_of_write_ceiling"].get<double>(), r["env_steps_per_s"].get<double>() / ceiling, 1e-9);
  // every output's bytes: obs + state, at least the avail masks (3 x 9 bytes) beside them, and the
  // ceiling's probe pass with cold translations reported apart
  const double all = r["all_output_bytes_per_env_step"].get<double>();
  EXPECT_GE(all, 960.0 + 3 * 9);
  EXPECT_LT(all, 2 * 960.0);
  EXPECT_GT(r["write_gbs_cold_at_threads"].get<double>(), 0);
  // the cache probe beside each slice: a store rate, and the first thread count is its own baseline
  EXPECT_GT(r["cache_store_gbs_at_threads"].get<double>(), 0);
  EXPECT_EQ(r["cache_probe_ratio_to_first_thread_count"].get<double>(), 1.0);
}

// The rows form (--obs rows): B/step counts the state, the A + 1 row offsets and 8 bytes per
// nonzero written. --obs auto takes it where it pays (27m_vs_30m), not on 3m.
TEST(BenchEnvCli, CombatRowsFormCountsTheBytesItWrites) {
  const auto j = run_json("bench env --map 3m --obs rows --envs 8 --threads 1 --seconds 0.02 --steps 4 --json");
  const auto& r = j["results"][0];
  EXPECT_EQ(r["obs_form"], "rows");
  const double nz = r["obs_nonzeros_per_env_step"].get<double>();
  EXPECT_GT(nz, 0);
  EXPECT_LE(nz, 3 * r["obs_row_nnz"].get<double>());
  const double bytes = 48 * 4.0 + 4 * 4.0 + 8 * nz;
  EXPECT_NEAR(r["obs_state_bytes_per_env_step"].get<double>(), bytes, 1e-9 * bytes);
  EXPECT_NE(run_command(kBin + " bench env --env cheetah --obs rows --envs 2 2>&1").output.find("writes dense observations only"), std::string::npos);
  const auto a = run_json("bench env --map 3m,27m_vs_30m --envs 4 --threads 1 --seconds 0.02 --steps 4 --json");
  ASSERT_EQ(a["results"].size(), 2u);
  EXPECT_EQ(a["results"][0]["obs_form"], "dense");
  EXPECT_EQ(a["results"][1]["obs_form"], "rows");
}

// bench model's update batch takes the obs in the form the trainer's minibatch holds for the map
// (auto: rows at 27m_vs_30m, dense at 3m), or the form asked for; a map without a MAT figure has
// no ratio to it
TEST(BenchModelCli, UpdateTakesTheTrainersObsForm) {
  const auto a = run_json("bench model --map 27m_vs_30m,3m,MMM2 --model mat --envs 2 --steps 2 --seconds 0.01 --json");
  ASSERT_EQ(a["results"].size(), 3u);
  EXPECT_EQ(a["results"][0]["update_obs_form"], "rows");
  EXPECT_EQ(a["results"][1]["update_obs_form"], "dense");
  EXPECT_FALSE(a["results"][2].contains("update_x_mat"));
  for (const auto& r : a["results"]) EXPECT_GT(r["update_samples_per_s"].get<double>(), 0);
  const auto d = run_json("bench model --map 27m_vs_30m --model mat --envs 2 --steps 2 --seconds 0.01 --obs-form dense --json");
  EXPECT_EQ(d["results"][0]["update_obs_form"], "dense");
}

TEST(BenchEnvCli, UnknownMapFailsBeforeMeasuringAndNamesTheClosest) {
  const auto r = run_command(kBin + " bench env --map 3mm --envs 4 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("unknown map '3mm'; did you mean '3m'?"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("env_steps/s"), std::string::npos) << "printed a table header first:\n" << r.output;
}

TEST(InfoCli, MapSpecAsJson) {
  const auto j = run_json("info --env smac:27m_vs_30m --json");
  EXPECT_EQ(j["agents"], 27);
  EXPECT_EQ(j["action_dim"], 36);  // 6 + 30 enemies (SMAC)
  EXPECT_EQ(j["episode_limit"], 180);
  // describe()'s values keep their type: counts as numbers, text as strings
  EXPECT_EQ(j["obs_row_nnz"], 314);
  EXPECT_EQ(j["n_enemies"], 30);
  EXPECT_EQ(j["map_size"], "32x32");
  EXPECT_EQ(j["allies"], "27 marine");
}
#endif

TEST(BenchMachineCli, ReportsTheReadRatesOfTheCacheAwareBound) {
  const auto j = run_json("bench machine --threads 1 --seconds 0.1 --json");
  for (const char* k : {"fma_gflops_1core", "triad_gbs", "write_gbs", "read_gbs_1core", "l2_read_gbs_1core", "l2_bytes"})
    EXPECT_GT(j[k].get<double>(), 0) << k;
}

#if MATGAT_HAVE_KERNEL_BENCH_TESTS
// Decode's per-step contract re-reads each sample's prefix: its line counts those bytes as well as
// the compulsory ones and reports the fraction of both bounds; a kernel without re-reads has one.
TEST(BenchKernelsCli, DecodeCountsItsPrefixRereads) {
  const auto j = run_json(
      "bench kernels --quick --min-time 0.01 --json --filter 'attention_(decode_all|causal_fwd_bwd)/B32/L27/H1'");
  ASSERT_EQ(j["kernels"].size(), 2u) << j.dump(1);
  EXPECT_GT(j["roofline"]["l2_read_gbs_1core"].get<double>(), 0);
  for (const auto& k : j["kernels"]) {
    const std::string name = k["name"];
    if (name.find("decode_all") != std::string::npos) {
      // B32 L27 C64: k and v rows 0..i at step i (378 rows per sample in all), plus q in and out per step
      EXPECT_EQ(k["reread_byte"].get<double>(), 4.0 * 32 * 64 * 2 * 378 + 8.0 * 32 * 64 * 27);
      EXPECT_GE(k["frac_roofline"].get<double>(), k["frac_roofline_compulsory"].get<double>());
    } else {
      EXPECT_FALSE(k.contains("reread_byte")) << name;
      EXPECT_FALSE(k.contains("frac_roofline_compulsory")) << name;
    }
  }
}

// The roofline the lines are held to is the better of a probe before and one after the kernels,
// figure by figure, and both probes are in the JSON.
TEST(BenchKernelsCli, BoundIsTheBetterOfTheTwoProbes) {
  const auto j = run_json("bench kernels --quick --min-time 0.01 --json --filter 'csr_from_adjacency'");
  const auto& roof = j["roofline"];
  ASSERT_EQ(roof["probes"].size(), 2u) << roof.dump(1);
  for (const char* k : {"fma_gflops_1core", "triad_gbs_1core", "read_gbs_1core", "l2_read_gbs_1core"}) {
    const double a = roof["probes"][0][k].get<double>(), b = roof["probes"][1][k].get<double>();
    EXPECT_GT(std::min(a, b), 0) << k;
    EXPECT_EQ(roof[k].get<double>(), std::max(a, b)) << k;
  }
}

// A bf16 line is held to the bf16 multiply-add peak (vdpbf16ps), measured in the same probes; an
// fp32 line beside it to the fp32 FMA peak.
TEST(BenchKernelsCli, Bf16LinesAreHeldToTheBf16Peak) {
  const auto j = run_json("bench kernels --quick --min-time 0.01 --json --filter 'linear_forward(_bf16)?/M864/K64/N64'");
  const auto& roof = j["roofline"];
  const double fp32 = roof["fma_gflops_1core"].get<double>(), bf16 = roof["bf16_gflops_1core"].get<double>();
  if (bf16 == 0) {  // no AVX512-BF16 (or MATGAT_SIMD below avx512): no bf16 line either
    EXPECT_EQ(j["kernels"].size(), 1u) << j.dump(1);
    GTEST_SKIP() << "no AVX512-BF16 here";
  }
  EXPECT_GT(bf16, fp32) << roof.dump(1);
  for (const auto& p : roof["probes"]) EXPECT_GT(p["bf16_gflops_1core"].get<double>(), 0) << p.dump();
  ASSERT_EQ(j["kernels"].size(), 2u) << j.dump(1);
  for (const auto& k : j["kernels"]) {
    const bool is_bf16 = k["name"].get<std::string>().find("_bf16") != std::string::npos;
    EXPECT_EQ(k["peak"], is_bf16 ? "bf16" : "fp32");
    EXPECT_NEAR(k["frac_fma_peak"].get<double>(), k["gflops"].get<double>() / (is_bf16 ? bf16 : fp32), 1e-9);
  }
}

TEST(BenchKernelsCli, FilterMatchingNothingNamesTheKey) {
  const auto r = run_command(kBin + " bench kernels --quick --filter 'no_such_kernel' 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("config key 'filter': got 'no_such_kernel'"), std::string::npos) << r.output;
}
#endif

#if MATGAT_HAVE_COMBAT_TESTS
// --update-precision (train, bench model, bench train): fp32 or bf16, bf16 only where the CPU has
// AVX512-BF16 (the tests of bf16 runs skip elsewhere); a bad value, or bf16 under MATGAT_SIMD=avx2,
// is a one-line error naming the key, before any run directory is made.
bool bf16_runs() {
  const auto r = run_command(kBin + " train --env smac:3m --update-precision bf16 --print-config 2>&1");
  return r.exit_code == 0;
}

size_t lines_of(const std::string& s) { return static_cast<size_t>(std::count(s.begin(), s.end(), '\n')); }

TEST(UpdatePrecisionCli, TrainTakesBf16IntoItsConfig) {
  const auto f = run_json("train --env smac:3m --print-config");
  EXPECT_EQ(f["update-precision"], "fp32");
  if (!bf16_runs()) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  const auto j = run_json("train --env smac:3m --update-precision bf16 --print-config");
  EXPECT_EQ(j["update-precision"], "bf16");
  // a short run writes it into the run's config.json
  const std::string dir = testing::TempDir() + "bf16_run";
  run_command("rm -rf " + dir);
  const auto r = run_command(kBin + " train --env smac:3m --update-precision bf16 --steps 64 --envs 2 --rollout 16 " +
                             "--eval-episodes 0 --no-progress --threads 1 --run-dir " + dir + " 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto c = run_command("cat " + dir + "/config.json");
  EXPECT_NE(c.output.find("\"update-precision\": \"bf16\""), std::string::npos) << c.output;
  // and it resumes in fp32 (the flag is taken with --resume, not ignored)
  const auto r2 = run_command(kBin + " train --resume " + dir + " --update-precision fp32 --steps 96 --threads 1 2>&1");
  ASSERT_EQ(r2.exit_code, 0) << r2.output;
  EXPECT_EQ(r2.output.find("is ignored"), std::string::npos) << r2.output;
  run_command("rm -rf " + dir);
}

TEST(UpdatePrecisionCli, BadValueNamesTheKey) {
  for (const std::string cmd : {"train --env smac:3m --update-precision fp16 --print-config",
                                "bench model --map 3m --update-precision fp16", "bench train --map 3m --update-precision fp16"}) {
    const auto r = run_command(kBin + " " + cmd + " 2>&1");
    EXPECT_NE(r.exit_code, 0) << cmd << "\n" << r.output;
    EXPECT_NE(r.output.find("unknown update-precision 'fp16'"), std::string::npos) << cmd << "\n" << r.output;
    EXPECT_EQ(lines_of(r.output), 1u) << cmd << "\n" << r.output;
  }
}

TEST(UpdatePrecisionCli, Bf16WithoutAvx512Bf16FailsWithoutARunDir) {
  const std::string dir = testing::TempDir() + "bf16_avx2_run";
  run_command("rm -rf " + dir);
  const auto r = run_command("MATGAT_SIMD=avx2 " + kBin + " train --env smac:3m --update-precision bf16 --steps 64 " +
                             "--envs 2 --rollout 16 --run-dir " + dir + " 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("config key 'update-precision': got bf16, expected fp32 (bf16 needs AVX512-BF16"),
            std::string::npos) << r.output;
  EXPECT_EQ(lines_of(r.output), 1u) << r.output;
  EXPECT_NE(run_command("test -e " + dir).exit_code, 0) << dir << " was made";
  for (const std::string cmd : {"bench model --map 3m", "bench train --map 3m"}) {
    const auto b = run_command("MATGAT_SIMD=avx2 " + kBin + " " + cmd + " --update-precision bf16 2>&1");
    EXPECT_EQ(b.exit_code, 2) << cmd << "\n" << b.output;
    EXPECT_NE(b.output.find("update-precision"), std::string::npos) << cmd << "\n" << b.output;
  }
}

TEST(UpdatePrecisionCli, BenchModelReportsIt) {
  if (!bf16_runs()) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  const auto j = run_json("bench model --map 3m --model mat --envs 2 --steps 2 --seconds 0.01 --update-precision bf16 --json");
  EXPECT_EQ(j["results"][0]["update_precision"], "bf16");
  EXPECT_GT(j["results"][0]["update_samples_per_s"].get<double>(), 0);
}
#endif

TEST(BenchEnvCli, BadEnvCountNamesTheKey) {
  const auto r = run_command(kBin + " bench env --env cheetah --envs 0 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("config key 'envs': got 0"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace matgat
