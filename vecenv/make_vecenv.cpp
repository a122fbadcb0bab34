#include "core/error.h"
#include "vecenv/vecenv.h"

#ifdef MATGAT_HAVE_COMBAT
#include "vecenv/combat/combat_env.h"
#endif
#ifdef MATGAT_HAVE_CHEETAH
#include "vecenv/cheetah/cheetah_env.h"
#endif

namespace matgat {

std::vector<std::string> vecenv_ids() {
  std::vector<std::string> ids;
#ifdef MATGAT_HAVE_COMBAT
  for (const auto& m : combat_map_names()) ids.push_back("smac:" + m);
#endif
#ifdef MATGAT_HAVE_CHEETAH
  ids.push_back("cheetah");
#endif
  return ids;
}

std::unique_ptr<VecEnv> make_vecenv(const EnvOptions& opts, ThreadPool* pool) {
  if (opts.num_envs < 1 || opts.num_envs > (1 << 20))
    throw_config_error("envs", std::to_string(opts.num_envs), "an integer in [1, 1048576]");
#ifdef MATGAT_HAVE_COMBAT
  if (opts.id.rfind("smac:", 0) == 0) return make_combat_env(opts, pool);
#endif
#ifdef MATGAT_HAVE_CHEETAH
  if (opts.id == "cheetah") return make_cheetah_env(opts, pool);
#endif
  (void)pool;
  const auto ids = vecenv_ids();
  if (ids.empty()) throw Error(cat("unknown env '", opts.id, "': this build has no simulators yet"));
  throw_unknown_name("env", opts.id, ids);
}

}  // namespace matgat
