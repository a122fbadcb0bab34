// `matgat bench env`: batched env throughput (env steps/s, agent steps/s, obs+state bytes/s
// against the machine's measured write bandwidth, and the env-steps/s ceiling that bandwidth
// implies) at each thread count, with random valid actions recorded outside the timed loop and
// replayed from the same seed inside it. The thread counts of one point run in alternating
// slices, so their ratio sees one machine state; each slice is followed by a streaming-store
// probe on the same workers, so the ceiling is measured beside the rate it bounds.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <functional>
#include <immintrin.h>  // the probe's streaming stores (AVX2 baseline; AVX-512 in stream_fill_64)
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <utility>

#include "apps/cli.h"
#include "bench/roofline.h"
#include "core/buffer.h"
#include "core/cpu.h"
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
  std::string obs = "auto";  // the observations' form: auto (rows where they pay, obs_rows_chosen), rows, dense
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

// CPU time of the whole process (every thread), in seconds.
double process_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

constexpr double kSliceSeconds = 0.1;  // one timed slice of a point (and of its baseline)

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

// One measured point: E envs on a pool of T workers. Records `steps` random valid actions from
// seed 1, then replays them (reset + steps, over and over) in timed slices; only steps are timed.
class Replay {
 public:
  Replay(const EnvOptions& o, int threads, const BenchEnvArgs& a)
      : pool_(threads), env_(make_vecenv(o, &pool_)), slot_(env_->spec(), o.num_envs, a.graph, obs_rows_chosen(env_->spec(), a.obs)),
        steps_(a.steps) {
    record();
  }

  // Steps until at least `seconds` of stepping are timed; returns the slice's env steps/s. The
  // process CPU clock is read around the slice and its resets only: it is a system call (~1.4 us
  // on the session-10 VM), and two per step lengthened the gap between steps past the pool
  // worker's spin, so the worker slept and its wake-up landed inside the next timed step.
  double slice(double seconds) {
    double t = 0, reset_cpu = 0;
    int64_t n = 0;
    const double c0 = process_cpu_seconds();
    while (t < seconds) {
      if (next_ == 0) {
        const double r0 = process_cpu_seconds();
        env_->reset(1, slot_.out);
        reset_cpu += process_cpu_seconds() - r0;
      }
      const ActionsIn in = actions(next_);
      const auto t0 = std::chrono::steady_clock::now();
      env_->step(in, slot_.out);
      t += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      n += slot_.E;
      if (slot_.cap > 0) nonzeros_ += step_nonzeros_[next_];
      next_ = (next_ + 1) % steps_;
    }
    cpu_ += process_cpu_seconds() - c0 - reset_cpu;
    timed_ += t;
    env_steps_ += n;
    last_seconds_ = t;
    return static_cast<double>(n) / t;
  }

  ThreadPool& pool() { return pool_; }
  VecEnv& env() { return *env_; }
  const VecEnv& env() const { return *env_; }
  const StepBuffers& outputs() const { return slot_; }
  double timed() const { return timed_; }
  double last_seconds() const { return last_seconds_; }
  int64_t env_steps() const { return env_steps_; }                                // timed
  int64_t recorded_env_steps() const { return int64_t{slot_.E} * steps_; }          // untimed
  bool rows() const { return slot_.cap > 0; }
  // the rows form's mean nonzeros per env step over the timed steps (0: dense form)
  double nonzeros_per_env_step() const { return env_steps_ > 0 ? static_cast<double>(nonzeros_) / static_cast<double>(env_steps_) : 0; }
  double env_steps_per_s() const { return timed_ > 0 ? static_cast<double>(env_steps_) / timed_ : 0; }
  // per second of the process's CPU time during the slices' steps (all its threads, the pool's
  // waits included; resets excluded): on a shared machine the other processes' load does not count
  double env_steps_per_cpu_s() const { return cpu_ > 0 ? static_cast<double>(env_steps_) / cpu_ : 0; }

