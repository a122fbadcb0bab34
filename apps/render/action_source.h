// Where a render's actions come from: a scripted policy (random, stop, zero) or a trained
// checkpoint played greedily, one env at a time.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "kernels/csr_view.h"
#include "vecenv/vecenv.h"

namespace matgat::render {

class ActionSource {
 public:
  virtual ~ActionSource() = default;
  // One env's step: obs (A, O), avail (A, K) or null, the step's graph over the A agents.
  // Writes discrete (A) or continuous (A, K) actions.
  virtual void choose(const float* obs, const uint8_t* avail, CsrView graph, uint64_t step, int32_t* discrete,
                      float* continuous) = 0;
  // "random", "stop", "zero", or "checkpoint <file> (update N)".
  virtual std::string describe() const = 0;
};

// random: uniform over available actions (discrete) or U(-1, 1) (continuous); stop: action 1
// while alive, else 0; zero: all-zero torques. Throws matgat::Error for another name.
std::unique_ptr<ActionSource> make_scripted_source(const std::string& policy, const EnvSpec& spec, uint64_t seed);

// What a checkpoint was trained on, so the render builds the same env.
struct CheckpointEnv {
  std::string env;                                             // "smac:3m", "cheetah"
  std::vector<std::pair<std::string, std::string>> env_opts;   // as trained
};

// Loads the newest usable checkpoint at `path` (file or run directory) and plays it greedily.
// Throws matgat::Error naming the file for an unreadable or corrupt checkpoint, and for a
// checkpoint of another env than `want_env` (when not empty).
std::unique_ptr<ActionSource> make_checkpoint_source(const std::string& path, const std::string& want_env,
                                                     CheckpointEnv* trained);

}  // namespace matgat::render
