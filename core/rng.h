// Counter-based random numbers (Philox4x32-10, Random123).
//
// A draw is a pure function of (seed, stream, counter): key = seed, counter block = (stream,
// index). Each consumer (an env, an agent sampler, a parameter initialiser) owns its own stream,
// so the numbers it sees never depend on how work is split over threads or processes.
#pragma once

#include <array>
#include <cstdint>

namespace matgat {

// The 4 x 32-bit Philox block for (seed, stream, index).
std::array<uint32_t, 4> philox_block(uint64_t seed, uint64_t stream, uint64_t index);

// Everything needed to continue a stream exactly (for checkpoints).
struct RngState {
  uint64_t seed = 0;
  uint64_t stream = 0;
  uint64_t index = 0;  // next Philox block to generate
  uint32_t pos = 4;    // words already used from the current block (4 = none left)
  uint32_t pad = 0;
};

class Rng {
 public:
  Rng() = default;
  Rng(uint64_t seed, uint64_t stream, uint64_t index = 0) { s_ = {seed, stream, index, 4, 0}; }
  explicit Rng(const RngState& s) { restore(s); }

  uint32_t next_u32() {
    if (s_.pos == 4) refill();
    return block_[s_.pos++];
  }
  uint64_t next_u64() {
    const uint64_t hi = next_u32();
    return (hi << 32) | next_u32();
  }
  // Uniform in [0, 1) with 24 random bits (every float step representable).
  float uniform() { return static_cast<float>(next_u32() >> 8) * 0x1.0p-24f; }
  // Uniform in [0, 1) with 53 random bits.
  double uniform_double() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }
  // Uniform in [lo, hi).
  float uniform(float lo, float hi) { return lo + (hi - lo) * uniform(); }
  // Uniform integer in [0, n), n > 0 (Lemire's multiply; bias below 2^-32 for our n).
  uint32_t below(uint32_t n) { return static_cast<uint32_t>((static_cast<uint64_t>(next_u32()) * n) >> 32); }
  // Standard normal (Box-Muller on 53-bit uniforms; one value per call, no cached pair).
  double normal();

  const RngState& state() const { return s_; }
  void restore(const RngState& s);

 private:
  void refill();
  RngState s_;
  std::array<uint32_t, 4> block_{};
};

// Stream ids: one namespace per consumer kind, so two kinds never share a stream by accident.
enum class RngDomain : uint64_t { Env = 1, Policy = 2, Init = 3, Minibatch = 4, Test = 15 };
inline uint64_t rng_stream(RngDomain d, uint64_t index) { return (static_cast<uint64_t>(d) << 56) | index; }

}  // namespace matgat