 private:
  // the nonzeros the last step wrote, from each env's row offsets
  int64_t count_nonzeros() const {
    int64_t n = 0;
    for (int e = 0; e < slot_.E; ++e) n += slot_.obs_rp[static_cast<size_t>(e) * (slot_.A + 1) + slot_.A];
    return n;
  }
  ActionsIn actions(int t) const {
    ActionsIn in;
    if (env_->spec().discrete) in.discrete = &disc_[per_step() * t];
    else in.continuous = &cont_[per_step() * t];
    return in;
  }
  size_t per_step() const {
    const EnvSpec& s = env_->spec();
    return static_cast<size_t>(slot_.E) * s.n_agents * (s.discrete ? 1 : s.action_dim);
  }
  void record() {
    const EnvSpec& s = env_->spec();
    const int K = s.action_dim;
    Rng rng(42, rng_stream(RngDomain::Test, 7));
    const size_t per = per_step();
    if (s.discrete) disc_.resize(per * steps_);
    else cont_.resize(per * steps_);
    env_->reset(1, slot_.out);
    for (int t = 0; t < steps_; ++t) {
      if (s.discrete) {
        int32_t* act = &disc_[per * t];
        for (size_t i = 0; i < per; ++i) {
          const uint8_t* av = &slot_.avail[i * K];
          int n = 0;
          for (int k = 0; k < K; ++k) n += av[k];
          int pick = static_cast<int>(rng.below(static_cast<uint32_t>(n)));
          for (int k = 0; k < K; ++k)
            if (av[k] && pick-- == 0) {
              act[i] = k;
              break;
            }
        }
      } else {
        for (size_t i = 0; i < per; ++i) cont_[per * t + i] = rng.uniform(-1.0f, 1.0f);
      }
      env_->step(actions(t), slot_.out);
      if (slot_.cap > 0) step_nonzeros_.push_back(count_nonzeros());
    }
  }

  ThreadPool pool_;
  std::unique_ptr<VecEnv> env_;
  StepBuffers slot_;  // caller-owned outputs for the batch
  int steps_;
  std::vector<int32_t> disc_;  // (steps, E, A) recorded discrete actions
  std::vector<float> cont_;    // (steps, E, A, K) recorded continuous actions
  int next_ = 0;               // next recorded step to replay (0: reset first)
  double timed_ = 0, last_seconds_ = 0, cpu_ = 0;
  int64_t env_steps_ = 0;
  // rows form: the nonzeros of each recorded step, counted from the outputs as it is recorded (a
  // replay from the same reset and actions writes the same rows); read back between the timed
  // steps, where reading the outputs themselves made the workers' next writes to them cost
  // cache-line transfers (3m 2 threads 3.2 M instead of 3.7 M env steps/s)
  std::vector<int64_t> step_nonzeros_;
  int64_t nonzeros_ = 0;  // rows form: nonzeros written by the timed steps
};

// Bytes of the observations and the state one env step writes: dense (A O + S) floats; rows form
// the state, the A + 1 row offsets and 8 bytes per nonzero (column + value; the mean over the
// timed steps; each env's block goes out in whole 64-byte lines, <= 120 bytes more, not counted).
double obs_state_bytes(const Replay& rep) {
  const EnvSpec& s = rep.env().spec();
  const double st = static_cast<double>(s.state_dim) * sizeof(float);
  if (!rep.rows()) return (static_cast<double>(s.n_agents) * s.obs_dim) * sizeof(float) + st;
  return st + (s.n_agents + 1.0) * sizeof(int32_t) + rep.nonzeros_per_env_step() * (sizeof(int32_t) + sizeof(float));
}

// One worker's share [lo, hi) of the probe in 64-byte streaming stores: the widest the CPU has
// on AVX-512 (this file is compiled for the AVX2 baseline, so the function names its own ISA).
__attribute__((target("avx512f"))) void stream_fill_64(float* p, int64_t lo, int64_t hi, float v) {
  const __m512 x = _mm512_set1_ps(v);
  for (int64_t i = lo; i < hi; i += 16) _mm512_stream_ps(p + i, x);
  _mm_sfence();
}

// The same in 32-byte streaming stores (AVX2 CPUs).
void stream_fill_32(float* p, int64_t lo, int64_t hi, float v) {
  const __m256 x = _mm256_set1_ps(v);
  for (int64_t i = lo; i < hi; i += 8) _mm256_stream_ps(p + i, x);
  _mm_sfence();
}

