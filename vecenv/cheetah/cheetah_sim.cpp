#include "vecenv/cheetah/cheetah_sim.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <utility>

#include "core/error.h"
#include "core/thread_pool.h"
#include "vecenv/cheetah/cheetah_env.h"

namespace matgat::cheetah {
namespace {

// Sum of MuJoCo's warning counters (bad qpos/qvel/qacc, full contact or constraint lists, ...).
int warning_count(const mjData* d) {
  int n = 0;
  for (int i = 0; i < mjNWARNING; ++i) n += d->warning[i].number;
  return n;
}

bool finite_state(const mjModel* m, const mjData* d) {
  for (int i = 0; i < m->nq; ++i)
    if (!std::isfinite(d->qpos[i])) return false;
  for (int i = 0; i < m->nv; ++i)
    if (!std::isfinite(d->qvel[i]) || !std::isfinite(d->qacc[i])) return false;
  return true;
}

// What mj_step carries from one call to the next (MuJoCo's integration state: time, qpos, qvel,
// act, the solver's warm start, controls, applied forces, mocap, user data) and the warning
// counters the env reads after a step; everything else in mjData is recomputed by each mj_step.
void copy_step_state(const mjModel* m, const mjData* src, mjData* dst) {
  dst->time = src->time;
  mju_copy(dst->qpos, src->qpos, m->nq);
  mju_copy(dst->qvel, src->qvel, m->nv);
  mju_copy(dst->act, src->act, m->na);
  mju_copy(dst->qacc_warmstart, src->qacc_warmstart, m->nv);
  mju_copy(dst->ctrl, src->ctrl, m->nu);
  mju_copy(dst->qfrc_applied, src->qfrc_applied, m->nv);
  mju_copy(dst->xfrc_applied, src->xfrc_applied, 6 * m->nbody);
  mju_copy(dst->mocap_pos, src->mocap_pos, 3 * m->nmocap);
  mju_copy(dst->mocap_quat, src->mocap_quat, 4 * m->nmocap);
  mju_copy(dst->userdata, src->userdata, m->nuserdata);
  std::memcpy(dst->warning, src->warning, sizeof(src->warning));
}

// (v - mean(v)) / std(v) over the n elements (population std, as numpy's np.std); a constant
// vector only loses its mean.
void zscore(double* v, int n) {
  double mean = 0;
  for (int i = 0; i < n; ++i) mean += v[i];
  mean /= n;
  double var = 0;
  for (int i = 0; i < n; ++i) var += (v[i] - mean) * (v[i] - mean);
  const double sd = std::sqrt(var / n);
  const double inv = sd > 1e-12 ? 1.0 / sd : 1.0;
  for (int i = 0; i < n; ++i) v[i] = (v[i] - mean) * inv;
}

}  // namespace

CheetahEnv::CheetahEnv(const EnvOptions& opts, ThreadPool* pool)
    : cfg_(parse_cheetah_options(opts.kv)), m_(half_cheetah_model()), pool_(pool), n_envs_(opts.num_envs),
      env_offset_(opts.env_offset) {
  spec_.name = "cheetah";
  spec_.n_agents = kAgents;
  spec_.obs_dim = cheetah_obs_width(cfg_);
  spec_.state_dim = kStateDim;
  spec_.action_dim = 1;
  spec_.discrete = false;
  spec_.episode_limit = kEpisodeLimit;
  spec_.bootstrap_on_timeout = false;  // as MAT's default (no proper time limits); the trainer may override
  // masked agents: those driving a disabled actuator, when mask_disabled_obs is on
  for (int j = 0; j < kAgents; ++j) {
    agent_actuator_[j] = actuator_of_agent(cfg_, j);
    agent_masked_[j] = cfg_.mask_disabled_obs && actuator_disabled(cfg_, agent_actuator_[j]);
  }
  // Neighbours on the chain, sorted by label (= agent id order); graph rows add the self-loop.
  bool adjacent[kAgents][kAgents] = {};
  for (const auto& [a, b] : kChainEdges) adjacent[a][b] = adjacent[b][a] = true;
  nnz_per_env_ = 0;
  for (int j = 0; j < kAgents; ++j) {
    graph_row_len_[j] = 0;
    for (int k = 0; k < kAgents; ++k) {
      if (adjacent[j][k]) nbr_[j][nbr_count_[j]++] = k;
      const bool edge = k == j || (adjacent[j][k] && !agent_masked_[j] && !agent_masked_[k]);
      if (edge) graph_cols_[nnz_per_env_++] = k, ++graph_row_len_[j];
    }
  }
  env_data_.reserve(n_envs_);
  for (int e = 0; e < n_envs_; ++e) {
    env_data_.emplace_back(mj_makeData(m_));
    if (!env_data_.back()) throw Error(cat("cheetah: MuJoCo could not allocate mjData for env ", e));
  }
  env_rng_.resize(n_envs_);
  env_return_.assign(n_envs_, 0.0);
  env_length_.assign(n_envs_, 0);
  env_clipped_.assign(n_envs_, 0);
  env_clipped_total_.assign(n_envs_, 0);
  env_unstable_total_.assign(n_envs_, 0);
  worker_error_.resize(pool_ ? pool_->size() : 1);
  for (size_t w = 0; w < worker_error_.size(); ++w) {
    worker_data_.emplace_back(mj_makeData(m_));
    if (!worker_data_.back()) throw Error(cat("cheetah: MuJoCo could not allocate the mjData of worker ", w));
  }
}

template <typename F>
void CheetahEnv::for_each_env(F&& fn) {
  // Envs are independent (own mjData, own RNG, own output rows), so any worker may step any env:
  // the balanced form lets a core that finishes early take the other's last envs.
  auto one = [&](int w, int64_t e) {
    if (worker_error_[w]) return;
    try {
      fn(w, static_cast<int>(e));
    } catch (...) {
      worker_error_[w] = std::current_exception();
    }
  };
  if (pool_) pool_->parallel_for_balanced(n_envs_, one);
  else
    for (int e = 0; e < n_envs_; ++e) one(0, e);
  for (auto& err : worker_error_)
    if (err) std::rethrow_exception(std::exchange(err, nullptr));
}

void CheetahEnv::check_out(const StepOut& out) const {
  if (!out.obs || !out.reward || !out.terminated || !out.truncated || !out.info || !out.active)
    throw Error("cheetah: StepOut needs obs, reward, terminated, truncated, info and active buffers");
  if (out.graph.row_ptr) {
    if (out.graph.n_rows != n_envs_ * kAgents || !out.graph.col_idx ||
        out.graph.capacity < n_envs_ * nnz_per_env_)
      throw Error(cat("cheetah: graph buffer got n_rows=", out.graph.n_rows, " capacity=", out.graph.capacity,
                      ", expected n_rows=", n_envs_ * kAgents, " and capacity >= ", n_envs_ * nnz_per_env_));
  }
}

void CheetahEnv::reset_env(int e) {
  mjData* d = env_data_[e].get();
  Rng& rng = env_rng_[e];
  mj_resetData(m_, d);
  // gym half_cheetah.py reset_model: qpos0 + U(-0.1, 0.1), then 0.1 * N(0, 1) on qvel
  for (int i = 0; i < m_->nq; ++i) d->qpos[i] = m_->qpos0[i] + kResetNoise * (2.0 * rng.uniform_double() - 1.0);
  for (int i = 0; i < m_->nv; ++i) d->qvel[i] = kResetNoise * rng.normal();
  mj_forward(m_, d);
  env_return_[e] = 0;
  env_length_[e] = 0;
  env_clipped_[e] = 0;
}

void CheetahEnv::reset(uint64_t seed, const StepOut& out) {
  check_out(out);
  for (int e = 0; e < n_envs_; ++e) env_rng_[e] = Rng(seed, rng_stream(RngDomain::Env, env_offset_ + e));
  for_each_env([&](int, int e) {
    reset_env(e);
    out.reward[e] = 0;
    out.terminated[e] = 0;
    out.truncated[e] = 0;
    out.info[e] = EpisodeInfo{};
    write_outputs(e, out);
  });
  if (out.graph.row_ptr) out.graph.row_ptr[n_envs_ * kAgents] = n_envs_ * nnz_per_env_;
}

void CheetahEnv::step(const ActionsIn& actions, const StepOut& out) {
  if (!actions.continuous) throw Error("cheetah: step needs continuous actions (E, 6, 1)");
  check_out(out);
  const float* act = actions.continuous;  // (E, A, 1)
  // Reject NaN/Inf before any env moves, so a bad batch leaves every env untouched.
  for (int64_t i = 0; i < int64_t{n_envs_} * kAgents; ++i)
    if (!std::isfinite(act[i])) {
      const int e = static_cast<int>(i / kAgents), j = static_cast<int>(i % kAgents);
      throw Error(cat("cheetah: action of env ", e, " (global ", env_offset_ + e, ") agent ", j, " (",
                      kAgentJoints[j], ") is ", act[i], "; expected a finite number"));
    }
  for_each_env([&](int w, int e) { step_env(worker_data_[w].get(), e, act + int64_t{e} * kAgents, out); });
  if (out.graph.row_ptr) out.graph.row_ptr[n_envs_ * kAgents] = n_envs_ * nnz_per_env_;
}

void CheetahEnv::step_env(mjData* hot, int e, const float* act, const StepOut& out) {
  mjData* d = env_data_[e].get();
  // controls: clip to [-1, 1] (counted), the disabled actuator gets exactly 0 (MAT's faulty_action)
  double sq = 0;
  int clipped = 0;
  for (int j = 0; j < kAgents; ++j) {
    const float a = act[j];  // (1)
    const float c = std::clamp(a, -1.0f, 1.0f);
    clipped += c != a;
    const int u = agent_actuator_[j];
    if (actuator_disabled(cfg_, u)) {
      d->ctrl[u] = 0;
      continue;
    }
    d->ctrl[u] = c;
    // gym's cost uses the raw action; capped at |a| = 1e6 so any finite action keeps a finite reward
    const double r = std::clamp(static_cast<double>(a), -1e6, 1e6);
    sq += r * r;
  }
  // physics: frame_skip mj_steps in the worker's hot mjData with the env's step state copied in
  // and back out (the env's working set between visits is then < 1 KB, not MuJoCo's ~25 KB of
  // per-step arrays, which at 256 envs fell out of cache), then MuJoCo's warnings and the state's
  // finiteness (the counters start at 0 each episode: mj_resetData clears them, and any warning
  // ends it)
  const double x_before = d->qpos[0];
  copy_step_state(m_, d, hot);
  for (int k = 0; k < kFrameSkip; ++k) mj_step(m_, hot);
  const bool unstable = warning_count(hot) > 0 || !finite_state(m_, hot);
  copy_step_state(m_, hot, d);
  // reward: forward velocity minus control cost; an unstable step gets no velocity term
  // (MuJoCo has already reset the state, so x_after is meaningless)
  const double forward = unstable ? 0.0 : (d->qpos[0] - x_before) / kDt;
  const double reward = forward - kCtrlCostWeight * sq;
  env_return_[e] += reward;
  env_length_[e] += 1;
  env_clipped_[e] += clipped;
  env_clipped_total_[e] += clipped;
  out.reward[e] = static_cast<float>(reward);
  out.terminated[e] = 0;
  out.truncated[e] = 0;
  out.info[e] = EpisodeInfo{};
  // episode end: truncated by the time limit or by instability (never a silent reset)
  if (unstable || env_length_[e] >= kEpisodeLimit) {
    EpisodeInfo& info = out.info[e];
    info.episode_return = static_cast<float>(env_return_[e]);
    info.episode_length = env_length_[e];
    info.finished = 1;
    info.timeout = !unstable;
    info.sim_unstable = unstable;
    info.invalid_actions = env_clipped_[e];
    out.truncated[e] = 1;
    env_unstable_total_[e] += unstable;
    if (auto_reset_) reset_env(e);
  }
  write_outputs(e, out);
}

void CheetahEnv::agent_obs(const mjData* d, int j, double* v) const {
  const int local_w = cheetah_local_width(cfg_.obsk);
  const int pre_w = local_w + (cfg_.globals ? 5 : 0);  // local, globals, pad
  int n = 0;
  // distance 0: own qpos and qvel; distance 1 (obsk = 1): neighbours' qpos, sorted by label
  v[n++] = d->qpos[kAgentQpos[j]];
  v[n++] = d->qvel[kAgentQpos[j]];
  if (cfg_.obsk == 1)
    for (int k = 0; k < nbr_count_[j]; ++k) v[n++] = d->qpos[kAgentQpos[nbr_[j][k]]];
  // MAT's globals: qpos of root_y, root_z (root_x suppressed), then qvel of root_x, root_y, root_z
  if (cfg_.globals) {
    v[n++] = d->qpos[2];
    v[n++] = d->qpos[1];
    v[n++] = d->qvel[0];
    v[n++] = d->qvel[2];
    v[n++] = d->qvel[1];
  }
  while (n < pre_w) v[n++] = 0;  // zero pad to the widest agent
  if (agent_masked_[j]) std::fill(v, v + pre_w, 0.0);
  if (cfg_.agent_id)
    for (int k = 0; k < kAgents; ++k) v[n++] = k == j;
  if (cfg_.zscore) zscore(v, n);
}

void CheetahEnv::observe(int e, float* obs, float* state) const {
  const mjData* d = env_data_[e].get();
  const int o = spec_.obs_dim;
  double v[32];
  for (int j = 0; j < kAgents; ++j) {
    agent_obs(d, j, v);
    for (int k = 0; k < o; ++k) obs[j * o + k] = static_cast<float>(v[k]);  // (A, O)
  }
  if (!state) return;
  // gym's 17-dim obs: qpos[1:9] then qvel[0:9]
  for (int i = 0; i < 8; ++i) v[i] = d->qpos[i + 1];
  for (int i = 0; i < 9; ++i) v[8 + i] = d->qvel[i];
  if (cfg_.zscore) zscore(v, kStateDim);
  for (int i = 0; i < kStateDim; ++i) state[i] = static_cast<float>(v[i]);  // (S)
}

void CheetahEnv::write_outputs(int e, const StepOut& out) const {
  observe(e, out.obs + int64_t{e} * kAgents * spec_.obs_dim, out.state ? out.state + int64_t{e} * kStateDim : nullptr);
  std::fill(out.active + int64_t{e} * kAgents, out.active + int64_t{e + 1} * kAgents, uint8_t{1});
  if (out.graph.row_ptr) write_graph_rows(e, out);
}

void CheetahEnv::write_graph_rows(int e, const StepOut& out) const {
  int32_t pos = e * nnz_per_env_;
  const int32_t base = e * kAgents;
  int c = 0;
  for (int j = 0; j < kAgents; ++j) {
    out.graph.row_ptr[base + j] = pos;
    for (int k = 0; k < graph_row_len_[j]; ++k) out.graph.col_idx[pos++] = base + graph_cols_[c++];
  }
}

int64_t CheetahEnv::clipped_total() const {
  int64_t n = 0;
  for (auto c : env_clipped_total_) n += c;
  return n;
}

int64_t CheetahEnv::unstable_total() const {
  int64_t n = 0;
  for (auto c : env_unstable_total_) n += c;
  return n;
}

std::vector<std::pair<std::string, std::string>> CheetahEnv::describe() const {
  std::string joints, gears, agents;
  for (int a = 0; a < kAgents; ++a) {
    joints += cat(a ? "," : "", kActuatorNames[a]);
    gears += cat(a ? "," : "", m_->actuator_gear[6 * a]);
    agents += cat(a ? "," : "", kAgentJoints[a], "->", kActuatorNames[agent_actuator_[a]]);
  }
  double mass = 0;
  for (int b = 0; b < m_->nbody; ++b) mass += m_->body_mass[b];
  std::string layout = cfg_.obsk == 0 ? "own qpos,qvel" : "own qpos,qvel,neighbour qpos (by label)";
  if (cfg_.globals) layout += ",root qpos2,qpos1,qvel0,qvel2,qvel1";
  if (cfg_.obsk == 1) layout += ",zero pad";
  if (cfg_.agent_id) layout += ",agent one-hot[6]";
  if (cfg_.zscore) layout += "; z-scored per agent";
  return {{"mujoco", mj_versionString()},
          {"model", kModelName},
          {"joints", joints},
          {"actuator_gears", gears},
          {"agent_actuators", agents},
          {"actuator_map", cfg_.actuator_map == ActuatorMap::Mat ? "mat" : "mamujoco"},
          {"obsk", std::to_string(cfg_.obsk)},
          {"obs_layout", layout},
          {"state_layout", cfg_.zscore ? "qpos[1:9],qvel[0:9] zscored" : "qpos[1:9],qvel[0:9]"},
          {"disable_joint", disabled_joint_name(cfg_)},
          {"mask_disabled_obs", cfg_.mask_disabled_obs ? "1" : "0"},
          {"frame_skip", std::to_string(kFrameSkip)},
          {"timestep", cat(m_->opt.timestep)},
          {"dt", cat(kDt)},
          {"total_mass", cat(mass)},
          {"graph", cat("chain bfoot-bshin-bthigh-fthigh-fshin-ffoot + self-loops, nnz/env=", nnz_per_env_)}};
}

}  // namespace matgat::cheetah

namespace matgat {

std::unique_ptr<VecEnv> make_cheetah_env(const EnvOptions& opts, ThreadPool* pool) {
  return std::make_unique<cheetah::CheetahEnv>(opts, pool);
}

}  // namespace matgat
