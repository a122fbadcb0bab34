// How a backward writes its input gradient: shared by kernels/dense.h and kernels/distributions.h.
#pragma once

#include <cstdint>

namespace matgat {

// How a backward writes its input gradient dx: Add (dx += ..., the kernels' contract: the caller
// zeroes dx or sums several contributions into it) or Set (dx = ..., for the first writer of a
// buffer: no zero-fill before the call and no read of dx in it). Set gives the bits of Add onto a
// zeroed dx. Parameter gradients always accumulate.
enum class Dx : uint8_t { Add, Set };

}  // namespace matgat
