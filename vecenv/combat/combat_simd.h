// Wide (AVX-512) twins of combat_sim.cpp's AVX2 loops, chosen at run time (core/cpu.h). Same
// IEEE operations in the same order, so the results are bit-identical to the AVX2 path.
#pragma once

#include <cstdint>

namespace matgat::combat {

// The separation pair pass of one env, 16 partners at a time: for every living i, the pushes of
// its overlapping same-layer partners j > i; px/py (U) start zero and get the sums (i in partner
// order). x, y, sep, key, px, py are readable and writable up to U rounded up to 16; key = layer
// of a living unit, -1 if dead or padding.
void separation_pairs_avx512(int U, const float* x, const float* y, const float* sep, const float* key,
                             const uint8_t* alive, const uint8_t* layer, float* px, float* py);

}  // namespace matgat::combat