// Bytes per store of the write probe: 64 where the CPU has AVX-512 (whatever MATGAT_SIMD caps
// the kernels to: the ceiling is the machine's), else 32.
int probe_store_bytes() { return detected_simd() == SimdLevel::Avx512 ? 64 : 32; }

// Store bandwidth of the pool's workers, in GB/s: each streams its static share of buf with
// non-temporal stores of the widest width the CPU has (probe_store_bytes), one pass per entry:
// {first, second}. buf is far larger than the last-level cache, so the stores reach memory. The
// first pass, right after a slice of the env, runs with buf's address translations cold (64 MiB
// in 4 KB pages: 16 K page walks, whose entries the env's outputs evicted - 143 MB a step on
// 27m_vs_30m x 1024); on the session-14 VM (nested paging) such a pass streamed ~23 GB/s on one
// core where the next streamed ~41 (with huge pages the cold pass ~38), so the ceiling takes the
// second pass: the env's outputs, rewritten every step, stream with warm translations. Until session 11 the probe used
// 32-byte stores on every CPU, below what an AVX-512 machine writes (and the sim writes with).
std::pair<double, double> streaming_write_gbs(ThreadPool& pool, Buffer<float>& buf) {
  const int64_t n = static_cast<int64_t>(buf.size()) / 16 * 16;
  const int W = pool.size();
  const bool wide = probe_store_bytes() == 64;
  auto body = [&](int w) {
    const auto [lo, hi] = static_chunk(n / 16, W, w);
    const float v = static_cast<float>(w + 1);
    if (wide) stream_fill_64(buf.data(), lo * 16, hi * 16, v);
    else stream_fill_32(buf.data(), lo * 16, hi * 16, v);
  };
  double gbs[2];
  for (double& g : gbs) {
    const auto t0 = std::chrono::steady_clock::now();
    pool.run(FunctionRef<void(int)>(body));
    const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    g = static_cast<double>(n) * sizeof(float) / t * 1e-9;
  }
  return {gbs[0], gbs[1]};
}

// Bytes of each worker's own buffer in the cache probe: larger than a core's L1, well inside its
// L2 (1 MiB on Zen 5), so the probe's stores stay in the core's own caches.
constexpr size_t kCacheProbeBytes = size_t{256} << 10;
constexpr int kCacheProbePasses = 256;  // 64 MiB of stores per worker, ~0.3 ms on the session-18 VM

