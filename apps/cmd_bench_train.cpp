// `matgat bench train`: end-to-end training throughput (rollout + update) with MAT's SMAC script
// settings, the split of wall time between simulation, inference and update, and the achieved
// useful GFLOP/s (model/flops.h) against the fp32 FMA peak measured in the same run.
// With --ranks 1,2: weak scaling of data-parallel training (issue 8) — each rank count is run as
// its own job (mpirun -np R for R > 1) of R ranks x 1 thread x E envs, plus 1 rank x R threads x
// R*E envs (the same cores and envs used by threads instead of ranks); it reports global env
// steps/s, the gradient allreduce time per minibatch against the update time, the efficiencies
// and the projection to 8 and 32 nodes.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <string>
#include <sys/wait.h>
#include <vector>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/cpu.h"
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
  std::string update_precision = "fp32";  // the update's linear layers (TrainConfig::update_precision)
  int32_t envs = 32, rollout = 100, ppo_epoch = 15, num_mini_batch = 1, updates = 2, threads = 2;
  bool json = false;
  std::vector<int32_t> ranks;  // weak-scaling mode when not empty
  bool scaling_worker = false; // one job of the weak-scaling mode (internal)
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

// model::obs_embed_inputs of slot k kept as nonzeros: the row lengths are the counts.
double obs_rows_inputs(const RolloutBuffer& b, int32_t k) {
  const RolloutShape& s = b.shape();
  const int64_t rows = int64_t(s.E) * s.A;
  int64_t nnz = 0, widest = 0;
  for (int32_t e = 0; e < s.E; ++e) {
    const int32_t* rp = b.obs_rp_.data() + (int64_t(k) * s.E + e) * (s.A + 1);  // (A + 1)
    nnz += rp[s.A];
    for (int32_t i = 0; i < s.A; ++i) widest = std::max<int64_t>(widest, rp[i + 1] - rp[i]);
  }
  if (!model::obs_rows_sparse(nnz, rows, widest, s.O)) return s.O;
  return static_cast<double>(nnz) / static_cast<double>(rows);
}

// The obs entries the embedding multiplies per row over the rollout (model::obs_embed_inputs).
double obs_inputs(const Trainer& t) {
  const RolloutShape& s = t.buffer().shape();
  double sum = 0;
  for (int32_t k = 0; k <= s.T; ++k)
    sum += s.obs_rows() ? obs_rows_inputs(t.buffer(), k) : model::obs_embed_inputs(t.buffer().obs(k), int64_t(s.E) * s.A, s.O);
  return sum / (static_cast<double>(s.T) + 1);
}

// The training config of one benchmarked map: MAT's settings for it, overridden by the flags.
TrainConfig bench_config(const std::string& map, const BenchTrainArgs& a) {
  TrainConfig c = default_config("smac:" + map);
  c.model = a.model;
  c.envs = a.envs, c.rollout = a.rollout, c.ppo_epoch = a.ppo_epoch, c.num_mini_batch = a.num_mini_batch;
  c.threads = a.threads;
  c.update_precision = a.update_precision;
  c.eval_episodes = 0;
  c.progress = false;
  return c;
}

// One PPO iteration: rollout, targets, update.
void train_iteration(Trainer& t) {
  t.collect_rollout();
  t.compute_targets();
  t.update();
  t.finish_iteration();
}

