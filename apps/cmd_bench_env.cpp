// `matgat bench env`: batched env throughput (env steps/s, agent steps/s, obs+state bytes/s
// against the machine's measured write bandwidth) at each thread count, with random valid
// actions recorded outside the timed loop and replayed from the same seed inside it.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/error.h"
#include "core/rng.h"
#include "core/thread_pool.h"
#include "vecenv/step_buffers.h"
#include "vecenv/vecenv.h"

#ifdef MATGAT_HAVE_COMBAT
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"
#endif
#ifdef MATGAT_HAVE_CHEETAH
#include "vecenv/cheetah/cheetah_env.h"
#include "vecenv/cheetah/cheetah_model.h"
#endif

namespace matgat {
namespace {

struct BenchEnvArgs {
  std::string maps;          // smac maps, comma separated
  std::string env;           // other env ids, comma separated (cheetah)
  std::string envs = "1024";
  std::string threads = "1,2";
  std::vector<std::string> env_opts;
  double seconds = 1.0;
  int steps = 128;           // recorded action steps replayed per timed pass
  bool graph = true;
  bool json = false;
};

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

std::vector<int> split_ints(const std::string& s, const char* key, int lo, int hi) {
  std::vector<int> v;
  for (const auto& t : split(s)) {
    char* end = nullptr;
    const long x = std::strtol(t.c_str(), &end, 10);
    if (*end || x < lo || x > hi) throw_config_error(key, t, cat("integers in [", lo, ", ", hi, "], comma separated"));
    v.push_back(static_cast<int>(x));
  }
  if (v.empty()) throw_config_error(key, s, "a comma-separated list of integers");
  return v;
}

struct Measured {
  double env_steps_per_s = 0, seconds = 0;
  int64_t env_steps = 0;
  double embree_share = -1, rays_per_env_step = -1;
  std::vector<double> baseline_rate;  // (slices) the baseline's rate in each slice
  std::vector<double> slice_ratio;    // (slices) env steps/s of a slice over the baseline's rate after it
};

// A baseline measured in slices between the env's: given seconds, runs that long, returns its rate.
using BaselineSlice = std::function<double(double)>;
constexpr double kSliceSeconds = 0.1;

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

// Records `steps` random valid actions from seed 1, then replays them (reset + steps) until the
// time budget is spent; only the steps are timed. With a baseline, the timed steps are cut into
// slices of ~0.1 s and the baseline runs for as long as each slice right after it, so every ratio
// compares the two on the same machine state (this VM's speed drifts by tens of percent within
// seconds, far more than the differences we measure).
Measured run(const EnvOptions& o, ThreadPool& pool, const BenchEnvArgs& a, const BaselineSlice* baseline = nullptr) {
  auto env = make_vecenv(o, &pool);
  const EnvSpec& s = env->spec();
  const int E = o.num_envs, A = s.n_agents, K = s.action_dim;
  StepBuffers slot(s, E, a.graph);  // caller-owned outputs for the batch
  Rng rng(42, rng_stream(RngDomain::Test, 7));
  std::vector<int32_t> disc;
  std::vector<float> cont;
  const size_t per = static_cast<size_t>(E) * A * (s.discrete ? 1 : K);
  (s.discrete ? static_cast<void>(disc.resize(per * a.steps)) : static_cast<void>(cont.resize(per * a.steps)));
  env->reset(1, slot.out);
  for (int t = 0; t < a.steps; ++t) {
    ActionsIn in;
    if (s.discrete) {
      int32_t* act = &disc[per * t];
      for (int64_t i = 0; i < static_cast<int64_t>(E) * A; ++i) {
        const uint8_t* av = &slot.avail[i * K];
        int n = 0;
        for (int k = 0; k < K; ++k) n += av[k];
        int pick = static_cast<int>(rng.below(static_cast<uint32_t>(n)));
        for (int k = 0; k < K; ++k)
          if (av[k] && pick-- == 0) {
            act[i] = k;
            break;
          }
      }
      in.discrete = act;
    } else {
      for (size_t i = 0; i < per; ++i) cont[per * t + i] = rng.uniform(-1.0f, 1.0f);
      in.continuous = &cont[per * t];
    }
    env->step(in, slot.out);
  }
  Measured m;
  double timed = 0, slice = 0;
  int64_t slice_steps = 0;
  auto close_slice = [&] {
    const double rate = (*baseline)(slice);
    m.baseline_rate.push_back(rate);
    m.slice_ratio.push_back(rate > 0 ? static_cast<double>(slice_steps) / slice / rate : 0);
    slice = 0;
    slice_steps = 0;
  };
  while (timed < a.seconds) {
    env->reset(1, slot.out);
    for (int t = 0; t < a.steps; ++t) {
      ActionsIn in;
      if (s.discrete) in.discrete = &disc[per * t];
      else in.continuous = &cont[per * t];
      const auto t0 = std::chrono::steady_clock::now();
      env->step(in, slot.out);
      const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      timed += dt;
      slice += dt;
      slice_steps += E;
      if (baseline && slice >= kSliceSeconds) close_slice();
    }
    m.env_steps += static_cast<int64_t>(E) * a.steps;
  }
  if (baseline && slice_steps > 0) close_slice();
  m.seconds = timed;
  m.env_steps_per_s = static_cast<double>(m.env_steps) / timed;
#ifdef MATGAT_HAVE_COMBAT
  if (auto* sim = combat_sim_of(env.get())) {
    const combat::CombatStats st = sim->stats();
    m.rays_per_env_step = static_cast<double>(st.rays) / static_cast<double>(m.env_steps + static_cast<int64_t>(E) * a.steps);
    // embree_seconds is summed over workers and covers the recording pass too
    const double all = timed * static_cast<double>(m.env_steps + static_cast<int64_t>(E) * a.steps) /
                       static_cast<double>(m.env_steps) * pool.size();
    m.embree_share = st.embree_seconds / all;
  }
#endif
  return m;
}

int bench_env(const BenchEnvArgs& a) {
  std::vector<std::string> ids;
  for (const auto& m : split(a.maps)) ids.push_back(m.rfind("smac:", 0) == 0 ? m : "smac:" + m);
  for (const auto& e : split(a.env)) ids.push_back(e);
  if (ids.empty()) ids = {"smac:3m", "smac:27m_vs_30m", "smac:MMM2", "smac:2c_vs_64zg"};
  const auto envs = split_ints(a.envs, "envs", 1, 1 << 20);
  const auto threads = split_ints(a.threads, "threads", 1, 256);
  std::vector<std::pair<std::string, std::string>> kv;
  for (const auto& s : a.env_opts) {
    const auto p = s.find('=');
    if (p == std::string::npos) throw Error(cat("--env-opt '", s, "': expected key=value"));
    kv.emplace_back(s.substr(0, p), s.substr(p + 1));
  }
  // every env id and option checked before anything is measured or printed
  for (const auto& id : ids) {
    EnvOptions o;
    o.id = id;
    o.num_envs = 1;
    o.kv = kv;
    make_vecenv(o, nullptr);
  }
  const int max_threads = *std::max_element(threads.begin(), threads.end());
  ThreadPool roof_pool(max_threads);
  const Roofline roof = measure_roofline(roof_pool, 0.5);
  nlohmann::ordered_json j;
  j["machine"] = {{"threads", max_threads}, {"simd", roof.simd}, {"write_gbs", roof.write_gbs}, {"triad_gbs", roof.triad_gbs}};
  j["seconds_per_point"] = a.seconds;
  j["graph"] = a.graph;
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  if (!a.json)
    std::printf("%-22s %7s %3s %14s %14s %9s %8s %8s %s\n", "env", "envs", "thr", "env_steps/s", "agent_steps/s",
                "obs+st GB/s", "of_write", "2t/1t", "extra");
  for (const auto& id : ids) {
    for (const int E : envs) {
      double base = 0;
      for (const int T : threads) {
        ThreadPool pool(T);
        EnvOptions o;
        o.id = id;
        o.num_envs = E;
        o.kv = kv;
        auto probe = make_vecenv(o, nullptr);
        const EnvSpec spec = probe->spec();
        probe.reset();
        BaselineSlice raw_slice;
#ifdef MATGAT_HAVE_CHEETAH
        if (id == "cheetah") raw_slice = [&pool](double sec) { return cheetah_raw_mj_step_rate(pool, sec); };
#endif
        const Measured m = run(o, pool, a, raw_slice ? &raw_slice : nullptr);
        const double bytes = (static_cast<double>(spec.n_agents) * spec.obs_dim + spec.state_dim) * sizeof(float);
        const double gbs = m.env_steps_per_s * bytes * 1e-9;
        if (T == threads.front()) base = m.env_steps_per_s;
        nlohmann::ordered_json r;
        r["env"] = id;
        r["envs"] = E;
        r["threads"] = T;
        r["obs_dim"] = spec.obs_dim;
        r["state_dim"] = spec.state_dim;
        r["env_steps_per_s"] = m.env_steps_per_s;
        r["agent_steps_per_s"] = m.env_steps_per_s * spec.n_agents;
        r["obs_state_gbs"] = gbs;
        r["fraction_of_write_bw"] = roof.write_gbs > 0 ? gbs / roof.write_gbs : 0;
        r["ratio_to_first_thread_count"] = base > 0 ? m.env_steps_per_s / base : 0;
        std::string extra;
#ifdef MATGAT_HAVE_COMBAT
        if (m.rays_per_env_step >= 0) {
          // Embree's share: the same replay with profile=1, which times every ray packet
          EnvOptions p = o;
          p.kv.emplace_back("profile", "1");
          BenchEnvArgs b = a;
          b.seconds = std::min(a.seconds, 0.3);
          const Measured pm = run(p, pool, b);
          r["rays_per_env_step"] = m.rays_per_env_step;
          r["embree_share_of_step"] = pm.embree_share;
          char buf[96];
          std::snprintf(buf, sizeof buf, "rays/step %.3f, embree %.2f%% of step", m.rays_per_env_step, 100 * pm.embree_share);
          extra = buf;
        }
#endif
#ifdef MATGAT_HAVE_CHEETAH
        if (id == "cheetah") {
          // the plain mj_step loop ran in slices alternating with the env's; median of the pairs
          const double raw = median(m.baseline_rate);
          const double ratio = median(m.slice_ratio) * cheetah::kFrameSkip;
          r["raw_mj_step_per_s"] = raw;
          r["env_vs_raw_mj_step"] = ratio;
          r["slices"] = m.slice_ratio.size();
          char buf[128];
          std::snprintf(buf, sizeof buf, "raw mj_step/s %.0f, env*5/raw %.3f (median of %zu slice pairs)", raw, ratio,
                        m.slice_ratio.size());
          extra = buf;
        }
#endif
        if (!a.json)
          std::printf("%-22s %7d %3d %14.0f %14.0f %9.3f %8.3f %8.2f %s\n", id.c_str(), E, T, m.env_steps_per_s,
                      m.env_steps_per_s * spec.n_agents, gbs, roof.write_gbs > 0 ? gbs / roof.write_gbs : 0,
                      base > 0 ? m.env_steps_per_s / base : 0, extra.c_str());
        rows.push_back(r);
      }
    }
  }
  j["results"] = rows;
  if (a.json) std::printf("%s\n", j.dump(2).c_str());
  else std::printf("machine write bandwidth %.1f GB/s (%d threads, %s)\n", roof.write_gbs, max_threads, roof.simd);
  return 0;
}

void add_bench_env(CLI::App& bench, CommandTable& table) {
  auto a = std::make_shared<BenchEnvArgs>();
  CLI::App* cmd = bench.add_subcommand("env", "Batched env throughput: env/agent steps per second, obs+state GB/s");
  cmd->add_option("--map", a->maps, "SMAC maps, comma separated (e.g. 3m,27m_vs_30m,MMM2,2c_vs_64zg)");
  cmd->add_option("--env", a->env, "Other env ids, comma separated (e.g. cheetah)");
  cmd->add_option("--envs", a->envs, "Env counts, comma separated")->capture_default_str();
  cmd->add_option("--threads", a->threads, "Thread counts, comma separated")->capture_default_str();
  cmd->add_option("--env-opt", a->env_opts, "Env option key=value (repeatable), e.g. obs=smac");
  cmd->add_option("--seconds", a->seconds, "Timed seconds per point")->check(CLI::Range(0.01, 600.0))->capture_default_str();
  cmd->add_option("--steps", a->steps, "Recorded action steps replayed per timed pass")->check(CLI::Range(1, 100000))->capture_default_str();
  add_bool_flag(*cmd, "graph", a->graph, "Also write the agent graph CSR each step");
  add_bool_flag(*cmd, "json", a->json, "Print JSON");
  table.run[cmd] = [a] { return bench_env(*a); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 20, matgat::add_bench_env);
