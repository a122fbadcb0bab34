// Checkpoints: everything `--resume` needs to continue a run bit-identically.
//
// Layout (little-endian): magic "MATGATCK" (8) | version u32 | section count u32 |
// sections { tag u32 | reserved u32 | size u64 | bytes } | CRC-32C u32 of everything before it.
// Written with write_file_atomic (temp file + fsync + rename). Reading checks size, magic,
// version, the CRC and every section, and names the file and the reason when it rejects one.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace matgat {

inline constexpr uint32_t kCheckpointVersion = 1;

struct CheckpointData {
  std::string config_json;          // the resolved TrainConfig
  int64_t update = 0;               // updates completed
  int64_t env_steps = 0;            // env steps completed
  int64_t episodes = 0;             // episodes finished
  int64_t env_resets = 0;           // env reset counter: the next reset uses seed stream env_resets
  uint64_t seed = 0;                // the run's resolved seed (every RNG stream derives from it)
  double wall_seconds = 0;          // training wall time so far
  int64_t adam_step = 0;
  double vn_mean = 0, vn_mean_sq = 0, vn_debias = 0;  // ValueNorm state
  std::vector<float> params;        // (P)
  std::vector<float> adam_m;        // (P)
  std::vector<float> adam_v;        // (P)
};

std::vector<uint8_t> encode_checkpoint(const CheckpointData& d);
// Throws matgat::Error "checkpoint '<source>': <reason>" on any defect.
CheckpointData decode_checkpoint(const std::string& bytes, const std::string& source);

void save_checkpoint(const std::string& path, const CheckpointData& d);
CheckpointData load_checkpoint(const std::string& path);

// Checkpoint files of a run (dir/checkpoints/ckpt_<update>.bin), newest first.
std::vector<std::string> list_checkpoints(const std::string& run_dir);
std::string checkpoint_path(const std::string& run_dir, int64_t update);
// Removes all but the newest `keep` checkpoints.
void prune_checkpoints(const std::string& run_dir, int keep);

// Loads the newest readable checkpoint of a run (or the file itself when `path` is a file);
// each rejected one is reported through `warn` with its file and reason, and the previous one is
// tried. Throws if none is usable.
CheckpointData load_latest_checkpoint(const std::string& path, std::string* chosen,
                                      void (*warn)(const std::string&));

}  // namespace matgat
