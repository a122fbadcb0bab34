#include "train/trainer.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <thread>

#include "core/atomic_file.h"
#include "core/error.h"
#include "vecenv/obs_rows.h"

namespace matgat {

uint64_t mix_seed(uint64_t seed, uint64_t salt) {
  uint64_t z = seed + 0x9E3779B97F4A7C15ull * (salt + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

namespace {

enum Salt : uint64_t { kSaltInit = 1, kSaltEnvReset = 2, kSaltEval = 3, kSaltPolicy = 4, kSaltMinibatch = 5 };

double now_s() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
double wall_clock() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

EnvOptions env_options(const TrainConfig& c, int32_t n, uint64_t offset) {
  EnvOptions o;
  o.id = c.env;
  o.num_envs = n;
  o.env_offset = offset;
  o.kv = c.env_opts;
  for (const auto& j : c.disable_joint) o.kv.emplace_back("disable_joint", j);
  return o;
}

RolloutShape shape_of(const EnvSpec& s, const TrainConfig& c, int32_t T, int32_t E) {
  const int64_t cap = obs_rows_chosen(s, c.obs) ? obs_env_cap(s) : 0;  // the env's nonzeros form where it pays
  return {T, E, s.n_agents, s.obs_dim, s.action_dim, s.discrete, c.model == "mat-gat", cap};
}

int32_t eval_env_count(const TrainConfig& c) { return std::max(1, std::min(c.eval_episodes, 32)); }

// Test hooks of the dist tests, read from the environment (a run without them is unaffected):
//   MATGAT_TEST_SLOW=R:MS    rank R sleeps MS ms after every env step (a straggler)
//   MATGAT_TEST_HANG=R:P[:U] rank R hangs when it enters phase P in update U (default 1)
void read_test_hooks(int rank, int32_t* slow_ms, std::string* hang_phase, int64_t* hang_update) {
  if (const char* v = std::getenv("MATGAT_TEST_SLOW")) {
    int r = -1, ms = -1;
    if (std::sscanf(v, "%d:%d", &r, &ms) != 2 || ms < 0)
      throw Error(cat("MATGAT_TEST_SLOW='", v, "': expected RANK:MILLISECONDS"));
    if (r == rank) *slow_ms = ms;
  }
  if (const char* v = std::getenv("MATGAT_TEST_HANG")) {
    int r = -1;
    char p[32] = "";
    long long u = 1;
    if (std::sscanf(v, "%d:%31[a-z-]:%lld", &r, p, &u) < 2 || u < 1)
      throw Error(cat("MATGAT_TEST_HANG='", v, "': expected RANK:PHASE[:UPDATE]"));
    if (r == rank) *hang_phase = p, *hang_update = u;
  }
}

std::unique_ptr<VecEnv> build_env(const TrainConfig& c, int32_t n, uint64_t offset, ThreadPool* pool) {
  validate(c);
  return make_vecenv(env_options(c, n, offset), pool);
}

}  // namespace

Trainer::Trainer(const TrainConfig& cfg, const std::string& run_dir)
    : cfg_(cfg),
      run_dir_(run_dir),
      seed_(static_cast<uint64_t>(cfg.seed)),
      pool_(cfg.threads),
      comm_(&Communicator::world()),
      writes_(!run_dir.empty() && comm_->is_root()),
      env_(build_env(cfg, cfg.envs, static_cast<uint64_t>(comm_->rank()) * static_cast<uint64_t>(cfg.envs), &pool_)),
      shape_(shape_of(env_->spec(), cfg, cfg.rollout, cfg.envs)),
      buf_(shape_),
      mb_(shape_, static_cast<int32_t>(cfg.samples_per_update() / cfg.num_mini_batch)) {
  const EnvSpec& s = env_->spec();
  mb_size_ = static_cast<int32_t>(cfg.samples_per_update() / cfg.num_mini_batch);
  if (cfg.eval_episodes > 0) {
    // eval envs start at a global env index no training env uses
    eval_env_ = make_vecenv(env_options(cfg, eval_env_count(cfg), uint64_t{1} << 30), &pool_);
    eval_buf_ = std::make_unique<RolloutBuffer>(shape_of(s, cfg, 1, eval_env_count(cfg)));
  }
  ModelConfig mc;
  mc.kind = cfg.model;
  mc.n_agents = s.n_agents;
  mc.obs_dim = s.obs_dim;
  mc.action_dim = s.action_dim;
  mc.discrete = s.discrete;
  mc.n_embd = cfg.n_embd;
  mc.n_block = cfg.n_block;
  mc.n_head = cfg.n_head;
  mc.update_precision = cfg.update_precision;
  mc.init_seed = mix_seed(seed_, kSaltInit);
  const int32_t max_batch = std::max({mb_size_, cfg.envs, eval_env_count(cfg)});
  policy_ = make_policy(mc, max_batch, &pool_);
  perm_.resize(static_cast<size_t>(cfg.samples_per_update()));
  scratch_target_.resize(static_cast<size_t>(mb_size_) * s.n_agents);
  adam_.lr = cfg.lr;
  adam_.init(policy_->params().size());
  loss_params_.clip = cfg.clip;
  loss_params_.value_coef = cfg.value_loss_coef;
  loss_params_.entropy_coef = cfg.entropy_coef;
  loss_params_.huber_delta = cfg.huber_delta;
  loss_params_.use_huber = cfg.huber;
  loss_params_.use_clipped_value = cfg.clipped_value_loss;
  loss_params_.policy_active_masks = cfg.policy_active_masks;
  loss_params_.value_active_masks = cfg.value_active_masks;
  gae_params_ = {cfg.gamma, cfg.gae_lambda, cfg.bootstrap_on_timeout};
  tty_ = ::isatty(STDOUT_FILENO) && !std::getenv("CI");
  init_data_parallel();
  if (writes_) {
    std::filesystem::create_directories(run_dir_ + "/checkpoints");
    write_file_atomic(run_dir_ + "/config.json", config_to_json(cfg_));
  }
  reset_envs();
}

Trainer::~Trainer() = default;

void Trainer::init_data_parallel() {
  const int32_t T = shape_.T, E = shape_.E, M = cfg_.num_mini_batch, size = comm_->size();
  steps_ = T, mb_now_ = mb_size_, it_samples_ = global_samples();
  // DD-PPO: a rank stops early once `needed` other ranks are done; impossible (off) when that
  // takes every other rank and itself, e.g. 1 rank, or fraction 0.6 of 2 ranks
  const double needed = std::ceil(static_cast<double>(cfg_.preempt_fraction) * size - 1e-9);
  if (size > 1 && cfg_.preempt_fraction > 0 && cfg_.preempt_fraction < 1 && needed <= size - 1) {
    preempt_needed_ = std::max(1, static_cast<int32_t>(needed));
    race_ = std::make_unique<RolloutRace>(*comm_);
  }
  // a cut rollout keeps >= 25% of T (habitat-lab's short_rollout_threshold) and one sample per minibatch
  min_steps_ = std::min(T, std::max((T + 3) / 4, (M + E - 1) / E));
  read_test_hooks(comm_->rank(), &slow_ms_, &hang_phase_, &hang_update_);
}

void Trainer::phase(const char* name, bool waits_for_others) {
  if (dog_) waits_for_others ? dog_->wait(name) : dog_->enter(name);
  if (hang_phase_.empty() || hang_phase_ != name || working_update_ != hang_update_) return;
  std::fprintf(stderr, "rank %d: MATGAT_TEST_HANG: hanging in phase '%s' of update %lld\n", comm_->rank(), name,
               static_cast<long long>(working_update_));
  for (;;) std::this_thread::sleep_for(std::chrono::seconds(1));
}

void Trainer::reset_envs() { env_->reset(mix_seed(mix_seed(seed_, kSaltEnvReset), env_resets_), buf_.reset_out()); }

void Trainer::collect_rollout() {
  const int32_t T = shape_.T, E = shape_.E;
  t_sim_ = t_infer_ = 0;
  it_episodes_ = 0;
  it_wins_ = it_return_ = it_length_ = 0;
  const uint64_t policy_seed = mix_seed(seed_, kSaltPolicy);
  const uint64_t env_offset = static_cast<uint64_t>(comm_->rank()) * static_cast<uint64_t>(E);
  const int64_t vstep = update_ * T;  // vector steps taken before this rollout
  working_update_ = update_ + 1;
  phase("rollout");
  if (race_) race_->begin();
  int32_t t = 0;
  for (; t < T; ++t) {
    // DD-PPO preemption: enough other ranks are done, so this straggler stops here
    if (race_ && t >= min_steps_ && race_->done_ranks() >= preempt_needed_) break;
    const double t0 = now_s();
    const ActRng rng{policy_seed, env_offset, static_cast<uint64_t>(vstep + t)};
    policy_->act(E, buf_.dense_obs(t), buf_.avail(t), buf_.graph(t), rng, false, buf_.act_out(t));
    const double t1 = now_s();
    env_->step(buf_.actions_in(t), buf_.step_out(t));
    const double t2 = now_s();
    t_infer_ += t1 - t0;
    t_sim_ += t2 - t1;
    // episode statistics of the envs that finished on this step
    const EpisodeInfo* info = buf_.info_.data() + buf_.trans(t);
    for (int32_t e = 0; e < E; ++e) {
      if (!info[e].finished) continue;
      ++it_episodes_;
      it_wins_ += info[e].won;
      it_return_ += info[e].episode_return;
      it_length_ += info[e].episode_length;
    }
    if (slow_ms_ > 0) std::this_thread::sleep_for(std::chrono::milliseconds(slow_ms_));
  }
  steps_ = t;
  if (race_) race_->announce();
  // bootstrap values of the state after the last step (slot t: GAE of a cut rollout bootstraps
  // from the state where it stopped, as if the rollout had been t steps long)
  const double t0 = now_s();
  const ActRng rng{policy_seed, env_offset, static_cast<uint64_t>(vstep + t)};
  policy_->act(E, buf_.dense_obs(t), buf_.avail(t), buf_.graph(t), rng, true, buf_.act_out(t));
  t_infer_ += now_s() - t0;
  agree_on_rollout();
}

void Trainer::agree_on_rollout() {
  const int32_t T = shape_.T;
  mb_now_ = static_cast<int32_t>(static_cast<int64_t>(steps_) * shape_.E / cfg_.num_mini_batch);
  if (!race_) {
    it_samples_ = global_samples(), it_cut_ranks_ = 0, grad_weight_ = 1;
    return;
  }
  phase("rollout-sync", true);
  const double t0 = now_s();
  race_->finish();
  t_sync_ = now_s() - t0;
  // every rank does the same M minibatches per epoch, each of its own (possibly smaller) size;
  // weighting the gradients by minibatch size keeps every sample's weight what one big batch gives
  int64_t v[3] = {static_cast<int64_t>(steps_) * shape_.E, mb_now_, steps_ < T ? 1 : 0};  // samples, mb, cut
  comm_->allreduce_sum(v, 3);
  it_samples_ = v[0], it_cut_ranks_ = v[2];
  vn_weight_ = static_cast<double>(mb_now_) / static_cast<double>(v[1]);
  grad_weight_ = it_cut_ranks_ ? static_cast<float>(vn_weight_ * comm_->size()) : 1.0f;
  if (steps_ < T) ++cut_rollouts_, cut_steps_kept_ += steps_;
}

void Trainer::compute_targets() {
  phase("targets");
  const size_t all = (static_cast<size_t>(steps_) + 1) * shape_.E * shape_.A;
  if (cfg_.value_norm) vn_.denormalize(buf_.value_.data(), all, buf_.value_denorm_.data());
  else std::memcpy(buf_.value_denorm_.data(), buf_.value_.data(), all * sizeof(float));
  compute_gae(steps_, shape_.E, shape_.A, gae_params_, buf_.value_denorm_.data(), buf_.reward_.data(),
              buf_.terminated_.data(), buf_.truncated_.data(), buf_.returns_.data(), buf_.adv_.data());
  // advantage normalisation over every rank's buffer (MAT: the whole buffer, active agents only)
  const size_t n = static_cast<size_t>(steps_) * shape_.E * shape_.A;
  double sums[2];
  advantage_sums(buf_.adv_.data(), buf_.active_.data(), n, sums);
  phase("allreduce", true);
  comm_->allreduce_sum(sums, 2);
  if (sums[1] == 0) return;
  const double mean = sums[0] / sums[1];
  double sq = advantage_sq(buf_.adv_.data(), buf_.active_.data(), n, mean);
  comm_->allreduce_sum(&sq, 1);
  apply_advantage_norm(buf_.adv_.data(), n, mean, std::sqrt(sq / sums[1]));
}

void Trainer::guard_finite(std::span<const float> x, const char* what, int32_t epoch, int32_t mb) const {
  const std::string bad = non_finite_tensor(x, policy_->tensors());
  if (bad.empty()) return;
  throw Error(cat("non-finite ", what, " at update ", update_ + 1, " (epoch ", epoch, ", minibatch ", mb, "): ", bad,
                  "; the update was stopped and no parameters were saved"));
}

UpdateStats Trainer::update() {
  const double t0 = now_s();
  const int32_t n = steps_ * shape_.E;  // this rank's samples (T*E unless the rollout was cut)
  const int32_t mb_size = mb_now_;
  const size_t BA = static_cast<size_t>(mb_size) * shape_.A;
  const uint64_t mb_seed = mix_seed(seed_, kSaltMinibatch);
  t_allreduce_ = 0;
  UpdateStats s;
  int32_t steps = 0;
  // With one minibatch every epoch's is the whole batch, whose mean gradient does not depend on
  // the order: it is gathered once (epoch 0's order) and kept for the other epochs (at 27m_vs_30m
  // a gather copies ~0.5 GB)
  const bool whole_batch = cfg_.num_mini_batch == 1;
  for (int32_t epoch = 0; epoch < cfg_.ppo_epoch; ++epoch) {
    // a permutation per epoch (one minibatch: epoch 0's only); epoch k's blocks follow epoch k-1's
    const bool fresh = !whole_batch || epoch == 0;
    if (fresh)
      minibatch_permutation(mb_seed, static_cast<uint64_t>(update_), static_cast<uint64_t>(epoch) * (n / 4 + 1),
                            perm_.data(), n);
    for (int32_t m = 0; m < cfg_.num_mini_batch; ++m) {
      phase("update");
      if (fresh) mb_.gather(buf_, perm_.data() + static_cast<size_t>(m) * mb_size, mb_size, &pool_);
      // MAT updates the value normaliser with every minibatch's returns, then normalises them
      float* target = scratch_target_.data();
      if (cfg_.value_norm) {
        double mom[2];
        ValueNorm::moments(mb_.returns.data(), BA, &mom[0], &mom[1]);
        if (comm_->size() > 1) {
          phase("allreduce", true);
          if (it_cut_ranks_) {
            mom[0] *= vn_weight_, mom[1] *= vn_weight_;  // minibatch sizes differ: weight by size
            comm_->allreduce_sum(mom, 2);
          } else {
            comm_->allreduce_sum(mom, 2);
            mom[0] /= comm_->size(), mom[1] /= comm_->size();
          }
          phase("update");
        }
        vn_.update_moments(mom[0], mom[1]);
        vn_.normalize(mb_.returns.data(), BA, target);
      } else {
        std::memcpy(target, mb_.returns.data(), BA * sizeof(float));
      }
      // evaluate + loss gradient + backward in one pass, chunk by chunk; then the loss's statistics
      const PpoLossIn in{BA, shape_.kd(), mb_.logp.data(), mb_.old_logp.data(), mb_.entropy.data(), mb_.value.data(),
                         mb_.old_value.data(), target, mb_.adv.data(), mb_.active.data()};
      const PpoLossNorm nm = ppo_loss_norm(in, loss_params_);
      const size_t A = static_cast<size_t>(shape_.A);
      auto chunk_loss = [&](int32_t s0, int32_t s1) {
        ppo_loss_grad(in, loss_params_, nm, static_cast<size_t>(s0) * A, static_cast<size_t>(s1) * A,
                      mb_.dlogp.data(), mb_.dentropy.data(), mb_.dvalue.data());
      };
      std::span<float> g = policy_->grads();
      std::memset(g.data(), 0, g.size() * sizeof(float));
      policy_->evaluate_backward(mb_.eval_in(), {mb_.logp.data(), mb_.entropy.data(), mb_.value.data()},
                                 {mb_.dlogp.data(), mb_.dentropy.data(), mb_.dvalue.data()}, chunk_loss);
      const PpoLossOut lo = ppo_loss(in, loss_params_, nullptr, nullptr, nullptr);
      if (!std::isfinite(lo.loss))
        throw Error(cat("non-finite loss at update ", update_ + 1, " (epoch ", epoch, ", minibatch ", m,
                        "): policy ", lo.policy_loss, ", value ", lo.value_loss, ", entropy ", lo.entropy,
                        "; the update was stopped and no parameters were saved"));
      if (comm_->size() > 1) {  // decentralised distributed PPO
        if (grad_weight_ != 1.0f)
          for (float& x : g) x *= grad_weight_;
        phase("allreduce", true);
        const double ta = now_s();
        comm_->allreduce_mean(g.data(), g.size());
        t_allreduce_ += now_s() - ta;
        phase("update");
      }
      guard_finite(g, "gradient", epoch, m);
      const double gn = clip_grad_norm(g, cfg_.max_grad_norm);
      adam_.step(policy_->params(), g);
      guard_finite(policy_->params(), "parameter", epoch, m);
      s.loss += lo.loss, s.policy_loss += lo.policy_loss, s.value_loss += lo.value_loss, s.entropy += lo.entropy;
      s.approx_kl += lo.approx_kl, s.clipfrac += lo.clipfrac, s.grad_norm += gn;
      ++steps;
    }
  }
  // MAT reports the mean over the ppo_epoch x num_mini_batch steps
  const double k = steps > 0 ? 1.0 / steps : 0;
  s.loss *= k, s.policy_loss *= k, s.value_loss *= k, s.entropy *= k, s.approx_kl *= k, s.clipfrac *= k,
      s.grad_norm *= k;
  t_update_ = now_s() - t0;
  return s;
}

double Trainer::batch_loss() {
  const int32_t n = steps_ * shape_.E;
  const size_t BA = static_cast<size_t>(mb_now_) * shape_.A;
  for (int32_t i = 0; i < n; ++i) perm_[static_cast<size_t>(i)] = i;
  double total = 0;
  for (int32_t m = 0; m < cfg_.num_mini_batch; ++m) {
    mb_.gather(buf_, perm_.data() + static_cast<size_t>(m) * mb_now_, mb_now_, &pool_);
    float* target = scratch_target_.data();
    if (cfg_.value_norm) vn_.normalize(mb_.returns.data(), BA, target);
    else std::memcpy(target, mb_.returns.data(), BA * sizeof(float));
    policy_->evaluate(mb_.eval_in(), {mb_.logp.data(), mb_.entropy.data(), mb_.value.data()});
    const PpoLossIn in{BA, shape_.kd(), mb_.logp.data(), mb_.old_logp.data(), mb_.entropy.data(), mb_.value.data(),
                       mb_.old_value.data(), target, mb_.adv.data(), mb_.active.data()};
    total += ppo_loss(in, loss_params_, nullptr, nullptr, nullptr).loss;
  }
  return total / cfg_.num_mini_batch;
}

void Trainer::finish_iteration() {
  env_steps_ += it_samples_;
  episodes_ += it_episodes_;
  ++update_;
  buf_.carry_slot(steps_);
}

EvalSummary Trainer::evaluate(int32_t episodes) {
  std::vector<float> returns;
  std::vector<uint8_t> won;
  std::vector<int32_t> lengths;
  if (!eval_env_ || episodes <= 0) return {};
  RolloutBuffer& eb = *eval_buf_;
  const int32_t Ee = eb.shape().E;
  // each eval env plays its share of the episodes (the first ones it finishes), so short
  // episodes are not over-counted
  std::vector<int32_t> quota(static_cast<size_t>(Ee)), got(static_cast<size_t>(Ee), 0);
  for (int32_t e = 0; e < Ee; ++e) quota[static_cast<size_t>(e)] = episodes / Ee + (e < episodes % Ee ? 1 : 0);
  eval_env_->reset(mix_seed(seed_, kSaltEval), eb.reset_out());
  const int64_t limit = static_cast<int64_t>(std::max(env_->spec().episode_limit, 1)) * (episodes / Ee + 2) * 4;
  int32_t done = 0;
  for (int64_t step = 0; done < episodes && step < limit; ++step) {
    policy_->act(Ee, eb.dense_obs(0), eb.avail(0), eb.graph(0), ActRng{0, 0, static_cast<uint64_t>(step)}, true,
                 eb.act_out(0));
    eval_env_->step(eb.actions_in(0), eb.step_out(0));
    for (int32_t e = 0; e < Ee; ++e) {
      const EpisodeInfo& in = eb.info_[static_cast<size_t>(e)];
      if (!in.finished || got[static_cast<size_t>(e)] >= quota[static_cast<size_t>(e)]) continue;
      ++got[static_cast<size_t>(e)];
      ++done;
      returns.push_back(in.episode_return);
      won.push_back(in.won);
      lengths.push_back(in.episode_length);
    }
    eb.carry_last_slot();
  }
  return summarize_episodes(returns, won, lengths);
}

EnvOptions Trainer::eval_env_options() const { return env_options(cfg_, eval_env_count(cfg_), uint64_t{1} << 30); }
uint64_t Trainer::eval_seed() const { return mix_seed(seed_, kSaltEval); }

CheckpointData Trainer::snapshot() const {
  CheckpointData d;
  d.config_json = config_to_json(cfg_);
  d.update = update_;
  d.env_steps = env_steps_;
  d.episodes = episodes_;
  d.env_resets = env_resets_;
  d.seed = seed_;
  d.wall_seconds = wall_before_ + (start_wall_ > 0 ? now_s() - start_wall_ : 0);
  d.adam_step = adam_.steps();
  d.vn_mean = vn_.running_mean, d.vn_mean_sq = vn_.running_mean_sq, d.vn_debias = vn_.debias;
  Policy& p = const_cast<Policy&>(*policy_);
  d.params.assign(p.params().begin(), p.params().end());
  d.adam_m.assign(adam_.m().begin(), adam_.m().end());
  d.adam_v.assign(adam_.v().begin(), adam_.v().end());
  return d;
}

void Trainer::restore(const CheckpointData& d) {
  std::span<float> p = policy_->params();
  if (d.params.size() != p.size())
    throw Error(cat("checkpoint has ", d.params.size(), " parameters, the model built from its config has ", p.size()));
  std::memcpy(p.data(), d.params.data(), p.size() * sizeof(float));
  std::memcpy(adam_.m().data(), d.adam_m.data(), p.size() * sizeof(float));
  std::memcpy(adam_.v().data(), d.adam_v.data(), p.size() * sizeof(float));
  adam_.set_steps(d.adam_step);
  vn_.running_mean = d.vn_mean, vn_.running_mean_sq = d.vn_mean_sq, vn_.debias = d.vn_debias;
  update_ = d.update;
  env_steps_ = d.env_steps;
  episodes_ = d.episodes;
  env_resets_ = d.env_resets;
  seed_ = d.seed;
  wall_before_ = d.wall_seconds;
  reset_envs();
  if (writes_ && std::filesystem::exists(run_dir_ + "/progress.csv")) {
    history_ = read_progress_csv(run_dir_ + "/progress.csv", update_);
    write_progress_csv(run_dir_ + "/progress.csv", history_);
  }
}

void Trainer::save_checkpoint_now() {
  if (!writes_) return;
  save_checkpoint(checkpoint_path(run_dir_, update_), snapshot());
  prune_checkpoints(run_dir_, cfg_.keep_checkpoints);
}

void Trainer::record(const UpdateStats& u, double wall_update, const EvalSummary* ev) {
  // every rank's finished episodes
  double ep[4] = {static_cast<double>(it_episodes_), it_wins_, it_return_, it_length_};
  phase("allreduce", true);
  comm_->allreduce_sum(ep, 4);
  it_episodes_ = static_cast<int64_t>(ep[0]), it_wins_ = ep[1], it_return_ = ep[2], it_length_ = ep[3];
  MetricsRow r;
  r.update = update_;
  r.env_steps = env_steps_;
  r.wall_s = wall_before_ + now_s() - start_wall_;
  r.sps = wall_update > 0 ? static_cast<double>(it_samples_) / wall_update : 0;
  r.episodes = it_episodes_;
  const double ne = static_cast<double>(it_episodes_);
  r.win_rate = it_episodes_ ? it_wins_ / ne : NAN;
  r.episodic_return = it_episodes_ ? it_return_ / ne : NAN;
  r.episode_length = it_episodes_ ? it_length_ / ne : NAN;
  r.policy_loss = u.policy_loss, r.value_loss = u.value_loss, r.entropy = u.entropy;
  r.approx_kl = u.approx_kl, r.clipfrac = u.clipfrac, r.grad_norm = u.grad_norm;
  r.value_mean = vn_.mean();
  r.eval_win_rate = ev ? ev->win_rate : NAN;
  r.eval_return = ev ? ev->mean_return : NAN;
  r.t_sim = t_sim_, r.t_infer = t_infer_, r.t_update = t_update_;
  history_.push_back(r);
  if (!writes_) return;
  csv_.append(r);
  const double wt = wall_clock();
  const int64_t st = env_steps_;
  if (it_episodes_) tb_.add_scalar("charts/episodic_return", st, static_cast<float>(r.episodic_return), wt);
  if (it_episodes_) tb_.add_scalar("charts/episodic_length", st, static_cast<float>(r.episode_length), wt);
  if (it_episodes_ && env_->spec().name.rfind("smac:", 0) == 0)
    tb_.add_scalar("charts/win_rate", st, static_cast<float>(r.win_rate), wt);
  tb_.add_scalar("charts/SPS", st, static_cast<float>(r.sps), wt);
  tb_.add_scalar("losses/value_loss", st, static_cast<float>(u.value_loss), wt);
  tb_.add_scalar("losses/policy_loss", st, static_cast<float>(u.policy_loss), wt);
  tb_.add_scalar("losses/entropy", st, static_cast<float>(u.entropy), wt);
  tb_.add_scalar("losses/approx_kl", st, static_cast<float>(u.approx_kl), wt);
  tb_.add_scalar("losses/clipfrac", st, static_cast<float>(u.clipfrac), wt);
  tb_.add_scalar("losses/grad_norm", st, static_cast<float>(u.grad_norm), wt);
  if (ev) tb_.add_scalar("eval/win_rate", st, static_cast<float>(ev->win_rate), wt);
  if (ev) tb_.add_scalar("eval/episodic_return", st, static_cast<float>(ev->mean_return), wt);
  tb_.flush();
}

// Updates of the whole run: total_updates(), or more when preemption cut rollouts short.
int64_t Trainer::updates_estimate(const MetricsRow& r) const {
  const int64_t gs = global_samples(), left = std::max<int64_t>(cfg_.steps - r.env_steps, 0);
  return r.update + (left + gs - 1) / gs;
}

void Trainer::print_progress(const MetricsRow& r, bool final_line) {
  if (!cfg_.progress || !comm_->is_root()) return;
  const double done = static_cast<double>(r.env_steps - steps_at_start_);
  const double elapsed = r.wall_s - wall_before_;
  const double eta = done > 0 ? elapsed / done * static_cast<double>(std::max<int64_t>(cfg_.steps - r.env_steps, 0)) : 0;
  // episodes can span updates (cheetah: 1000 steps): show the latest finished ones
  if (std::isfinite(r.episodic_return)) shown_return_ = r.episodic_return, shown_win_ = r.win_rate;
  char line[512], win[32] = "";
  if (env_->spec().name.rfind("smac:", 0) == 0) std::snprintf(win, sizeof win, "  win %.2f", shown_win_);
  int n = std::snprintf(line, sizeof line, "update %lld/%lld  steps %lld  %.0f sps%s  ret %.2f  pi %.4f  v %.4f  ent %.3f  kl %.4f",
                        static_cast<long long>(r.update), static_cast<long long>(updates_estimate(r)),
                        static_cast<long long>(r.env_steps), r.sps, win, shown_return_, r.policy_loss,
                        r.value_loss, r.entropy, r.approx_kl);
  if (it_cut_ranks_ > 0 && n > 0 && n < static_cast<int>(sizeof line))
    n += std::snprintf(line + n, sizeof line - static_cast<size_t>(n), "  cut %lld/%d", static_cast<long long>(it_cut_ranks_),
                       comm_->size());
  if (std::isfinite(r.eval_win_rate) && n > 0 && n < static_cast<int>(sizeof line))
    n += win[0] ? std::snprintf(line + n, sizeof line - static_cast<size_t>(n), "  eval win %.2f ret %.2f",
                                r.eval_win_rate, r.eval_return)
                : std::snprintf(line + n, sizeof line - static_cast<size_t>(n), "  eval ret %.2f", r.eval_return);
  if (n > 0 && n < static_cast<int>(sizeof line))
    std::snprintf(line + n, sizeof line - static_cast<size_t>(n), "  ETA %dm%02ds", static_cast<int>(eta) / 60,
                  static_cast<int>(eta) % 60);
  if (tty_) std::printf("\r\033[K%s%s", line, final_line ? "\n" : "");
  else std::printf("%s\n", line);
  std::fflush(stdout);
}

void Trainer::check_replicas() {
  if (comm_->size() == 1) return;
  // every replica must hold the same parameters (same gradients, clip and Adam on every rank)
  phase("replica-check", true);
  const std::span<float> p = policy_->params();
  const uint32_t mine = crc32c(p.data(), p.size() * sizeof(float));
  uint32_t root = mine;
  comm_->broadcast(&root, sizeof root);
  const double kept = cut_rollouts_ ? 100.0 * static_cast<double>(cut_steps_kept_) / (cut_rollouts_ * shape_.T) : 100;
  std::printf("rank %d/%d: %lld updates, %lld rollouts cut by preemption (%.0f%% of their steps kept), parameters "
              "crc32c %08x\n",
              comm_->rank(), comm_->size(), static_cast<long long>(update_), static_cast<long long>(cut_rollouts_),
              kept, mine);
  std::fflush(stdout);
  if (comm_->any(mine != root))
    throw Error(cat("the ranks' parameter replicas differ after update ", update_, " (this is rank ", comm_->rank(),
                    "; compare the ranks' crc32c lines)"));
}

void Trainer::write_report(const EvalSummary* final_eval) {
  if (!writes_) return;
  const double wall = history_.empty() ? 0 : history_.back().wall_s;
  const std::string title = cat("matgat ", cfg_.model, " on ", cfg_.env, " (seed ", cfg_.seed, ")");
  const std::string path = run_dir_ + "/report.html";
  write_file_atomic(path, keep_replay_link(render_report(title, config_to_json(cfg_), history_, final_eval, wall), path));
}

void Trainer::run(const std::function<void(int64_t)>& after_update) {
  start_wall_ = now_s();
  steps_at_start_ = env_steps_;
  if (writes_) {
    csv_.open(run_dir_ + "/progress.csv");
    tb_.open(run_dir_);
  }
  install_stop_signal_handlers();
  if (cfg_.watchdog_seconds > 0) dog_ = std::make_unique<Watchdog>(*comm_, cfg_.watchdog_seconds);
  EvalSummary last_eval;
  bool have_eval = false;
  // until cfg.steps env steps over all ranks (the same count on every rank; without preemption
  // that is total_updates() updates)
  while (env_steps_ < cfg_.steps) {
    const double t0 = now_s();
    collect_rollout();
    compute_targets();
    const UpdateStats u = update();
    finish_iteration();
    const double wall_update = now_s() - t0;
    const bool last = env_steps_ >= cfg_.steps;
    EvalSummary ev;
    const bool do_eval = cfg_.eval_episodes > 0 &&
                         (last || (cfg_.eval_interval > 0 && update_ % cfg_.eval_interval == 0));
    phase("eval");
    if (do_eval) ev = evaluate(cfg_.eval_episodes), last_eval = ev, have_eval = true;
    record(u, wall_update, do_eval ? &ev : nullptr);
    print_progress(history_.back(), last);
    // checkpoint, then start fresh episodes from the next reset seed (a resume does the same)
    const bool saved = last || (cfg_.checkpoint_interval > 0 && update_ % cfg_.checkpoint_interval == 0);
    phase("checkpoint");
    if (saved) {
      ++env_resets_;
      save_checkpoint_now();
      reset_envs();
    }
    if (after_update) after_update(update_);
    // Ctrl-C / SIGTERM: every rank stops at this update, with a checkpoint to resume from (the
    // one just written when this update was a checkpoint update, so the resumed run continues
    // exactly as an uninterrupted one would)
    phase("stop-agreement", true);
    if (!last && comm_->any(stop_requested())) {
      phase("checkpoint");
      if (!saved) {
        ++env_resets_;
        save_checkpoint_now();
      }
      if (comm_->is_root())
        std::printf("\nstopped at update %lld; continue with: matgat train --resume %s\n",
                    static_cast<long long>(update_), run_dir_.c_str());
      break;
    }
  }
  check_replicas();
  if (dog_) dog_.reset();
  write_report(have_eval ? &last_eval : nullptr);
  csv_.close();
  tb_.close();
}

std::unique_ptr<Trainer> resume_trainer(const std::string& run_dir, int64_t steps_override, int32_t threads_override,
                                        const std::string& precision_override) {
  std::string chosen;
  const CheckpointData d = load_latest_checkpoint(run_dir, &chosen, [](const std::string& w) {
    std::fprintf(stderr, "matgat: warning: %s\n", w.c_str());
  });
  TrainConfig cfg = config_from_json(d.config_json, chosen, precision_override);
  if (steps_override > 0) cfg.steps = steps_override;
  if (threads_override > 0) cfg.threads = threads_override;
  cfg.run_dir = run_dir;
  auto t = std::make_unique<Trainer>(cfg, run_dir);
  t->restore(d);
  std::printf("resumed %s at update %lld (%lld env steps) from %s\n", run_dir.c_str(),
              static_cast<long long>(d.update), static_cast<long long>(d.env_steps), chosen.c_str());
  return t;
}

}  // namespace matgat
