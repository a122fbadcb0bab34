// `matgat bench model`: rollout act() env steps/s and update (evaluate + backward) samples/s of
// MAT and MAT-GAT at SMAC map shapes, with the achieved GFLOP/s (formula: docs/perf.md) against
// the fp32 FMA peak measured in the same run, and the ratio to MAT's own PyTorch code.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/cpu.h"
#include "core/error.h"
#include "core/rng.h"
#include "core/thread_pool.h"
#include "kernels/csr.h"
#include "kernels/sparse_rows.h"
#include "model/flops.h"
#include "model/policy.h"
#include "vecenv/obs_rows.h"
#include "vecenv/vecenv.h"

namespace matgat {
namespace {

// Map shapes with MAT's observation wrapper (mat-facts.md §3 "Observation sizes"), and MAT's
// measured PyTorch throughput on these 2 cores (issue 6, best of 1 and 2 threads): rollout env
// steps/s for 32 envs, seconds for one 15-epoch update over 3,200 env steps (best figure).
struct MapShape {
  const char* name;
  int32_t agents, obs_dim, actions;
  double mat_rollout_steps_s;  // 0 = not measured
  double mat_update_s;
};
const MapShape kMaps[] = {
    {"3m", 3, 64, 9, 11700, 2.8},          {"8m", 8, 204, 14, 0, 0},         {"1c3s5z", 9, 310, 15, 0, 0},
    {"MMM", 10, 334, 16, 0, 0},            {"2c_vs_64zg", 2, 478, 70, 0, 0}, {"5m_vs_6m", 5, 124, 12, 0, 0},
    {"8m_vs_9m", 8, 217, 15, 0, 0},        {"10m_vs_11m", 10, 289, 17, 0, 0}, {"27m_vs_30m", 27, 1288, 36, 420, 67},
    {"6h_vs_8z", 6, 172, 14, 0, 0},        {"MMM2", 10, 370, 18, 0, 0},      {"3s5z_vs_3s6z", 8, 268, 15, 0, 0},
};

struct BenchArgs {
  std::vector<std::string> maps{"3m", "27m_vs_30m"};
  std::vector<std::string> models{"mat", "mat-gat"};
  int32_t envs = 32;
  int32_t steps = 100;
  int32_t n_head = 1;  // MAT's SMAC script; 4 runs the attention in the interleaved column order
  int threads = 0;
  double seconds = 1.0;
  double density = 0.5;
  std::string obs = "env";
  std::string obs_form = "auto";  // the update batch's obs as the trainer hands them: rows | dense | auto
  std::string update_precision = "fp32";  // the update's linear layers (ModelConfig::update_precision)
  bool json = false;
};

const MapShape& find_map(const std::string& name) {
  std::vector<std::string> names;
  for (const MapShape& m : kMaps) {
    if (name == m.name) return m;
    names.emplace_back(m.name);
  }
  throw_unknown_name("map", name, names);
}

// Times fn() until `seconds` have passed (at least 2 calls after one warm-up); seconds per call.
template <typename F>
double time_per_call(double seconds, F&& fn) {
  fn();
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  int calls = 0;
  double elapsed = 0;
  do {
    fn();
    ++calls;
    elapsed = std::chrono::duration<double>(clock::now() - t0).count();
  } while (elapsed < seconds || calls < 2);
  return elapsed / calls;
}

// A sight-like random block-diagonal graph: each ordered pair with probability `density`, plus self-loops.
struct Graph {
  std::vector<int32_t> row_ptr, col_idx;
  CsrView view;
  double avg_degree = 0;
};
Graph make_graph(int32_t B, int32_t A, double density, uint64_t seed) {
  Graph g;
  std::vector<uint8_t> adj(static_cast<size_t>(B) * A * A);
  Rng rng(seed, rng_stream(RngDomain::Test, 40));
  for (uint8_t& x : adj) x = rng.uniform_double() < density;
  g.row_ptr.resize(static_cast<size_t>(B) * A + 1);
  g.col_idx.resize(static_cast<size_t>(B) * A * A);
  CsrOut out{B * A, B * A * A, g.row_ptr.data(), g.col_idx.data()};
  csr_from_adjacency(out, adj.data(), B, A, true);
  g.view = out.view();
  g.avg_degree = static_cast<double>(g.view.nnz) / (static_cast<double>(B) * A);
  return g;
}

// The batch's obs and availability from the map itself: E envs played from reset with uniformly
// random available actions, step t's obs in samples t·E .. t·E + E - 1 (the rollout's layout), so
// the obs hold SMAC's zeros (unseen units, one-hot last actions) as training sees them.
void env_inputs(const MapShape& m, int32_t E, int32_t T, std::vector<float>& obs, std::vector<uint8_t>& avail) {
  EnvOptions o;
  o.id = std::string("smac:") + m.name;
  o.num_envs = E;
  const auto env = make_vecenv(o, nullptr);
  const EnvSpec& sp = env->spec();
  MATGAT_CHECK(sp.n_agents == m.agents && sp.obs_dim == m.obs_dim && sp.action_dim == m.actions,
               "bench model: map ", m.name, " shape differs from the env's");
  const size_t EA = static_cast<size_t>(E) * m.agents, K = static_cast<size_t>(m.actions);
  std::vector<float> reward(E);
  std::vector<uint8_t> active(EA), term(E), trunc(E);
  std::vector<EpisodeInfo> info(E);
  std::vector<int32_t> act(EA);
  Rng rng(7, rng_stream(RngDomain::Test, 42));
  for (int32_t t = 0; t < T; ++t) {
    StepOut out;
    out.obs = obs.data() + t * EA * m.obs_dim;
    out.avail = avail.data() + t * EA * K;
    out.active = active.data(), out.reward = reward.data(), out.terminated = term.data();
    out.truncated = trunc.data(), out.info = info.data();
    if (t == 0) {
      env->reset(11, out);
      continue;
    }
    const uint8_t* prev = avail.data() + (t - 1) * EA * K;
    for (size_t i = 0; i < EA; ++i) {
      uint32_t n = 0;
      for (size_t k = 0; k < K; ++k) n += prev[i * K + k];
      uint32_t pick = rng.below(n);
      for (size_t k = 0; k < K; ++k)
        if (prev[i * K + k] && pick-- == 0) act[i] = static_cast<int32_t>(k);
    }
    ActionsIn in;
    in.discrete = act.data();
    env->step(in, out);
  }
}

// Whether the update batch takes the obs as nonzeros: the trainer's --obs rule on the map's spec
bool update_obs_as_rows(const MapShape& m, const std::string& form) {
  EnvOptions o;
  o.id = std::string("smac:") + m.name;
  return obs_rows_chosen(make_vecenv(o, nullptr)->spec(), form);
}

nlohmann::ordered_json bench_one(const MapShape& m, const std::string& kind, const BenchArgs& a, ThreadPool& pool,
                                 const Roofline& roof) {
  ModelConfig cfg;
  cfg.kind = kind;
  cfg.n_agents = m.agents, cfg.obs_dim = m.obs_dim, cfg.action_dim = m.actions;
  cfg.n_head = a.n_head;
  cfg.update_precision = a.update_precision;
  const int32_t E = a.envs, S = a.envs * a.steps, A = m.agents, K = m.actions;
  auto policy = make_policy(cfg, S, &pool);
  // inputs: the map's obs and availability from random play (or uniform obs, every action
  // available), a sight-like graph
  std::vector<float> obs(static_cast<size_t>(S) * A * m.obs_dim);
  std::vector<uint8_t> avail(static_cast<size_t>(S) * A * K, 1);
  if (a.obs == "env") {
    env_inputs(m, E, a.steps, obs, avail);
  } else {
    Rng rng(5, rng_stream(RngDomain::Test, 41));
    for (float& x : obs) x = rng.uniform(-1.0f, 1.0f);
  }
  const Graph g_roll = make_graph(E, A, a.density, 1), g_upd = make_graph(S, A, a.density, 2);
  std::vector<int32_t> actions(static_cast<size_t>(S) * A);
  std::vector<float> logp(static_cast<size_t>(S) * A), ent(logp.size()), value(logp.size());
  // rollout: act() over E envs
  uint64_t step = 0;
  const double t_act = time_per_call(a.seconds, [&] {
    policy->act(E, obs.data(), avail.data(), g_roll.view, ActRng{1, 0, step++}, false,
                {actions.data(), nullptr, logp.data(), value.data()});
  });
  // actions for the update batch: sample them once with act() so they are on-policy
  for (int32_t s0 = 0; s0 < S; s0 += E) {
    const int32_t n = std::min(E, S - s0);
    const Graph g = make_graph(n, A, a.density, 3 + s0);
    policy->act(n, obs.data() + static_cast<size_t>(s0) * A * m.obs_dim, avail.data() + static_cast<size_t>(s0) * A * K,
                g.view, ActRng{2, 0, 0}, false,
                {actions.data() + static_cast<size_t>(s0) * A, nullptr, logp.data(), value.data()});
  }
  // update: one PPO epoch = evaluate + backward over E x T samples in the trainer's fused pass,
  // chunk by chunk (the loss gradients here are fixed arrays, so the chunk loss has nothing to do;
  // after the first epoch the obs nonzeros are kept, EvalIn::obs_tag)
  std::vector<float> dl(logp.size(), 1e-3f), de(logp.size(), 1e-4f), dv(logp.size(), 1e-3f);
  EvalIn in;
  in.batch = S;
  in.avail = avail.data();
  in.graph = g_upd.view;
  in.actions = actions.data();
  // the obs dense (the policy keeps their nonzeros across calls, as across the trainer's PPO
  // epochs: obs_tag), or as the trainer's minibatch holds them for a rows map (EvalIn::obs_rows)
  const bool rows = update_obs_as_rows(m, a.obs_form);
  std::vector<int32_t> rp, col;
  std::vector<float> val;
  if (rows) {
    const int32_t n = S * A;
    rp.resize(static_cast<size_t>(n) + 1);
    const int64_t nnz = count_nonzeros(obs.data(), n, m.obs_dim, nullptr);
    const size_t cap = static_cast<size_t>(std::min<int64_t>(int64_t(n) * m.obs_dim, nnz + kCompressRowsSlack));
    col.resize(cap), val.resize(cap);
    compress_rows(rp.data(), col.data(), val.data(), obs.data(), n, m.obs_dim);
    in.obs_rows = SparseRows{rp.data(), col.data(), val.data(), n, m.obs_dim};
  } else {
    in.obs = obs.data();
    in.obs_tag = 1;
  }
  const double t_eval = time_per_call(a.seconds, [&] { policy->evaluate(in, {logp.data(), ent.data(), value.data()}); });
  auto no_loss = [](int32_t, int32_t) {};
  const double t_upd = time_per_call(a.seconds, [&] {
    policy->evaluate_backward(in, {logp.data(), ent.data(), value.data()}, {dl.data(), de.data(), dv.data()}, no_loss);
  });
  const double obs_in_roll = model::obs_embed_inputs(obs.data(), static_cast<int64_t>(E) * A, m.obs_dim);
  const double obs_in_upd = model::obs_embed_inputs(obs.data(), static_cast<int64_t>(S) * A, m.obs_dim);
  const model::FlopCount f_roll = model::flops_per_sample(cfg, g_roll.avg_degree, obs_in_roll);
  const model::FlopCount f_upd = model::flops_per_sample(cfg, g_upd.avg_degree, obs_in_upd);
  const double act_gflops = f_roll.act * E / t_act * 1e-9;
  const double upd_gflops = (f_upd.forward + f_upd.backward) * S / t_upd * 1e-9;
  nlohmann::ordered_json j;
  j["map"] = m.name;
  j["model"] = kind;
  j["agents"] = A;
  j["obs_dim"] = m.obs_dim;
  j["actions"] = K;
  j["params"] = policy->trained_param_count();
  j["n_head"] = a.n_head;
  j["attention_order"] = policy->attention_order();
  j["update_precision"] = a.update_precision;
  j["threads"] = pool.size();
  j["rollout_envs"] = E;
  j["rollout_env_steps_per_s"] = E / t_act;
  j["rollout_gflops"] = act_gflops;
  j["rollout_fraction_of_peak"] = act_gflops / roof.fma_gflops_all;
  j["update_samples"] = S;
  j["evaluate_s"] = t_eval;
  j["evaluate_backward_s"] = t_upd;
  j["update_samples_per_s"] = S / t_upd;
  j["update_15_epochs_s"] = 15 * t_upd;
  j["update_gflops"] = upd_gflops;
  j["update_fraction_of_peak"] = upd_gflops / roof.fma_gflops_all;
  j["graph_avg_degree"] = g_upd.avg_degree;
  j["obs"] = a.obs;
  j["update_obs_form"] = rows ? "rows" : "dense";
  j["obs_embed_inputs_per_row"] = obs_in_upd;
  if (m.mat_rollout_steps_s > 0 && a.n_head == 1) {  // MAT's figures are of its n_head = 1
    j["mat_pytorch_rollout_env_steps_per_s"] = m.mat_rollout_steps_s;
    j["rollout_x_mat"] = E / t_act / m.mat_rollout_steps_s;
    j["mat_pytorch_update_15_epochs_s"] = m.mat_update_s;
    j["update_x_mat"] = m.mat_update_s / (15 * t_upd);
  }
  return j;
}

// a ratio to MAT's PyTorch figure, or "-" for a map without one
std::string x_mat(const nlohmann::ordered_json& j, const char* key) {
  if (!j.contains(key)) return "-";
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", j[key].get<double>());
  return b;
}

void add_bench_model(CLI::App& bench, CommandTable& table) {
  auto a = std::make_shared<BenchArgs>();
  CLI::App* cmd = bench.add_subcommand("model", "MAT / MAT-GAT act() and evaluate+backward throughput vs the FMA peak");
  cmd->add_option("--map", a->maps, "SMAC map shapes (MAT observation sizes)")->delimiter(',');
  cmd->add_option("--model", a->models, "mat, mat-gat")->delimiter(',');
  cmd->add_option("--envs", a->envs, "Envs per act() call and per rollout step")->check(CLI::Range(1, 4096));
  cmd->add_option("--steps", a->steps, "Rollout length T (update batch = envs x steps)")->check(CLI::Range(1, 1000));
  cmd->add_option("--n-head", a->n_head, "Attention heads (MAT: 1; x MAT is shown for 1 only)")
      ->check(CLI::Range(1, 64));
  cmd->add_option("--threads", a->threads, "Worker threads (0 = one per core)")->check(CLI::Range(0, 1024));
  cmd->add_option("--seconds", a->seconds, "Minimum time per measurement")->check(CLI::Range(0.01, 600.0));
  cmd->add_option("--density", a->density, "Agent-graph edge probability (MAT-GAT)")->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--obs", a->obs, "Obs: env = the map's own from random play, uniform = dense U(-1, 1)")
      ->check(CLI::IsMember({"env", "uniform"}));
  cmd->add_option("--obs-form", a->obs_form,
                  "Update batch's obs: rows = their nonzeros (EvalIn::obs_rows), dense, auto = the trainer's choice for the map")
      ->check(CLI::IsMember({"auto", "rows", "dense"}));
  cmd->add_option("--update-precision", a->update_precision,
                  "The update's linear layers (K, N in [17, 128]): fp32, or bf16 (AVX512-BF16 only; act() stays fp32)");
  add_bool_flag(*cmd, "json", a->json, "Print JSON");
  table.run[cmd] = [a] {
    for (const std::string& k : a->models)
      if (k != "mat" && k != "mat-gat") throw_unknown_name("model", k, {"mat", "mat-gat"});
    for (const std::string& m : a->maps) find_map(m);
    check_update_precision(a->update_precision, "update-precision");
    ThreadPool pool(a->threads);
    const Roofline roof = measure_roofline(pool, 0.5);
    nlohmann::ordered_json out;
    out["simd"] = roof.simd;
    out["fma_gflops_1core"] = roof.fma_gflops_1core;
    out["fma_gflops_all"] = roof.fma_gflops_all;
    out["results"] = nlohmann::ordered_json::array();
    if (!a->json)
      std::printf("FMA peak %.1f GFLOP/s (1 core), %.1f (all %d), simd %s, update in %s\n", roof.fma_gflops_1core,
                  roof.fma_gflops_all, pool.size(), roof.simd, a->update_precision.c_str());
    if (!a->json)
      std::printf("%-12s %-8s %12s %8s %8s %6s %10s %10s %8s %8s %8s\n", "map", "model", "act steps/s", "x MAT", "act %pk",
                  "obs", "upd smp/s", "15ep s", "x MAT", "GFLOP/s", "upd %pk");
    for (const std::string& mname : a->maps)
      for (const std::string& kind : a->models) {
        const auto j = bench_one(find_map(mname), kind, *a, pool, roof);
        out["results"].push_back(j);
        if (!a->json)
          std::printf("%-12s %-8s %12.0f %8s %7.1f%% %6s %10.0f %10.3f %8s %8.1f %7.1f%%\n", mname.c_str(), kind.c_str(),
                      j["rollout_env_steps_per_s"].get<double>(), x_mat(j, "rollout_x_mat").c_str(),
                      100 * j["rollout_fraction_of_peak"].get<double>(), j["update_obs_form"].get<std::string>().c_str(),
                      j["update_samples_per_s"].get<double>(), j["update_15_epochs_s"].get<double>(),
                      x_mat(j, "update_x_mat").c_str(), j["update_gflops"].get<double>(),
                      100 * j["update_fraction_of_peak"].get<double>());
      }
    if (a->json) std::printf("%s\n", out.dump(2).c_str());
    return 0;
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 30, matgat::add_bench_model);
