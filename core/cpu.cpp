#include "core/cpu.h"

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <fstream>

#include "core/error.h"

namespace matgat {
namespace {

std::atomic<int> g_override{-1};

SimdLevel from_env() {
  const char* v = std::getenv("MATGAT_SIMD");
  if (!v || !*v) return SimdLevel::Avx512;
  if (!std::strcmp(v, "scalar") || !std::strcmp(v, "ref")) return SimdLevel::Scalar;
  if (!std::strcmp(v, "avx2")) return SimdLevel::Avx2;
  if (!std::strcmp(v, "avx512")) return SimdLevel::Avx512;
  throw Error(cat("environment MATGAT_SIMD: got '", v, "', expected scalar, avx2 or avx512"));
}

SimdLevel cap(SimdLevel a, SimdLevel b) { return static_cast<int>(a) < static_cast<int>(b) ? a : b; }

}  // namespace

SimdLevel detected_simd() {
  static const SimdLevel level = [] {
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
        __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl"))
      return SimdLevel::Avx512;
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return SimdLevel::Avx2;
    return SimdLevel::Scalar;
  }();
  return level;
}

SimdLevel active_simd() {
  static const SimdLevel env_level = cap(detected_simd(), from_env());
  const int o = g_override.load(std::memory_order_relaxed);
  return o < 0 ? env_level : cap(env_level, static_cast<SimdLevel>(o));
}

void set_simd_override(SimdLevel level) { g_override.store(static_cast<int>(level)); }
void clear_simd_override() { g_override.store(-1); }

bool avx512_bf16_available() {
  static const bool has = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512bf16") != 0;
  }();
  return has && active_simd() == SimdLevel::Avx512;
}

void require_avx512_bf16(const char* what, const char* shape_error) {
  if (!avx512_bf16_available())
    throw Error(cat(what, ": AVX512-BF16 is not available (CPU without it, or MATGAT_SIMD below avx512)"));
  if (shape_error) throw Error(cat(what, ": ", shape_error));
}

void check_update_precision(const std::string& value, const std::string& key) {
  if (value != "fp32" && value != "bf16") throw_unknown_name(key, value, {"fp32", "bf16"});
  if (value == "bf16" && !avx512_bf16_available())
    throw_config_error(key, value, "fp32 (bf16 needs AVX512-BF16: this CPU lacks it, or MATGAT_SIMD is below avx512)");
}

const char* simd_name(SimdLevel level) {
  switch (level) {
    case SimdLevel::Scalar: return "scalar";
    case SimdLevel::Avx2: return "avx2";
    case SimdLevel::Avx512: return "avx512";
  }
  return "?";
}

std::string cpu_model_name() {
  std::ifstream f("/proc/cpuinfo");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("model name", 0) == 0) {
      const auto p = line.find(':');
      return p == std::string::npos ? line : line.substr(p + 2);
    }
  return "unknown";
}

}  // namespace matgat
