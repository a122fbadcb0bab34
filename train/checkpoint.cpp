#include "train/checkpoint.h"

#include <algorithm>
#include <cstring>
#include <filesystem>

#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat {
namespace {

constexpr char kMagic[8] = {'M', 'A', 'T', 'G', 'A', 'T', 'C', 'K'};

enum Tag : uint32_t { kConfig = 1, kCounters = 2, kValueNorm = 3, kParams = 4, kAdamM = 5, kAdamV = 6 };
const char* tag_name(uint32_t t) {
  switch (t) {
    case kConfig: return "config";
    case kCounters: return "counters";
    case kValueNorm: return "value-normaliser";
    case kParams: return "params";
    case kAdamM: return "adam-m";
    case kAdamV: return "adam-v";
    default: return "unknown";
  }
}

// resize + memcpy (vector::insert of a few bytes trips a GCC 12 -Wstringop-overflow false positive)
void put_raw(std::vector<uint8_t>& b, const void* p, size_t n) {
  const size_t o = b.size();
  b.resize(o + n);
  if (n) std::memcpy(b.data() + o, p, n);
}
template <typename T>
void put(std::vector<uint8_t>& b, const T& v) {
  put_raw(b, &v, sizeof(T));
}
void put_section(std::vector<uint8_t>& b, uint32_t tag, const void* data, uint64_t n) {
  put(b, tag);
  put(b, uint32_t{0});
  put(b, n);
  put_raw(b, data, n);
}

struct Counters {
  int64_t update, env_steps, episodes, env_resets;
  uint64_t seed;
  double wall_seconds;
  int64_t adam_step;
};
struct VnState {
  double mean, mean_sq, debias;
};

}  // namespace

std::vector<uint8_t> encode_checkpoint(const CheckpointData& d) {
  std::vector<uint8_t> b;
  put_raw(b, kMagic, 8);
  put(b, kCheckpointVersion);
  put(b, uint32_t{6});
  put_section(b, kConfig, d.config_json.data(), d.config_json.size());
  const Counters c{d.update, d.env_steps, d.episodes, d.env_resets, d.seed, d.wall_seconds, d.adam_step};
  put_section(b, kCounters, &c, sizeof c);
  const VnState v{d.vn_mean, d.vn_mean_sq, d.vn_debias};
  put_section(b, kValueNorm, &v, sizeof v);
  put_section(b, kParams, d.params.data(), d.params.size() * sizeof(float));
  put_section(b, kAdamM, d.adam_m.data(), d.adam_m.size() * sizeof(float));
  put_section(b, kAdamV, d.adam_v.data(), d.adam_v.size() * sizeof(float));
  put(b, crc32c(b.data(), b.size()));
  return b;
}