nlohmann::ordered_json bench_map(const std::string& map, const BenchTrainArgs& a, double peak) {
  TrainConfig c = bench_config(map, a);
  c.steps = c.samples_per_update() * (a.updates + 1);
  Trainer t(c, "");
  const auto iterate = [&t] { train_iteration(t); };
  iterate();  // warm-up
  double wall = 0, sim = 0, infer = 0, upd = 0;
  for (int32_t u = 0; u < a.updates; ++u) {
    const double t0 = now_s();
    iterate();
    wall += now_s() - t0;
    sim += t.t_sim(), infer += t.t_infer(), upd += t.t_update();
  }
  ModelConfig mc = t.policy().config();
  const double obs_in = obs_inputs(t);
  const model::FlopCount f = model::flops_per_sample(mc, mean_degree(t), obs_in);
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
  j["update_precision"] = c.update_precision;
  j["updates_timed"] = a.updates;
  j["env_steps_per_s"] = samples / wall;
  j["wall_s_per_update"] = wall / a.updates;
  j["sim_fraction"] = sim / wall;
  j["inference_fraction"] = infer / wall;
  j["update_fraction"] = upd / wall;
  j["other_fraction"] = (wall - sim - infer - upd) / wall;
  j["mean_graph_degree"] = mean_degree(t);
  j["obs_embed_inputs_per_row"] = obs_in;
  j["useful_gflops"] = gflops;
  j["peak_gflops"] = peak;
  j["fraction_of_peak"] = peak > 0 ? gflops / peak : 0;
  const double ref = mat_reference_sps(map);
  // null where issue 7 measured no MAT reference for the map
  j["mat_pytorch_env_steps_per_s"] = ref > 0 ? nlohmann::ordered_json(ref) : nlohmann::ordered_json();
  j["speedup_vs_mat"] = ref > 0 ? nlohmann::ordered_json(samples / wall / ref) : nlohmann::ordered_json();
  return j;
}

// One weak-scaling sample, run by every rank of the job: the trainer's iteration with the
// process group of this job; rank 0 prints one "SCALING {json}" line.
int scaling_worker(const BenchTrainArgs& a) {
  Communicator& comm = Communicator::world();
  const std::string map = a.maps.front();
  TrainConfig c = bench_config(map, a);
  c.watchdog_seconds = 0;
  c.preempt_fraction = 0;  // every rank collects its whole rollout: the figure is the sync cost itself
  c.steps = c.samples_per_update() * comm.size() * (a.updates + 1);
  Trainer t(c, "");
  const auto iterate = [&t] { train_iteration(t); };
  iterate();  // warm-up
  comm.barrier();
  double rollout = 0, upd = 0, allreduce = 0, samples = 0;
  const double t0 = now_s();
  for (int32_t u = 0; u < a.updates; ++u) {
    iterate();
    rollout += t.t_sim() + t.t_infer(), upd += t.t_update(), allreduce += t.t_allreduce();
    samples += static_cast<double>(t.iteration_samples());
  }
  comm.barrier();
  const double wall = now_s() - t0;
  // the bare allreduce of this gradient (all ranks enter together), median of 50
  std::vector<float> g(t.policy().params().size(), 1.0f);
  std::vector<double> us;
  for (int r = 0; r < 60 && comm.size() > 1; ++r) {
    comm.barrier();
    const double ta = now_s();
    comm.allreduce_mean(g.data(), g.size());
    if (r >= 10) us.push_back((now_s() - ta) * 1e6);
  }
  std::sort(us.begin(), us.end());
  const double mbs = static_cast<double>(a.updates) * c.ppo_epoch * c.num_mini_batch;
  nlohmann::ordered_json j;
  j["map"] = map;
  j["ranks"] = comm.size();
  j["threads"] = c.threads;
  j["envs_per_rank"] = c.envs;
  j["env_steps_per_s"] = samples / wall;
  j["wall_s_per_update"] = wall / a.updates;
  j["rollout_s_per_update"] = rollout / a.updates;
  j["update_s_per_update"] = upd / a.updates;
  j["allreduce_ms_per_minibatch"] = allreduce / mbs * 1e3;
  j["allreduce_share_of_update"] = upd > 0 ? allreduce / upd : 0;
  j["bare_allreduce_us"] = us.empty() ? 0 : us[us.size() / 2];
  j["gradient_floats"] = g.size();
  j["allreduces_per_update"] = c.ppo_epoch * c.num_mini_batch;
  if (comm.is_root()) std::printf("SCALING %s\n", j.dump().c_str());
  std::fflush(stdout);
  return 0;
}

std::string self_exe() {
  char buf[PATH_MAX];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) throw Error("matgat bench train --ranks: cannot read /proc/self/exe");
  return std::string(buf, static_cast<size_t>(n));
}

