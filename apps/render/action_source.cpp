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
      : policy_(std::move(policy)), A_(s.n_agents), K_(s.action_dim), discrete_(s.discrete),
        rng_(seed, rng_stream(RngDomain::Policy, 0)) {}

  void choose(const float*, const uint8_t* avail, CsrView, uint64_t, int32_t* discrete, float* continuous) override {
    if (!discrete_) {
      for (int i = 0; i < A_ * K_; ++i) continuous[i] = policy_ == "zero" ? 0.0f : rng_.uniform(-1.0f, 1.0f);
      return;
    }
    for (int i = 0; i < A_; ++i) {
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
  std::string describe() const override { return policy_; }

 private:
  std::string policy_;
  int A_, K_;
  bool discrete_;
  Rng rng_;
};

#ifdef MATGAT_HAVE_TRAINER
// A trained policy behind the trainer's own construction (same model config, same env options),
// played greedily with the checkpoint's parameters.
class CheckpointSource final : public ActionSource {
 public:
  CheckpointSource(const std::string& path, const std::string& want_env, CheckpointEnv* trained) {
    const CheckpointData d = load_latest_checkpoint(path, &chosen_, [](const std::string& w) {
      std::fprintf(stderr, "matgat: warning: %s\n", w.c_str());
    });
    TrainConfig cfg = config_from_json(d.config_json, chosen_);
    if (!want_env.empty() && want_env != cfg.env)
      throw Error(cat("checkpoint '", chosen_, "' was trained on ", cfg.env, ", not ", want_env));
    trained->env = cfg.env;
    trained->env_opts = cfg.env_opts;
    cfg.envs = 1;
    cfg.num_mini_batch = 1;
    cfg.eval_episodes = 0;
    cfg.progress = false;
    cfg.disable_joint.clear();
    trainer_ = std::make_unique<Trainer>(cfg, "");
    if (d.params.size() != trainer_->policy().params().size())
      throw Error(cat("checkpoint '", chosen_, "' holds ", d.params.size(), " parameters, the model for ", cfg.env,
                      " has ", trainer_->policy().params().size()));
    trainer_->restore(d);
    update_ = d.update;
    const EnvSpec& s = trainer_->env_spec();
    A_ = s.n_agents;
    K_ = s.action_dim;
    logp_.resize(static_cast<size_t>(A_) * K_);
    value_.resize(static_cast<size_t>(A_));
  }

  void choose(const float* obs, const uint8_t* avail, CsrView graph, uint64_t step, int32_t* discrete,
              float* continuous) override {
    ActOut out;
    out.actions = discrete;
    out.actions_cont = continuous;
    out.logp = logp_.data();
    out.value = value_.data();
    trainer_->policy().act(1, obs, avail, graph, ActRng{0, 0, step}, /*deterministic=*/true, out);
  }
  std::string describe() const override { return cat("checkpoint ", chosen_, " (update ", update_, ")"); }

 private:
  std::unique_ptr<Trainer> trainer_;
  std::string chosen_;
  int64_t update_ = 0;
  int A_ = 0, K_ = 0;
  std::vector<float> logp_, value_;  // (A, K), (A): act() writes them; the render ignores them
};
#endif

}  // namespace

std::unique_ptr<ActionSource> make_scripted_source(const std::string& policy, const EnvSpec& spec, uint64_t seed) {
  const bool ok = spec.discrete ? (policy == "random" || policy == "stop") : (policy == "random" || policy == "zero");
  if (!ok) throw_config_error("policy", policy, spec.discrete ? "random or stop (or --checkpoint)" : "random or zero (or --checkpoint)");
  return std::make_unique<ScriptedSource>(policy, spec, seed);
}

std::unique_ptr<ActionSource> make_checkpoint_source(const std::string& path, const std::string& want_env,
                                                     CheckpointEnv* trained) {
#ifdef MATGAT_HAVE_TRAINER
  return std::make_unique<CheckpointSource>(path, want_env, trained);
#else
  (void)want_env, (void)trained;
  throw Error(cat("--checkpoint '", path, "': this build has no trainer (model/ and train/), so no checkpoint can be played"));
#endif
}

}  // namespace matgat::render