CheckpointData decode_checkpoint(const std::string& bytes, const std::string& source) {
  const auto fail = [&](const std::string& why) -> Error { return Error(cat("checkpoint '", source, "': ", why)); };
  const auto* p = reinterpret_cast<const uint8_t*>(bytes.data());
  const size_t n = bytes.size();
  if (n < 20) throw fail(cat("truncated (", n, " bytes; a checkpoint has at least 20)"));
  if (std::memcmp(p, kMagic, 8) != 0) throw fail("not a matgat checkpoint (bad magic)");
  uint32_t version, count, stored;
  std::memcpy(&version, p + 8, 4);
  std::memcpy(&count, p + 12, 4);
  std::memcpy(&stored, p + n - 4, 4);
  if (version != kCheckpointVersion) throw fail(cat("format version ", version, ", this build reads ", kCheckpointVersion));
  const uint32_t computed = crc32c(p, n - 4);
  if (stored != computed)
    throw fail(cat("CRC mismatch (stored ", stored, ", computed ", computed, "): the file is truncated or corrupt"));
  CheckpointData d;
  bool seen[7] = {};
  size_t off = 16;
  for (uint32_t s = 0; s < count; ++s) {
    if (off + 16 > n - 4) throw fail(cat("section ", s, " header runs past the end"));
    uint32_t tag;
    uint64_t size;
    std::memcpy(&tag, p + off, 4);
    std::memcpy(&size, p + off + 8, 8);
    off += 16;
    if (size > n - 4 - off) throw fail(cat("section '", tag_name(tag), "' (", size, " bytes) runs past the end"));
    const uint8_t* q = p + off;
    const auto floats = [&](std::vector<float>& v) {
      if (size % sizeof(float)) throw fail(cat("section '", tag_name(tag), "' size ", size, " is not a float array"));
      v.resize(size / sizeof(float));
      std::memcpy(v.data(), q, size);
    };
    const auto fixed = [&](void* dst, size_t want) {
      if (size != want) throw fail(cat("section '", tag_name(tag), "' has ", size, " bytes, expected ", want));
      std::memcpy(dst, q, want);
    };
    switch (tag) {
      case kConfig: d.config_json.assign(reinterpret_cast<const char*>(q), size); break;
      case kCounters: {
        Counters c;
        fixed(&c, sizeof c);
        d.update = c.update, d.env_steps = c.env_steps, d.episodes = c.episodes, d.env_resets = c.env_resets;
        d.seed = c.seed, d.wall_seconds = c.wall_seconds, d.adam_step = c.adam_step;
        break;
      }
      case kValueNorm: {
        VnState v;
        fixed(&v, sizeof v);
        d.vn_mean = v.mean, d.vn_mean_sq = v.mean_sq, d.vn_debias = v.debias;
        break;
      }
      case kParams: floats(d.params); break;
      case kAdamM: floats(d.adam_m); break;
      case kAdamV: floats(d.adam_v); break;
      default: throw fail(cat("unknown section tag ", tag));
    }
    if (seen[tag]) throw fail(cat("section '", tag_name(tag), "' appears twice"));
    seen[tag] = true;
    off += size;
  }
  if (off != n - 4) throw fail(cat(n - 4 - off, " stray bytes after the last section"));
  for (uint32_t t = kConfig; t <= kAdamV; ++t)
    if (!seen[t]) throw fail(cat("section '", tag_name(t), "' is missing"));
  if (d.adam_m.size() != d.params.size() || d.adam_v.size() != d.params.size())
    throw fail(cat("Adam moments (", d.adam_m.size(), ", ", d.adam_v.size(), ") do not match ", d.params.size(),
                   " parameters"));
  return d;
}

void save_checkpoint(const std::string& path, const CheckpointData& d) {
  const auto bytes = encode_checkpoint(d);
  write_file_atomic(path, std::span<const uint8_t>(bytes.data(), bytes.size()));
}

CheckpointData load_checkpoint(const std::string& path) { return decode_checkpoint(read_file(path), path); }

std::string checkpoint_path(const std::string& run_dir, int64_t update) {
  char name[64];
  std::snprintf(name, sizeof name, "ckpt_%08lld.bin", static_cast<long long>(update));
  return run_dir + "/checkpoints/" + name;
}

std::vector<std::string> list_checkpoints(const std::string& run_dir) {
  std::vector<std::string> out;
  const std::filesystem::path dir = std::filesystem::path(run_dir) / "checkpoints";
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return out;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("ckpt_", 0) == 0 && name.size() > 9 && name.substr(name.size() - 4) == ".bin")
      out.push_back(e.path().string());
  }
  std::sort(out.rbegin(), out.rend());
  return out;
}

void prune_checkpoints(const std::string& run_dir, int keep) {
  const auto all = list_checkpoints(run_dir);
  for (size_t i = static_cast<size_t>(keep); i < all.size(); ++i) std::filesystem::remove(all[i]);
}

CheckpointData load_latest_checkpoint(const std::string& path, std::string* chosen,
                                      void (*warn)(const std::string&)) {
  std::error_code ec;
  if (std::filesystem::is_regular_file(path, ec)) {
    if (chosen) *chosen = path;
    return load_checkpoint(path);
  }
  const auto all = list_checkpoints(path);
  if (all.empty()) throw Error(cat("no checkpoints in '", path, "/checkpoints'"));
  std::string reasons;
  for (const auto& f : all) {
    try {
      CheckpointData d = load_checkpoint(f);
      if (chosen) *chosen = f;
      return d;
    } catch (const Error& e) {
      if (warn) warn(cat(e.what(), "; trying the previous checkpoint"));
      reasons += cat(reasons.empty() ? "" : "; ", e.what());
    }
  }
  throw Error(cat("no usable checkpoint in '", path, "/checkpoints': ", reasons));
}

}  // namespace matgat
