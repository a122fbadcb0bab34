// `matgat info`: what this binary is and what it can do here; with --env, an env's spec.
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "core/build_info.h"
#include "core/error.h"
#include "core/cpu.h"
#include "core/thread_pool.h"
#include "train/dist/comm.h"
#include "vecenv/vecenv.h"

namespace matgat {
namespace {

struct InfoArgs {
  std::string env;
  std::vector<std::string> env_opts;
  bool json = false;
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
  for (const auto& [k, v] : env->describe()) j[k] = v;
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
  table.run[cmd] = [args] {
    const auto j = args->env.empty() ? build_json() : env_json(*args);
    if (args->json) std::printf("%s\n", j.dump(2).c_str());
    else print_text(j);
    return 0;
  };
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 40, matgat::add_info);