// Store bandwidth of the pool's workers into their own cache-resident buffers, in GB/s summed over
// workers: plain 32-byte stores, kCacheProbePasses passes over kCacheProbeBytes (bufs: one per
// worker), each worker timing its own passes from a common start. The workers share nothing, so
// where each vCPU has a core to itself the rate at T workers is T times the rate at 1; the T / 1
// ratio in the same rounds is the scaling the host allowed cached stores - what 3m's output
// writers do - while the env's ratio was measured (session 18: a standalone 384 KiB private store
// loop read 1.31-1.36 at 2 / 1 threads in one lock hold and 1.93-1.99 in the next).
double cache_store_gbs(ThreadPool& pool, std::vector<Buffer<float>>& bufs) {
  const int W = pool.size();
  std::atomic<int> arrived{0};
  std::vector<double> secs(static_cast<size_t>(W));
  auto body = [&](int w) {
    float* p = bufs[static_cast<size_t>(w)].data();
    const size_t n = bufs[static_cast<size_t>(w)].size();
    __m256 v = _mm256_set1_ps(static_cast<float>(w + 1));
    // every worker starts when all have arrived (a sleeping worker's wake-up is not timed), and
    // times its own passes
    arrived.fetch_add(1, std::memory_order_acq_rel);
    while (arrived.load(std::memory_order_acquire) < W) _mm_pause();
    const auto t0 = std::chrono::steady_clock::now();
    for (int pass = 0; pass < kCacheProbePasses; ++pass) {
      for (size_t i = 0; i < n; i += 8) _mm256_store_ps(p + i, v);
      v = _mm256_add_ps(v, v);  // a new value each pass (the stores are not dead)
    }
    secs[static_cast<size_t>(w)] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  pool.run(FunctionRef<void(int)>(body));
  double gbs = 0;
  for (const double t : secs) gbs += static_cast<double>(kCacheProbeBytes) * kCacheProbePasses / t * 1e-9;
  return gbs;
}

// A baseline measured on a point's own workers right after each of its slices: given the pool
// and seconds, runs that long and returns its rate (cheetah: a plain mj_step loop).
using Baseline = std::function<double(ThreadPool&, double)>;

// Every thread count of one (env, E), measured in rounds: each round runs one ~0.1 s slice of
// every point (and of its baseline right after it), so the thread-count ratios and the baseline
// ratios compare slices taken on the same machine state. This VM's speed drifts by tens of
// percent within seconds, far more than the differences we measure; medians over rounds.
struct Point {
  std::unique_ptr<Replay> rep;
  std::vector<double> rate;           // (rounds) env steps/s of each slice
  std::vector<double> baseline_rate;  // (rounds) the baseline's rate right after each slice
  std::vector<double> write_gbs;      // (rounds) streaming_write_gbs' second pass on the point's workers after each slice
  std::vector<double> write_gbs_cold; // (rounds) its first pass (address translations cold)
  std::vector<double> cache_gbs;      // (rounds) cache_store_gbs on the point's workers after each slice
};

std::vector<Point> measure_points(const EnvOptions& o, const std::vector<int>& threads, const BenchEnvArgs& a,
                                  const Baseline& baseline, Buffer<float>& probe) {
  std::vector<Point> pts;
  for (const int T : threads) pts.push_back(Point{std::make_unique<Replay>(o, T, a), {}, {}, {}, {}, {}});
  std::vector<Buffer<float>> cache_bufs;  // (max threads) cache_store_gbs' per-worker buffers
  for (int w = 0; w < *std::max_element(threads.begin(), threads.end()); ++w) cache_bufs.emplace_back(kCacheProbeBytes / sizeof(float));
  auto unfinished = [&] {
    return std::any_of(pts.begin(), pts.end(), [&](const Point& p) { return p.rep->timed() < a.seconds; });
  };
  while (unfinished())
    for (Point& p : pts) {
      p.rate.push_back(p.rep->slice(std::min(kSliceSeconds, a.seconds)));
      if (baseline) p.baseline_rate.push_back(baseline(p.rep->pool(), p.rep->last_seconds()));
      const auto [cold, warm] = streaming_write_gbs(p.rep->pool(), probe);
      p.write_gbs_cold.push_back(cold);
      p.write_gbs.push_back(warm);
      p.cache_gbs.push_back(cache_store_gbs(p.rep->pool(), cache_bufs));
    }
  return pts;
}

// Bytes of every output one env step writes (the obs + state of `bytes`, the avail masks, active,
// reward, the done flags, EpisodeInfo and the graph CSR: A row offsets and the last step's edges per
// env), as the caller's buffers receive them; for the rate these bytes imply beside the obs + state.
double all_output_bytes(const Replay& rep) {
  const StepBuffers& b = rep.outputs();
  const double E = b.E;
  double v = obs_state_bytes(rep);
  v += static_cast<double>(b.avail.size() + b.active.size()) / E + sizeof(float) + 2 + sizeof(EpisodeInfo);
  if (!b.row_ptr.empty()) v += (static_cast<double>(b.A) + static_cast<double>(b.row_ptr.back()) / E) * sizeof(int32_t);
  return v;
}

// Median over rounds of num[i] / den[i] (0 where den[i] is 0).
double median_ratio(const std::vector<double>& num, const std::vector<double>& den) {
  std::vector<double> r;
  for (size_t i = 0; i < num.size() && i < den.size(); ++i) r.push_back(den[i] > 0 ? num[i] / den[i] : 0);
  return median(r);
}

#ifdef MATGAT_HAVE_COMBAT
// rays per env step from the measured replay, and Embree's share of step time from a short
// replay of the same point with profile=1 (which times every ray packet)
void add_embree_figures(const EnvOptions& o, int threads, const BenchEnvArgs& a, Replay& rep, nlohmann::ordered_json& r,
                        std::string& extra) {
  combat::CombatSim* sim = combat_sim_of(&rep.env());
  if (!sim) return;
  const int64_t all_steps = rep.env_steps() + rep.recorded_env_steps();
  const double rays = static_cast<double>(sim->stats().rays) / static_cast<double>(all_steps);
  EnvOptions p = o;
  p.kv.emplace_back("profile", "1");
  BenchEnvArgs b = a;
  b.seconds = std::min(a.seconds, 0.3);
  Replay prof(p, threads, b);
  prof.slice(b.seconds);
  // embree_seconds is summed over workers and covers the recording pass too
  const int64_t prof_steps = prof.env_steps() + prof.recorded_env_steps();
  const double all = prof.timed() * static_cast<double>(prof_steps) / static_cast<double>(prof.env_steps()) * threads;
  const double share = combat_sim_of(&prof.env())->stats().embree_seconds / all;
  r["rays_per_env_step"] = rays;
  r["embree_share_of_step"] = share;
  char buf[96];
  std::snprintf(buf, sizeof buf, ", rays/step %.3f, embree %.2f%% of step", rays, 100 * share);
  extra += buf;
}
#endif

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
    obs_rows_chosen(make_vecenv(o, nullptr)->spec(), a.obs);  // --obs rows needs an env with the nonzeros form
  }
  const int max_threads = *std::max_element(threads.begin(), threads.end());
  ThreadPool roof_pool(max_threads);
  const Roofline roof = measure_roofline(roof_pool, 0.5);
  Buffer<float> probe(size_t{64} << 18);  // 64 MiB, 8x this VM's L3; zeroed, so its pages are mapped
  nlohmann::ordered_json j;
  j["machine"] = {{"threads", max_threads}, {"simd", roof.simd}, {"write_gbs", roof.write_gbs}, {"triad_gbs", roof.triad_gbs},
                  {"write_probe_store_bytes", probe_store_bytes()}};
  j["seconds_per_point"] = a.seconds;
  j["graph"] = a.graph;
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  if (!a.json)
    std::printf("%-22s %7s %3s %5s %13s %14s %8s %11s %8s %13s %7s %6s %6s %s\n", "env", "envs", "thr", "obs", "env_steps/s",
                "agent_steps/s", "B/step", "obs+st GB/s", "wr GB/s", "wr_ceiling/s", "of_ceil", "2t/1t", "cache", "extra");
  for (const auto& id : ids) {
    for (const int E : envs) {
      EnvOptions o;
      o.id = id;
      o.num_envs = E;
      o.kv = kv;
      Baseline baseline;
#ifdef MATGAT_HAVE_CHEETAH
      if (id == "cheetah") baseline = [](ThreadPool& pool, double sec) { return cheetah_raw_mj_step_rate(pool, sec); };
#endif
      std::vector<Point> pts = measure_points(o, threads, a, baseline, probe);
      for (size_t k = 0; k < pts.size(); ++k) {
        Replay& rep = *pts[k].rep;
        const int T = threads[k];
        const EnvSpec& spec = rep.env().spec();
        const double rate = rep.env_steps_per_s();
        const double bytes = obs_state_bytes(rep);
        const char* form = rep.rows() ? "rows" : "dense";
        const double gbs = rate * bytes * 1e-9;
        const double vs_first = median_ratio(pts[k].rate, pts[0].rate);  // per round
        const double host_vs_first = median_ratio(pts[k].cache_gbs, pts[0].cache_gbs);  // the cache probe's, same rounds
        // the env steps/s at which the obs + state stores alone would use all of the write
        // bandwidth measured on these workers in the same rounds (an upper bound on the rate)
        const double wr = median(pts[k].write_gbs);
        const double ceiling = wr * 1e9 / bytes;
        nlohmann::ordered_json r;
        r["env"] = id;
        r["envs"] = E;
        r["threads"] = T;
        r["obs_form"] = form;
        r["obs_dim"] = spec.obs_dim;
        r["obs_row_nnz"] = spec.obs_row_nnz;
        r["obs_nonzeros_per_env_step"] = rep.nonzeros_per_env_step();
        r["state_dim"] = spec.state_dim;
        r["env_steps_per_s"] = rate;
        r["env_steps_per_cpu_s"] = rep.env_steps_per_cpu_s();
        r["agent_steps_per_s"] = rate * spec.n_agents;
        r["obs_state_gbs"] = gbs;
        r["fraction_of_write_bw"] = roof.write_gbs > 0 ? gbs / roof.write_gbs : 0;
        r["obs_state_bytes_per_env_step"] = bytes;
        const double all_bytes = all_output_bytes(rep);
        r["all_output_bytes_per_env_step"] = all_bytes;
        r["write_gbs_at_threads"] = wr;
        r["write_gbs_cold_at_threads"] = median(pts[k].write_gbs_cold);
        r["write_ceiling_env_steps_per_s"] = ceiling;
        r["fraction_of_write_ceiling"] = rate / ceiling;
        r["ratio_to_first_thread_count"] = vs_first;
        r["cache_store_gbs_at_threads"] = median(pts[k].cache_gbs);
        r["cache_probe_ratio_to_first_thread_count"] = host_vs_first;
        r["rounds"] = pts[k].rate.size();
        std::string extra = cat("all outputs ", static_cast<int64_t>(all_bytes + 0.5), " B/step");
#ifdef MATGAT_HAVE_COMBAT
        add_embree_figures(o, T, a, rep, r, extra);
#endif
#ifdef MATGAT_HAVE_CHEETAH
        if (id == "cheetah") {
          // env steps x frame_skip over the plain mj_step loop's rate, median over the rounds
          const double raw = median(pts[k].baseline_rate);
          const double ratio = median_ratio(pts[k].rate, pts[k].baseline_rate) * cheetah::kFrameSkip;
          r["raw_mj_step_per_s"] = raw;
          r["env_vs_raw_mj_step"] = ratio;
          char buf[128];
          std::snprintf(buf, sizeof buf, ", raw mj_step/s %.0f, env*5/raw %.3f", raw, ratio);
          extra += buf;
        }
#endif
        if (!a.json)
          std::printf("%-22s %7d %3d %5s %13.0f %14.0f %8.0f %11.3f %8.2f %13.0f %7.3f %6.2f %6.2f %s\n", id.c_str(), E, T, form, rate,
                      rate * spec.n_agents, bytes, gbs, wr, ceiling, rate / ceiling, vs_first, host_vs_first, extra.c_str());
        rows.push_back(r);
      }
    }
  }
  j["results"] = rows;
  if (a.json) std::printf("%s\n", j.dump(2).c_str());
  else
    std::printf("machine write bandwidth %.1f GB/s (%d threads, %s); thread counts (and cheetah's raw loop) measured in "
                "alternating %.1f s slices, ratios are medians over the rounds\n"
                "obs = the observations' form (--obs: rows = their nonzeros, StepOut::obs_rows; dense); B/step = obs + state "
                "bytes per env step (rows: the state, the A + 1 row offsets and 8 bytes per nonzero, the mean nonzeros of "
                "the timed steps); wr GB/s = %d-byte streaming stores of the point's threads "
                "after each slice, the second of two passes (median; the first, with cold address translations, is JSON "
                "write_gbs_cold_at_threads); wr_ceiling/s = wr / B/step, the env steps/s those stores alone allow; of_ceil = "
                "env_steps/s / wr_ceiling/s; cache = the same T / first ratio of a store loop into each worker's own "
                "cache-resident 256 KiB after each slice (nothing shared: the scaling the host allowed in those rounds); all outputs = B/step + avail, active, reward, done flags, EpisodeInfo and the graph "
                "CSR (row offsets, the last step's edges) per env step\n",
                roof.write_gbs, max_threads, roof.simd, kSliceSeconds, probe_store_bytes());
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
  cmd->add_option("--obs", a->obs, "Observation form: auto (rows where they pay, as the trainer takes them; else dense), rows, dense")
      ->check(CLI::IsMember({"auto", "rows", "dense"}))
      ->capture_default_str();
  add_bool_flag(*cmd, "graph", a->graph, "Also write the agent graph CSR each step");
  add_bool_flag(*cmd, "json", a->json, "Print JSON");
  table.run[cmd] = [a] { return bench_env(*a); };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("bench", 20, matgat::add_bench_env);