// mpirun from $MATGAT_MPIRUN or the PATH.
std::string find_mpirun() {
  if (const char* m = std::getenv("MATGAT_MPIRUN")) return m;
  const char* path = std::getenv("PATH");
  std::string p = path ? path : "";
  for (size_t b = 0; b <= p.size();) {
    const size_t e = std::min(p.find(':', b), p.size());
    const std::string cand = p.substr(b, e - b) + "/mpirun";
    if (e > b && ::access(cand.c_str(), X_OK) == 0) return cand;
    b = e + 1;
  }
  throw Error("matgat bench train --ranks: more than one rank needs mpirun (apt install openmpi-bin), not found on PATH");
}

// Runs one job of `ranks` ranks x `threads` threads x `envs` envs per rank; returns its JSON.
nlohmann::json scaling_job(const BenchTrainArgs& a, const std::string& map, int32_t ranks, int32_t threads, int32_t envs) {
  std::string cmd;
  if (ranks > 1) {
    cmd = find_mpirun() + (::geteuid() == 0 ? " --allow-run-as-root" : "") + " -np " + std::to_string(ranks);
    if (ranks > ThreadPool::hardware_cores()) cmd += " --oversubscribe";
    cmd += " ";
  }
  cmd += self_exe() + " bench train --scaling-worker --map " + map + " --model " + a.model + " --envs " +
         std::to_string(envs) + " --threads " + std::to_string(threads) + " --rollout " + std::to_string(a.rollout) +
         " --ppo-epoch " + std::to_string(a.ppo_epoch) + " --num-mini-batch " + std::to_string(a.num_mini_batch) +
         " --updates " + std::to_string(a.updates) + " --update-precision " + a.update_precision + " 2>&1";
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) throw Error(cat("matgat bench train --ranks: cannot start '", cmd, "'"));
  std::string out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  const int rc = ::pclose(p);
  const size_t at = out.find("SCALING ");
  if (rc != 0 || at == std::string::npos)
    throw Error(cat("matgat bench train --ranks: the ", ranks, "-rank job failed (status ", rc, "): ", cmd, "\n", out));
  return nlohmann::json::parse(out.substr(at + 8, out.find('\n', at) - at - 8));
}

// Ring allreduce of S bytes over p nodes: 2(p-1)/p S/B + 2(p-1) alpha (assumed network).
double ring_allreduce_s(double bytes, int p, double bandwidth, double alpha) {
  return 2.0 * (p - 1) / p * bytes / bandwidth + 2.0 * (p - 1) * alpha;
}

