// `matgat info`: what this binary is and what it can do here; with --env, an env's spec.
#include <charconv>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "core/build_info.h"
#include "core/error.h"
#include "core/cpu.h"
#include "core/thread_pool.h"
#include "model/params.h"
#include "model/policy.h"
#include "train/dist/comm.h"
#include "vecenv/vecenv.h"

namespace matgat {
namespace {

struct InfoArgs {
  std::string env;
  std::vector<std::string> env_opts;
  bool json = false;
  // --model (issue 6): parameter count of a model at an env's shapes
  std::string model;
  std::string map;
  int32_t obs_dim = 0;
  int32_t actions = 0;
};

nlohmann::ordered_json build_json() {
  nlohmann::ordered_json j;
  j["version"] = MATGAT_VERSION;
  j["build_type"] = MATGAT_BUILD_TYPE;
  j["compiler"] = MATGAT_COMPILER;
  j["sanitizers"] = MATGAT_SANITIZE_FLAGS;
  j["native_build"] = static_cast<bool>(MATGAT_NATIVE_BUILD);
  j["cpu"] = cpu_model_name();
  j["simd_detected"] = simd_name(detected_simd());
  j["simd_active"] = simd_name(active_simd());
  j["threads_default"] = ThreadPool::hardware_cores();
  j["mpi"] = Communicator::world().mode();
  j["envs"] = vecenv_ids();
  return j;
}

// A describe() value as JSON: an integer, a number or true / false when the whole text is one,
// else the text ("27 marine", "32x32")
nlohmann::ordered_json typed_value(const std::string& v) {
  if (v == "true" || v == "false") return v == "true";
  const char *b = v.data(), *e = v.data() + v.size();
  int64_t i = 0;
  if (auto r = std::from_chars(b, e, i); r.ec == std::errc() && r.ptr == e && !v.empty()) return i;
  double d = 0;
  if (auto r = std::from_chars(b, e, d); r.ec == std::errc() && r.ptr == e && !v.empty()) return d;
  return v;
}

nlohmann::ordered_json env_json(const InfoArgs& a) {
  EnvOptions o;
  o.id = a.env;
  for (const auto& kv : a.env_opts) {
    const auto p = kv.find('=');
    if (p == std::string::npos) throw matgat::Error(matgat::cat("--env-opt '", kv, "': expected key=value"));
    o.kv.emplace_back(kv.substr(0, p), kv.substr(p + 1));
  }
  const auto env = make_vecenv(o, nullptr);
  const EnvSpec& s = env->spec();
  nlohmann::ordered_json j;
  j["env"] = s.name;
  j["agents"] = s.n_agents;
  j["obs_dim"] = s.obs_dim;
  j["state_dim"] = s.state_dim;
  j["action_dim"] = s.action_dim;
  j["actions"] = s.discrete ? "discrete" : "continuous";
  j["episode_limit"] = s.episode_limit;
  j["bootstrap_on_timeout"] = s.bootstrap_on_timeout;
  for (const auto& [k, v] : env->describe()) j[k] = typed_value(v);
  return j;
}

// `matgat info --model mat|mat-gat --map 3m`: trained and allocated parameters (issue 6). Shapes come
// from the env (--map MAP = --env smac:MAP, or --env), --obs-dim / --actions override them.
nlohmann::ordered_json model_json(const InfoArgs& a) {
  ModelConfig cfg;
  cfg.kind = a.model;
  std::string env_id = a.map.empty() ? a.env : "smac:" + a.map;
  if (!env_id.empty()) {
    InfoArgs e = a;
    e.env = env_id;
    const auto spec = env_json(e);
    cfg.n_agents = spec["agents"].get<int32_t>();
    cfg.obs_dim = spec["obs_dim"].get<int32_t>();
    cfg.action_dim = spec["action_dim"].get<int32_t>();
    cfg.discrete = spec["actions"].get<std::string>() == "discrete";
  } else {
    cfg.n_agents = 1;  // the parameter count does not depend on the agent count
  }
  if (a.obs_dim > 0) cfg.obs_dim = a.obs_dim;
  if (a.actions > 0) cfg.action_dim = a.actions;
  if (cfg.obs_dim <= 0 || cfg.action_dim <= 0)
    throw Error("info --model: give --map MAP, --env ID, or both --obs-dim and --actions");
  model::validate_config(cfg);
  std::vector<ParamTensor> tensors;
  model::bind_weights(cfg, nullptr, &tensors);
  size_t total = 0, mix = 0;
  for (const ParamTensor& t : tensors) {
    total += t.size;
    if (t.name.rfind("encoder.block", 0) == 0 && (t.name.find(".attn.") != std::string::npos || t.name.find(".gat.") != std::string::npos))
      mix += t.size;
  }
  nlohmann::ordered_json j;
  j["model"] = cfg.kind;
  if (!env_id.empty()) j["env"] = env_id;
  j["agents"] = cfg.n_agents;
  j["obs_dim"] = cfg.obs_dim;
  j["actions"] = cfg.action_dim;
  j["action_space"] = cfg.discrete ? "discrete" : "continuous";
  j["n_embd"] = cfg.n_embd;
  j["n_block"] = cfg.n_block;
  j["n_head"] = cfg.n_head;
  j["params_trained"] = total;
  j["params_allocated"] = total;  // MAT's never-used tensors are not allocated here
  j["params_encoder_mix"] = mix;  // the only tensors where mat and mat-gat differ
  j["tensors"] = tensors.size();
  if (cfg.kind == "mat") {
    // MAT's PyTorch model also allocates encoder.state_encoder (LN 37 + Linear 37->C) and the
    // decoder's unused obs_encoder (LN O + Linear O->C) (mat-facts.md §4)
    const size_t C = static_cast<size_t>(cfg.n_embd), O = static_cast<size_t>(cfg.obs_dim);
    j["mat_pytorch_params_allocated"] = total + (2 * 37 + 37 * C + C) + (2 * O + O * C + C);
  }
  return j;
}

void print_text(const nlohmann::ordered_json& j) {
  for (const auto& [k, v] : j.items())
    std::printf("%-22s %s\n", (k + ":").c_str(), v.is_string() ? v.get<std::string>().c_str() : v.dump().c_str());
}

void add_info(CLI::App& root, CommandTable& table) {
  auto args = std::make_shared<InfoArgs>();
  CLI::App* cmd = root.add_subcommand("info", "Version, compiler, SIMD level, threads, optional parts; or an env's spec");
  cmd->add_option("--env", args->env, "Print this env's spec instead (smac:MAP or cheetah)");
  cmd->add_option("--env-opt", args->env_opts, "Env option key=value (repeatable), e.g. obs=smac");
  add_bool_flag(*cmd, "json", args->json, "Print JSON");
  cmd->add_option("--model", args->model, "Print this model's parameter count instead: mat | mat-gat");
  cmd->add_option("--map", args->map, "With --model: the SMAC map whose shapes to use (= --env smac:MAP)");
  cmd->add_option("--obs-dim", args->obs_dim, "With --model: override the obs width")->check(CLI::Range(1, 1 << 20));
  cmd->add_option("--actions", args->actions, "With --model: override the action count / width")->check(CLI::Range(1, 1 << 20));
  table.run[cmd] = [args] {
    const auto j = !args->model.empty() ? model_json(*args) : args->env.empty() ? build_json() : env_json(*args);
    if (args->json) std::printf("%s\n", j.dump(2).c_str());
    else print_text(j);
    return 0;
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 40, matgat::add_info);
