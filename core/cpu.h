// Run-time CPU features: which SIMD path the kernels take.
#pragma once

#include <string>

namespace matgat {

enum class SimdLevel { Scalar = 0, Avx2 = 1, Avx512 = 2 };

// What this CPU supports (CPUID), independent of any override.
SimdLevel detected_simd();
// What the kernels use: detected_simd(), capped by MATGAT_SIMD=scalar|avx2|avx512 in the
// environment or by set_simd_override(). Read once, cached.
SimdLevel active_simd();
// Forces a lower level (tests compare paths with it); a level above detected_simd() is capped.
void set_simd_override(SimdLevel level);
void clear_simd_override();

// AVX512-BF16 (vdpbf16ps, vcvtne2ps2bf16) on this CPU with the active level avx512: the condition of
// the bf16 kernels (kernels/dense.h linear_*_bf16). False under MATGAT_SIMD=avx2 / scalar.
bool avx512_bf16_available();
// Throws Error("<what>: ...") unless avx512_bf16_available(), or with `shape_error` when that is not
// null: the bf16 kernels' entry check, kept out of their AVX-512 translation unit.
void require_avx512_bf16(const char* what, const char* shape_error = nullptr);
// Throws the one-line config error naming `key` for an update precision (ModelConfig /
// TrainConfig::update_precision) that is not "fp32" or "bf16", or that is "bf16" where the bf16
// kernels cannot run (avx512_bf16_available() false).
void check_update_precision(const std::string& value, const std::string& key);

const char* simd_name(SimdLevel level);
std::string cpu_model_name();

}  // namespace matgat