int run_scaling(const BenchTrainArgs& a) {
  const int32_t rmax = *std::max_element(a.ranks.begin(), a.ranks.end());
  nlohmann::ordered_json out;
  out["what"] = "weak scaling: R ranks x 1 thread x envs per rank; same machine: 1 rank x R threads x R*envs";
  out["results"] = nlohmann::ordered_json::array();
  if (!a.json)
    std::printf("%-10s %-22s %9s %9s %9s %9s %10s %8s %9s\n", "map", "job", "steps/s", "s/update", "rollout", "update",
                "ar ms/mb", "ar%upd", "bare ar");
  for (const auto& map : a.maps) {
    std::vector<nlohmann::json> jobs;
    for (int32_t r : a.ranks) jobs.push_back(scaling_job(a, map, r, 1, a.envs));
    if (rmax > 1) jobs.push_back(scaling_job(a, map, 1, rmax, rmax * a.envs));
    double sps1 = 0, spsr = 0, sps_threads = 0, iter_node = 0, grad = 0, k = 0;
    for (const auto& j : jobs) {
      const int r = j["ranks"], th = j["threads"];
      const double sps = j["env_steps_per_s"];
      if (r == 1 && th == 1) sps1 = sps;
      if (r == rmax && th == 1) spsr = sps;
      if (r == 1 && th == rmax) sps_threads = sps, iter_node = j["wall_s_per_update"];
      grad = j["gradient_floats"], k = j["allreduces_per_update"];
      if (!a.json)
        std::printf("%-10s %-22s %9.0f %9.2f %9.2f %9.2f %10.3f %7.2f%% %7.0fus\n", map.c_str(),
                    cat(r, " rank x ", th, " thr x ", j["envs_per_rank"].get<int>(), " env").c_str(), sps,
                    j["wall_s_per_update"].get<double>(), j["rollout_s_per_update"].get<double>(),
                    j["update_s_per_update"].get<double>(), j["allreduce_ms_per_minibatch"].get<double>(),
                    100 * j["allreduce_share_of_update"].get<double>(), j["bare_allreduce_us"].get<double>());
    }
    nlohmann::ordered_json m;
    m["map"] = map;
    m["jobs"] = jobs;
    if (rmax > 1 && sps1 > 0) m["weak_scaling_efficiency"] = spsr / (rmax * sps1);
    if (rmax > 1 && sps_threads > 0) m["ranks_vs_threads"] = spsr / sps_threads;
    // projection: a node = this machine (1 rank x rmax threads), assumed 25 GbE between nodes
    const double B = 25e9 / 8, alpha = 30e-6;
    for (int p : {8, 32}) {
      const double ar = ring_allreduce_s(grad * 4, p, B, alpha), eff = iter_node / (iter_node + k * ar);
      m[cat("projected_efficiency_", p, "_nodes")] = iter_node > 0 ? eff : 0;
      m[cat("projected_allreduce_ms_", p, "_nodes")] = ar * 1e3;
    }
    if (!a.json) {
      if (m.contains("weak_scaling_efficiency"))
        std::printf("%-10s weak scaling %d ranks x 1 thr vs %d x (1 rank x 1 thr): %.1f%%\n", map.c_str(), rmax, rmax,
                    100 * m["weak_scaling_efficiency"].get<double>());
      if (m.contains("ranks_vs_threads"))
        std::printf("%-10s same cores, same envs: %d ranks x 1 thr / 1 rank x %d thr = %.3f\n", map.c_str(), rmax, rmax,
                    m["ranks_vs_threads"].get<double>());
      std::printf("%-10s projection (node = 1 rank x %d thr, %.2f s/update; %g floats x %g allreduces/update; "
                  "assumed 25 GbE, 30 us): 8 nodes %.2f ms/allreduce -> %.1f%%, 32 nodes %.2f ms -> %.1f%%\n",
                  map.c_str(), rmax, iter_node, grad, k, m["projected_allreduce_ms_8_nodes"].get<double>(),
                  100 * m["projected_efficiency_8_nodes"].get<double>(), m["projected_allreduce_ms_32_nodes"].get<double>(),
                  100 * m["projected_efficiency_32_nodes"].get<double>());
    }
    out["results"].push_back(m);
  }
  if (a.json) std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
#endif

int run_bench_train(const BenchTrainArgs& a) {
#ifdef MATGAT_HAVE_TRAINER
  if (a.scaling_worker) return scaling_worker(a);
  check_update_precision(a.update_precision, "update-precision");
  if (!a.ranks.empty()) return run_scaling(a);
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
    if (!a.json) {
      char vs_mat[16] = "-";
      if (!j["speedup_vs_mat"].is_null()) std::snprintf(vs_mat, sizeof vs_mat, "%.2f", j["speedup_vs_mat"].get<double>());
      std::printf("%-12s %-8s %9.0f %9.2f %6.1f %6.1f %6.1f %8.1f %7.1f %8s\n", m.c_str(), a.model.c_str(),
                  j["env_steps_per_s"].get<double>(), j["wall_s_per_update"].get<double>(),
                  100 * j["sim_fraction"].get<double>(), 100 * j["inference_fraction"].get<double>(),
                  100 * j["update_fraction"].get<double>(), j["useful_gflops"].get<double>(),
                  100 * j["fraction_of_peak"].get<double>(), vs_mat);
    }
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
  c->add_option("--update-precision", a.update_precision,
                 "the update's linear layers (K, N in [17, 128]): fp32, or bf16 (AVX512-BF16 only; act() stays fp32)");
  add_bool_flag(*c, "json", a.json, "print JSON");
  c->add_option("--ranks", a.ranks, "weak scaling over these rank counts, e.g. 1,2 (mpirun for > 1)")
      ->delimiter(',')
      ->check(CLI::Range(1, 4096));
  c->add_flag("--scaling-worker", a.scaling_worker, "one job of --ranks (internal)")->group("");
  table.run[c] = [] { return run_bench_train(a); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 40, matgat::add_bench_train);
