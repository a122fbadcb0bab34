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

namespace matgat {
class Trainer;
}

namespace matgat::render {

class ActionSource {
 public:
  virtual ~ActionSource() = default;
  // One step of E envs: obs (E, A, O), avail (E, A, K) or null, the step's graph over the E*A
  // agents. Writes discrete (E, A) or continuous (E, A, K) actions.
  virtual void choose(int E, const float* obs, const uint8_t* avail, CsrView graph, uint64_t step, int32_t* discrete,
                      float* continuous) = 0;
  // Back to the first step's state, so a batch can be played again identically.
  virtual void restart() {}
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
// `batch` = the envs stepped together (the model's batch).
std::unique_ptr<ActionSource> make_checkpoint_source(const std::string& path, const std::string& want_env,
                                                     CheckpointEnv* trained, int batch = 1);

// The policy of a trainer the caller owns (matgat eval), played greedily as its evaluate() does.
// Throws matgat::Error in a build without the trainer.
std::unique_ptr<ActionSource> make_trainer_source(Trainer& trainer, std::string description);

}  // namespace matgat::render
