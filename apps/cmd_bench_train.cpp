// `matgat bench train`: end-to-end training throughput (rollout + update) with MAT's SMAC script
// settings, the split of wall time between simulation, inference and update, and the achieved
// useful GFLOP/s (model/flops.h) against the fp32 FMA peak measured in the same run.
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/error.h"
#include "core/thread_pool.h"
#ifdef MATGAT_HAVE_TRAINER
#include "model/flops.h"
#include "train/trainer.h"
#endif

namespace matgat {
namespace {

struct BenchTrainArgs {
  std::vector<std::string> maps{"3m", "27m_vs_30m"};
  std::string model = "mat-gat";
  int32_t envs = 32, rollout = 100, ppo_epoch = 15, num_mini_batch = 1, updates = 2, threads = 2;
  bool json = false;
};

// MAT's PyTorch loop on these two cores, end to end without simulator time (issue 7).
double mat_reference_sps(const std::string& map) {
  if (map == "3m") return 1000;
  if (map == "27m_vs_30m") return 35;
  return 0;
}

#ifdef MATGAT_HAVE_TRAINER
double now_s() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

// Mean neighbours per node (self-loop included) over the slots of the last rollout.
double mean_degree(const Trainer& t) {
  const RolloutShape& s = t.buffer().shape();
  if (!s.graph) return s.A;
  double nnz = 0;
  for (int32_t k = 0; k <= s.T; ++k) nnz += t.buffer().graph(k).nnz;
  return nnz / ((static_cast<double>(s.T) + 1) * s.E * s.A);
}

nlohmann::ordered_json bench_map(const std::string& map, const BenchTrainArgs& a, double peak) {
  TrainConfig c = default_config("smac:" + map);
  c.model = a.model;
  c.envs = a.envs, c.rollout = a.rollout, c.ppo_epoch = a.ppo_epoch, c.num_mini_batch = a.num_mini_batch;
  c.threads = a.threads;
  c.eval_episodes = 0;
  c.progress = false;
  c.steps = c.samples_per_update() * (a.updates + 1);
  Trainer t(c, "");
  const auto iterate = [&t] {
    t.collect_rollout();
    t.compute_targets();
    t.update();
    t.finish_iteration();
  };
  iterate();  // warm-up
  double wall = 0, sim = 0, infer = 0, upd = 0;
  for (int32_t u = 0; u < a.updates; ++u) {
    const double t0 = now_s();
    iterate();
    wall += now_s() - t0;
    sim += t.t_sim(), infer += t.t_infer(), upd += t.t_update();
  }
  ModelConfig mc = t.policy().config();
  const model::FlopCount f = model::flops_per_sample(mc, mean_degree(t));
  const double samples = static_cast<double>(c.samples_per_update()) * a.updates;
  // useful work: one act per sample (plus the bootstrap acts), P epochs of forward + backward
  const double flops = samples * f.act + static_cast<double>(c.envs) * a.updates * f.act +
                       samples * c.ppo_epoch * (f.forward + f.backward);
  const double gflops = flops / wall * 1e-9;
  nlohmann::ordered_json j;
  j["map"] = map;
  j["model"] = a.model;
  j["agents"] = t.env_spec().n_agents;
  j["obs_dim"] = t.env_spec().obs_dim;
  j["envs"] = c.envs;
  j["rollout"] = c.rollout;
  j["ppo_epoch"] = c.ppo_epoch;
  j["num_mini_batch"] = c.num_mini_batch;
  j["threads"] = c.threads;
  j["updates_timed"] = a.updates;
  j["env_steps_per_s"] = samples / wall;
  j["wall_s_per_update"] = wall / a.updates;
  j["sim_fraction"] = sim / wall;
  j["inference_fraction"] = infer / wall;
  j["update_fraction"] = upd / wall;
  j["other_fraction"] = (wall - sim - infer - upd) / wall;
  j["mean_graph_degree"] = mean_degree(t);
  j["useful_gflops"] = gflops;
  j["peak_gflops"] = peak;
  j["fraction_of_peak"] = peak > 0 ? gflops / peak : 0;
  const double ref = mat_reference_sps(map);
  j["mat_pytorch_env_steps_per_s"] = ref;
  j["speedup_vs_mat"] = ref > 0 ? samples / wall / ref : 0;
  return j;
}
#endif

int run_bench_train(const BenchTrainArgs& a) {
#ifdef MATGAT_HAVE_TRAINER
  ThreadPool pool(a.threads);
  const Roofline roof = measure_roofline(pool, 0.5);
  nlohmann::ordered_json out;
  out["simd"] = roof.simd;
  out["fma_peak_gflops_all"] = roof.fma_gflops_all;
  out["results"] = nlohmann::ordered_json::array();
  if (!a.json)
    std::printf("%-12s %-8s %9s %9s %6s %6s %6s %8s %7s %8s\n", "map", "model", "steps/s", "s/update", "sim%",
                "infer%", "upd%", "GFLOP/s", "%peak", "x MAT");
  for (const auto& m : a.maps) {
    const auto j = bench_map(m, a, roof.fma_gflops_all);
    out["results"].push_back(j);
    if (!a.json)
      std::printf("%-12s %-8s %9.0f %9.2f %6.1f %6.1f %6.1f %8.1f %7.1f %8.2f\n", m.c_str(), a.model.c_str(),
                  j["env_steps_per_s"].get<double>(), j["wall_s_per_update"].get<double>(),
                  100 * j["sim_fraction"].get<double>(), 100 * j["inference_fraction"].get<double>(),
                  100 * j["update_fraction"].get<double>(), j["useful_gflops"].get<double>(),
                  100 * j["fraction_of_peak"].get<double>(), j["speedup_vs_mat"].get<double>());
  }
  if (a.json) std::printf("%s\n", out.dump(2).c_str());
  else std::printf("fp32 FMA peak (%s, %d threads): %.1f GFLOP/s\n", roof.simd, a.threads, roof.fma_gflops_all);
  return 0;
#else
  (void)a;
  return not_built_yet("matgat bench train", "the model (model/) is not in this build");
#endif
}

void add_bench_train(CLI::App& bench, CommandTable& table) {
  static BenchTrainArgs a;
  CLI::App* c = bench.add_subcommand("train", "End-to-end training env steps/s, time split and GFLOP/s vs the FMA peak");
  c->add_option("--map", a.maps, "SMAC maps, comma-separated")->delimiter(',');
  c->add_option("--model", a.model, "mat-gat | mat")->check(CLI::IsMember({"mat-gat", "mat"}));
  c->add_option("--envs", a.envs, "envs (MAT's SMAC script: 32)")->check(CLI::Range(1, 4096));
  c->add_option("--rollout", a.rollout, "steps per env per update (MAT: 100)")->check(CLI::Range(1, 100000));
  c->add_option("--ppo-epoch", a.ppo_epoch, "epochs per update (MAT's SMAC script: 15)")->check(CLI::Range(1, 1000));
  c->add_option("--num-mini-batch", a.num_mini_batch, "minibatches per epoch")->check(CLI::Range(1, 1 << 20));
  c->add_option("--updates", a.updates, "timed updates after one warm-up")->check(CLI::Range(1, 1000));
  c->add_option("--threads", a.threads, "worker threads")->check(CLI::Range(1, 256));
  add_bool_flag(*c, "json", a.json, "print JSON");
  table.run[c] = [] { return run_bench_train(a); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 40, matgat::add_bench_train);
