#include "core/rng.h"

#include <Random123/philox.h>

#include <cmath>

namespace matgat {

std::array<uint32_t, 4> philox_block(uint64_t seed, uint64_t stream, uint64_t index) {
  r123::Philox4x32 gen;
  r123::Philox4x32::key_type key = {{static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32)}};
  r123::Philox4x32::ctr_type ctr = {{static_cast<uint32_t>(index), static_cast<uint32_t>(index >> 32),
                                     static_cast<uint32_t>(stream), static_cast<uint32_t>(stream >> 32)}};
  const auto r = gen(ctr, key);
  return {r[0], r[1], r[2], r[3]};
}

void Rng::refill() {
  block_ = philox_block(s_.seed, s_.stream, s_.index++);
  s_.pos = 0;
}

void Rng::restore(const RngState& s) {
  s_ = s;
  if (s_.pos < 4) block_ = philox_block(s_.seed, s_.stream, s_.index - 1);
}

double Rng::normal() {
  // u1 in (0, 1] so the log is finite.
  const double u1 = 1.0 - uniform_double();
  const double u2 = uniform_double();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
}

}  // namespace matgat
