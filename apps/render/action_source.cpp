#include "apps/render/action_source.h"

#include <cstdio>

#include "core/error.h"
#include "core/rng.h"
#ifdef MATGAT_HAVE_TRAINER
#include "train/checkpoint.h"
#include "train/config.h"
#include "train/trainer.h"
#endif

namespace matgat::render {
namespace {

class ScriptedSource final : public ActionSource {
 public:
  ScriptedSource(std::string policy, const EnvSpec& s, uint64_t seed)
      : policy_(std::move(policy)), A_(s.n_agents), K_(s.action_dim), discrete_(s.discrete), seed_(seed),
        rng_(seed, rng_stream(RngDomain::Policy, 0)) {}

  void choose(int E, const float*, const uint8_t* avail, CsrView, uint64_t, int32_t* discrete,
              float* continuous) override {
    if (!discrete_) {
      for (int i = 0; i < E * A_ * K_; ++i) continuous[i] = policy_ == "zero" ? 0.0f : rng_.uniform(-1.0f, 1.0f);
      return;
    }
    for (int i = 0; i < E * A_; ++i) {
      const uint8_t* av = avail + static_cast<size_t>(i) * K_;
      if (policy_ == "stop") {
        discrete[i] = av[1] ? 1 : 0;
        continue;
      }
      int n = 0;
      for (int k = 0; k < K_; ++k) n += av[k];
      int r = static_cast<int>(rng_.below(static_cast<uint32_t>(n)));
      for (int k = 0; k < K_; ++k)
        if (av[k] && r-- == 0) discrete[i] = k;
    }
  }
  void restart() override { rng_ = Rng(seed_, rng_stream(RngDomain::Policy, 0)); }
  std::string describe() const override { return policy_; }

 private:
  std::string policy_;
  int A_, K_;
  bool discrete_;
  uint64_t seed_;
  Rng rng_;
};

#ifdef MATGAT_HAVE_TRAINER
// A trainer's policy played greedily, as Trainer::evaluate plays it (same ActRng per step).
class TrainerSource : public ActionSource {
 public:
  TrainerSource(Trainer& t, std::string description) : trainer_(&t), description_(std::move(description)) {}

  void choose(int E, const float* obs, const uint8_t* avail, CsrView graph, uint64_t step, int32_t* discrete,
              float* continuous) override {
    const EnvSpec& s = trainer_->env_spec();
    logp_.resize(static_cast<size_t>(E) * s.n_agents * s.action_dim);
    value_.resize(static_cast<size_t>(E) * s.n_agents);
    ActOut out;
    out.actions = discrete;
    out.actions_cont = continuous;
    out.logp = logp_.data();
    out.value = value_.data();
    trainer_->policy().act(E, obs, avail, graph, ActRng{0, 0, step}, /*deterministic=*/true, out);
  }
  std::string describe() const override { return description_; }

 protected:
  TrainerSource() = default;
  Trainer* trainer_ = nullptr;
  std::string description_;

 private:
  std::vector<float> logp_, value_;  // (E, A, K), (E, A): act() writes them; the render ignores them
};

// A checkpoint behind the trainer's own construction (same model config, same env options).
class CheckpointSource final : public TrainerSource {
 public:
  CheckpointSource(const std::string& path, const std::string& want_env, CheckpointEnv* trained, int batch) {
    std::string chosen;
    const CheckpointData d = load_latest_checkpoint(path, &chosen, [](const std::string& w) {
      std::fprintf(stderr, "matgat: warning: %s\n", w.c_str());
    });
    TrainConfig cfg = config_from_json(d.config_json, chosen);
    if (!want_env.empty() && want_env != cfg.env)
      throw Error(cat("checkpoint '", chosen, "' was trained on ", cfg.env, ", not ", want_env));
    trained->env = cfg.env;
    trained->env_opts = cfg.env_opts;
    cfg.envs = batch;  // the model's buffers hold the render's batch
    cfg.num_mini_batch = 1;
    cfg.eval_episodes = 0;
    cfg.progress = false;
    cfg.disable_joint.clear();
    owned_ = std::make_unique<Trainer>(cfg, "");
    if (d.params.size() != owned_->policy().params().size())
      throw Error(cat("checkpoint '", chosen, "' holds ", d.params.size(), " parameters, the model for ", cfg.env,
                      " has ", owned_->policy().params().size()));
    owned_->restore(d);
    trainer_ = owned_.get();
    description_ = cat("checkpoint ", chosen, " (update ", d.update, ")");
  }

 private:
  std::unique_ptr<Trainer> owned_;
};
#endif

}  // namespace

std::unique_ptr<ActionSource> make_scripted_source(const std::string& policy, const EnvSpec& spec, uint64_t seed) {
  const bool ok = spec.discrete ? (policy == "random" || policy == "stop") : (policy == "random" || policy == "zero");
  if (!ok) throw_config_error("policy", policy, spec.discrete ? "random or stop (or --checkpoint)" : "random or zero (or --checkpoint)");
  return std::make_unique<ScriptedSource>(policy, spec, seed);
}

std::unique_ptr<ActionSource> make_checkpoint_source(const std::string& path, const std::string& want_env,
                                                     CheckpointEnv* trained, int batch) {
#ifdef MATGAT_HAVE_TRAINER
  return std::make_unique<CheckpointSource>(path, want_env, trained, batch);
#else
  (void)want_env, (void)trained, (void)batch;
  throw Error(cat("--checkpoint '", path, "': this build has no trainer (model/ and train/), so no checkpoint can be played"));
#endif
}

std::unique_ptr<ActionSource> make_trainer_source(Trainer& trainer, std::string description) {
#ifdef MATGAT_HAVE_TRAINER
  return std::make_unique<TrainerSource>(trainer, std::move(description));
#else
  (void)trainer, (void)description;
  throw Error("this build has no trainer (model/ and train/)");
#endif
}

}  // namespace matgat::render
