// Multi-head attention: finite differences (causal, full, cross form), incremental decode equals
// full causal attention, thread split invariance.
#include "kernels/attention.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

#include "core/buffer.h"
#include "core/cpu.h"
#include "core/thread_pool.h"
#include "kernels/ref/attention_ref.h"
#include "kernels/simd_math_avx2.h"
#include "kernel_test_util.h"
#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

// Dx::Set starts from NaN gradients (every entry must be written, none read)
void check_attention_gradients(bool causal, Dx mode) {
  const int B = 2, L = 4, H = 2, D = 3, C = H * D;
  auto q = random_vec<double>(B * L * C, 61), k = random_vec<double>(B * L * C, 62), v = random_vec<double>(B * L * C, 63);
  const auto w = random_vec<double>(B * L * C, 64);
  std::vector<double> att(B * H * L * L);
  auto loss = [&] {
    std::vector<double> out(B * L * C);
    ref::attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 0, B);
    return weighted_sum(out, w);
  };
  loss();
  const double g0 = mode == Dx::Set ? std::nan("") : 0.0;
  std::vector<double> dq(q.size(), g0), dk(k.size(), g0), dv(v.size(), g0);
  ref::attention_backward(dq.data(), dk.data(), dv.data(), w.data(), att.data(), q.data(), k.data(), v.data(), B, L, H,
                          D, causal, 0, B, mode);
  fd_check(q, dq, loss, "dq");
  fd_check(k, dk, loss, "dk");
  fd_check(v, dv, loss, "dv");
}

TEST(Attention, FiniteDifferenceCausal) { check_attention_gradients(true, Dx::Add); }
TEST(Attention, FiniteDifferenceFull) { check_attention_gradients(false, Dx::Add); }
TEST(Attention, FiniteDifferenceSetCausal) { check_attention_gradients(true, Dx::Set); }
TEST(Attention, FiniteDifferenceSetFull) { check_attention_gradients(false, Dx::Set); }

TEST(Attention, CausalMaskHidesTheFuture) {
  const int B = 1, L = 5, H = 1, D = 4, C = 4;
  auto q = random_vec<float>(L * C, 65), k = random_vec<float>(L * C, 66), v = random_vec<float>(L * C, 67);
  std::vector<float> out1(L * C), out2(L * C), att(L * L);
  attention_forward(out1.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
  for (int c = 0; c < C; ++c) k[4 * C + c] += 3.f, v[4 * C + c] -= 2.f;  // change the last position
  attention_forward(out2.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
  for (int i = 0; i < 4 * C; ++i) EXPECT_EQ(out1[i], out2[i]);
  EXPECT_NE(out1[4 * C], out2[4 * C]);
}

TEST(Attention, IncrementalDecodeEqualsFullCausal) {
  // head widths with and without a SIMD remainder; L = 70 crosses the fast path's 64 positions
  for (const auto [H, D, L] : {std::array{1, 64, 27}, {4, 16, 27}, {1, 7, 27}, {2, 17, 27}, {1, 64, 70}}) {
    const int B = 3, C = H * D;
    const auto q = random_vec<float>(B * L * C, 71), k = random_vec<float>(B * L * C, 72);
    const auto v = random_vec<float>(B * L * C, 73);
    std::vector<float> out(B * L * C), att(B * H * L * L);
    attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
    // decode position by position, filling the caches as the model's act() would
    std::vector<float> kc(B * L * C, 1e9f), vc(B * L * C, 1e9f), qi(B * C), oi(B * C), inc(B * L * C);
    for (int i = 0; i < L; ++i) {
      for (int b = 0; b < B; ++b)
        for (int c = 0; c < C; ++c) {
          const int64_t o = (int64_t(b) * L + i) * C + c;
          kc[o] = k[o], vc[o] = v[o], qi[b * C + c] = q[o];
        }
      AllocationScope scope;
      attention_decode_step(oi.data(), qi.data(), kc.data(), vc.data(), B, L, H, D, i, 0, B);
      EXPECT_EQ(scope.count(), 0);
      for (int b = 0; b < B; ++b)
        for (int c = 0; c < C; ++c) inc[(int64_t(b) * L + i) * C + c] = oi[b * C + c];
    }
    expect_close(inc, out, 1e-5, "decode vs full");
  }
}

TEST(Attention, BatchSplitAcrossTwoThreadsIsBitIdentical) {
  for (const auto [H, D] : {std::array{4, 16}, {1, 64}}) {
    const int B = 9, L = 27, C = 64;
    const auto q = random_vec<float>(B * L * C, 81), k = random_vec<float>(B * L * C, 82);
    const auto v = random_vec<float>(B * L * C, 83), dout = random_vec<float>(B * L * C, 84);
    struct Grads { std::vector<float> out, dq, dk, dv; };
    auto run = [&](int threads, Dx mode) {
      ThreadPool pool(threads);
      std::vector<float> att(B * H * L * L);
      const float g0 = mode == Dx::Set ? NAN : 0.f;
      Grads g{std::vector<float>(B * L * C), std::vector<float>(B * L * C, g0), std::vector<float>(B * L * C, g0),
              std::vector<float>(B * L * C, g0)};
      pool.parallel_for(B, [&](int, int64_t b0, int64_t b1) {
        attention_forward(g.out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, b0, b1);
        attention_backward(g.dq.data(), g.dk.data(), g.dv.data(), dout.data(), att.data(), q.data(), k.data(),
                           v.data(), B, L, H, D, true, b0, b1, mode);
      });
      return g;
    };
    for (Dx mode : {Dx::Add, Dx::Set}) {
      const Grads g1 = run(1, mode), g2 = run(2, mode);
      const std::string tag = mode == Dx::Set ? "set " : "add ";
      expect_bitwise(g1.out, g2.out, tag + "out");
      expect_bitwise(g1.dq, g2.dq, tag + "dq");
      expect_bitwise(g1.dk, g2.dk, tag + "dk");
      expect_bitwise(g1.dv, g2.dv, tag + "dv");
    }
  }
}

}  // namespace
}  // namespace matgat::test

namespace matgat::test {
namespace {

// The fast paths (AVX2: register tiles for heads of whole 8-lane vectors, H <= 4, C <= 64, else
// Eigen; AVX-512: register tiles) against the reference, at sequence lengths around the 8- and
// 16-lane vectors and the 4-row tiles, and head widths with masked tails (D = 7, 17, which take
// the Eigen path at AVX2, as does H = 8); every (C, D) of the AVX-512 all-heads form (C = 16..64,
// D a multiple of 16) is among them, and the AVX2 tile's odd vector counts (C / 8 = 1, 3, 5: the
// single-vector weighted tiles) and heads of one vector (D = 8: two heads per tile chunk).
// exp_fast_ps (the AVX2 attention and GAT softmaxes) against double exp over its whole clamped
// range, every lane: relative error within 4e-7 (~3 ulp); the ends of the range, 0, and -inf
// (a masked-away score) give finite values.
TEST(Attention, FastExpIsAccurate) {
  if (detected_simd() == SimdLevel::Scalar) GTEST_SKIP() << "no AVX2";
  double worst = 0, at = 0;
  for (int k = 0; k <= 200000; ++k) {
    alignas(32) float x[8], y[8];
    for (int l = 0; l < 8; ++l) x[l] = -87.3f + 175.6f * float(k * 8 + l) / (200001.f * 8.f);
    _mm256_store_ps(y, simd_avx2::exp_fast_ps(_mm256_load_ps(x)));
    for (int l = 0; l < 8; ++l) {
      const double err = std::fabs(double(y[l]) / std::exp(double(x[l])) - 1.0);
      if (err > worst) worst = err, at = x[l];
    }
  }
  EXPECT_LT(worst, 4e-7) << "at x = " << at;
  alignas(32) float y[8];
  _mm256_store_ps(y, simd_avx2::exp_fast_ps(_mm256_setr_ps(0.f, 1.f, -1.f, 88.3f, -87.3f, -INFINITY, -1e30f, 10.f)));
  EXPECT_EQ(y[0], 1.f);
  EXPECT_NEAR(y[1], 2.718281828, 3e-7 * 2.72);
  EXPECT_NEAR(y[2], 0.367879441, 3e-7 * 0.37);
  for (float z : y) EXPECT_TRUE(std::isfinite(z) && z > 0.f) << z;
}

// attention_forward and attention_backward (at the SIMD level in force; the gradients accumulate
// onto 0.5) against the reference's: out, att, dq, dk, dv within tol relative
void expect_matches_reference(const std::vector<float>& q, const std::vector<float>& k, const std::vector<float>& v,
                              const std::vector<float>& dout, int B, int L, int H, int D, bool causal, double tol,
                              const std::string& tag) {
  const size_t n = q.size();
  std::vector<float> out(n), att(size_t(B) * H * L * L), dq(n, 0.5f), dk(n, 0.5f), dv(n, 0.5f);
  auto outr = out, attr = att, dqr = dq, dkr = dk, dvr = dv;
  attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 0, B);
  attention_backward(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H,
                     D, causal, 0, B);
  ref::attention_forward(outr.data(), attr.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 0, B);
  ref::attention_backward(dqr.data(), dkr.data(), dvr.data(), dout.data(), attr.data(), q.data(), k.data(), v.data(),
                          B, L, H, D, causal, 0, B);
  expect_close(out, outr, tol, tag + " out");
  expect_close(att, attr, tol, tag + " att");
  expect_close(dq, dqr, tol, tag + " dq");
  expect_close(dk, dkr, tol, tag + " dk");
  expect_close(dv, dvr, tol, tag + " dv");
}

TEST(Attention, FastMatchesReference) {
  const std::vector<SimdLevel> levels = simd_levels();
  struct Shape { int H, D; };
  for (SimdLevel level : levels)
    for (int L : {1, 2, 3, 8, 9, 16, 17, 27, 64})
      for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}, Shape{1, 7}, Shape{3, 17}, Shape{1, 16}, Shape{2, 16},
                       Shape{1, 32}, Shape{3, 16}, Shape{1, 48}, Shape{1, 8}, Shape{4, 8}, Shape{3, 8}, Shape{1, 24},
                       Shape{1, 40}, Shape{8, 8}})
        for (bool causal : {true, false}) {
          const int B = 3, H = hd.H, D = hd.D, C = H * D;
          const size_t n = size_t(B) * L * C;
          const auto q = random_vec<float>(n, 91), k = random_vec<float>(n, 92), v = random_vec<float>(n, 93);
          const auto dout = random_vec<float>(n, 94);
          const std::string tag = std::string(level == SimdLevel::Avx512 ? "avx512" : "avx2") + " L=" +
                                  std::to_string(L) + " H=" + std::to_string(H) + " D=" + std::to_string(D) +
                                  (causal ? " causal" : " full");
          set_simd_override(level);
          expect_matches_reference(q, k, v, dout, B, L, H, D, causal, 1e-5, tag);
          clear_simd_override();
        }
}

// Scores far apart (queries x 400: spreads of hundreds): AVX-512's forward shifts a row's exps
// by its key-0 score unless a score exceeds it by more than 30, else by the row's max; both
// against the reference, forward and backward (sample 1 keeps small scores: the key-0 shift; the
// others fall back in most tiles). 1e-3 relative as for the decode (scores of ~1000 carry ~1e-4 of
// dot-order rounding, which the exps pass on; a wrong shift is off by orders of magnitude).
TEST(Attention, LargeScoresMatchReference) {
  struct Shape { int H, D; };
  for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}})
    for (int L : {5, 27})
      for (bool causal : {true, false}) {
        const int B = 3, H = hd.H, D = hd.D, C = H * D;
        const size_t n = size_t(B) * L * C;
        auto q = random_vec<float>(n, 111);
        const auto k = random_vec<float>(n, 112), v = random_vec<float>(n, 113), dout = random_vec<float>(n, 114);
        for (int b = 0; b < B; ++b)
          for (int64_t x = int64_t(b) * L * C; x < int64_t(b + 1) * L * C; ++x) q[x] *= b == 1 ? 0.5f : 400.f;
        const std::string tag = "large scores L=" + std::to_string(L) + " H=" + std::to_string(H) +
                                (causal ? " causal" : " full");
        expect_matches_reference(q, k, v, dout, B, L, H, D, causal, 1e-3, tag);
      }
}

// Large scores in one head only (its query columns x 400, the others x 0.5): from two key vectors
// a tile on (L > 16), AVX-512's forward decides the max-shift fallback head by head, below that
// for all heads of the tile together; both against the reference, forward and backward.
TEST(Attention, LargeScoresInOneHeadMatchReference) {
  struct Shape { int H, D; };
  for (Shape hd : {Shape{4, 16}, Shape{2, 32}})
    for (int L : {9, 17, 27})
      for (bool causal : {true, false}) {
        const int B = 2, H = hd.H, D = hd.D, C = H * D;
        const size_t n = size_t(B) * L * C;
        auto q = random_vec<float>(n, 121);
        const auto k = random_vec<float>(n, 122), v = random_vec<float>(n, 123), dout = random_vec<float>(n, 124);
        for (size_t x = 0; x < n; ++x) q[x] *= int(x % C) / D == H - 1 ? 400.f : 0.5f;
        const std::string tag = "large scores in head " + std::to_string(H - 1) + " L=" + std::to_string(L) +
                                " H=" + std::to_string(H) + (causal ? " causal" : " full");
        expect_matches_reference(q, k, v, dout, B, L, H, D, causal, 1e-3, tag);
      }
}

// A forward whose range writes more than 4 MB of att (and H·L >= C) streams att and out past
// the caches on AVX-512 (non-temporal stores; att blocks of L = 27 start inside cache lines, so
// the partial lines at each block's ends are plain stores): one call over the whole batch
// (streamed) equals one call per sample (not streamed) bit for bit, and a misaligned out (never
// streamed) too.
TEST(Attention, StreamedForwardEqualsUnstreamed) {
  for (const auto [H, D, L, B] : {std::array{4, 16, 27, 400}, {1, 64, 64, 300}, {2, 16, 27, 800}}) {
    const int C = H * D;
    const size_t n = size_t(B) * L * C, na = size_t(B) * H * L * L;
    const auto q = random_vec<float>(n, 121), k = random_vec<float>(n, 122), v = random_vec<float>(n, 123);
    // out at a 64-byte boundary (+ 0 floats) and off it (+ 4)
    std::vector<float> buf(n + 32), buf1(n + 32), att(na, -1.f), att1(na, -2.f);
    for (int shift : {0, 4}) {
      const auto aligned = [&](std::vector<float>& x) {
        const uintptr_t p = reinterpret_cast<uintptr_t>(x.data());
        return x.data() + ((64 - p % 64) % 64) / 4 + shift;
      };
      float *out = aligned(buf), *out1 = aligned(buf1);
      attention_forward(out, att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
      for (int b = 0; b < B; ++b)
        attention_forward(out1, att1.data(), q.data(), k.data(), v.data(), B, L, H, D, true, b, b + 1);
      const std::string tag = "H=" + std::to_string(H) + " L=" + std::to_string(L) + " shift " + std::to_string(shift);
      expect_bitwise(std::vector<float>(out, out + n), std::vector<float>(out1, out1 + n), tag + " out");
      expect_bitwise(att, att1, tag + " att");
    }
  }
}

// attention_backward's Dx::Set against Dx::Add onto zeros, bit for bit, at every SIMD level and
// path (AVX-512 all-heads and per-head forms, AVX2 tiles, Eigen for D = 7, 17, H = 8), over a
// range of samples [1, B - 1): Set's gradients start as NaN inside the range (all written, none
// read) and -3 outside it (untouched), and a gradient not asked for stays skipped.
TEST(Attention, BackwardSetEqualsAddOntoZeros) {
  struct Shape { int H, D; };
  for (SimdLevel level : simd_levels())
    for (int L : {1, 5, 17, 27, 64})
      for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}, Shape{1, 7}, Shape{3, 17}, Shape{4, 8}, Shape{8, 8}})
        for (bool causal : {true, false}) {
          const int B = 4, H = hd.H, D = hd.D, C = H * D;
          const size_t n = size_t(B) * L * C, lo = size_t(L) * C, hi = n - lo;  // rows of samples 1, 2
          const auto q = random_vec<float>(n, 131), k = random_vec<float>(n, 132), v = random_vec<float>(n, 133);
          const auto dout = random_vec<float>(n, 134);
          std::vector<float> out(n), att(size_t(B) * H * L * L);
          set_simd_override(level);
          attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 0, B);
          // Add's gradients 0 inside the range, Set's NaN; both -3 outside it
          std::vector<float> dq(n, -3.f), sq(n, -3.f);
          std::fill(dq.begin() + lo, dq.begin() + hi, 0.f);
          std::fill(sq.begin() + lo, sq.begin() + hi, NAN);
          auto dk = dq, dv = dq, sk = sq, sv = sq, sq1 = sq;
          attention_backward(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B,
                             L, H, D, causal, 1, B - 1, Dx::Add);
          attention_backward(sq.data(), sk.data(), sv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B,
                             L, H, D, causal, 1, B - 1, Dx::Set);
          attention_backward(sq1.data(), nullptr, nullptr, dout.data(), att.data(), q.data(), k.data(), v.data(), B, L,
                             H, D, causal, 1, B - 1, Dx::Set);
          clear_simd_override();
          const std::string tag = std::string(level == SimdLevel::Avx512 ? "avx512" : "avx2") + " L=" +
                                  std::to_string(L) + " H=" + std::to_string(H) + " D=" + std::to_string(D) +
                                  (causal ? " causal" : " full");
          expect_bitwise(sq, dq, tag + " dq");
          expect_bitwise(sk, dk, tag + " dk");
          expect_bitwise(sv, dv, tag + " dv");
          expect_bitwise(sq1, dq, tag + " dq alone");
        }
}

// A Set backward whose range writes more than 8 MB of gradients streams them on AVX-512 (aligned
// dq, dk, dv; non-temporal stores): one Set call over the whole batch equals Add onto zeros and
// per-sample Set calls (never streamed) bit for bit; misaligned gradients (not streamed) too, and
// dq alone (a third of the bytes: below the threshold at these sizes) as well.
TEST(Attention, StreamedBackwardEqualsUnstreamed) {
  for (const auto [H, D, L, B] : {std::array{4, 16, 27, 500}, {1, 64, 27, 500}, {1, 64, 64, 250}, {2, 16, 27, 1000}}) {
    const int C = H * D;
    const size_t n = size_t(B) * L * C;
    const auto q = random_vec<float>(n, 141), k = random_vec<float>(n, 142), v = random_vec<float>(n, 143);
    const auto dout = random_vec<float>(n, 144);
    std::vector<float> out(n), att(size_t(B) * H * L * L);
    attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
    for (int shift : {0, 4}) {
      std::vector<float> buf[9];
      float* g[9];  // dq, dk, dv of: the streamed Set call, Add onto zeros, per-sample Set calls
      for (int x = 0; x < 9; ++x) {
        buf[x].assign(n + 32, x < 3 || x >= 6 ? NAN : 0.f);
        const uintptr_t p = reinterpret_cast<uintptr_t>(buf[x].data());
        g[x] = buf[x].data() + ((64 - p % 64) % 64) / 4 + shift;
      }
      attention_backward(g[0], g[1], g[2], dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0,
                         B, Dx::Set);
      attention_backward(g[3], g[4], g[5], dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0,
                         B, Dx::Add);
      for (int b = 0; b < B; ++b)
        attention_backward(g[6], g[7], g[8], dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true,
                           b, b + 1, Dx::Set);
      const auto rows = [&](int x) { return std::vector<float>(g[x], g[x] + n); };
      const std::string tag = "H=" + std::to_string(H) + " L=" + std::to_string(L) + " shift " + std::to_string(shift);
      for (int x = 0; x < 3; ++x) {
        expect_bitwise(rows(x), rows(x + 3), tag + " set vs add, gradient " + std::to_string(x));
        expect_bitwise(rows(x), rows(x + 6), tag + " set vs per sample, gradient " + std::to_string(x));
      }
      std::fill(buf[3].begin(), buf[3].end(), NAN);
      attention_backward(g[3], nullptr, nullptr, dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D,
                         true, 0, B, Dx::Set);
      expect_bitwise(rows(3), rows(0), tag + " dq alone");
    }
  }
}

// The decode step (AVX2: (sample, head) units 4 / 2 / 1 at a time for D = 8..16 / 24..32 /
// 40..64, D = 7, 17, 49 the plain AVX2 loop; AVX-512: the tree form for whole-vector heads with
// H in 1, 2, 4 - D = 16, 32, 48, 64 at H = 1, H2 D16 / D32, H4 D16 - and the per-head form for
// the rest) against the reference's
// online softmax at every position of sequences around the 8- and 16-lane vectors; rows > i of
// the caches hold NaN, so reading one would show.
TEST(Attention, DecodeStepFastMatchesReference) {
  const std::vector<SimdLevel> levels = simd_levels();  // the AVX2 path, and AVX-512's where the CPU has it
  struct Shape { int H, D; };
  for (SimdLevel level : levels)
  for (int L : {1, 4, 17, 27, 64, 70})
    for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}, Shape{1, 7}, Shape{3, 17}, Shape{2, 49}, Shape{2, 16}, Shape{3, 16},
                     Shape{1, 8}, Shape{3, 8}, Shape{1, 16}, Shape{1, 24}, Shape{1, 32}, Shape{1, 40}, Shape{1, 48}}) {
      const int B = 5, H = hd.H, D = hd.D, C = H * D;  // B = 5: groups of 2 and 4 samples and a single one
      const size_t n = size_t(B) * L * C;
      const auto q = random_vec<float>(size_t(B) * C, 95), k = random_vec<float>(n, 96), v = random_vec<float>(n, 97);
      for (int i = 0; i < L; ++i) {
        auto kc = k, vc = v;
        for (int b = 0; b < B; ++b)
          for (int64_t x = (int64_t(b) * L + i + 1) * C; x < int64_t(b + 1) * L * C; ++x) kc[x] = vc[x] = NAN;
        std::vector<float> got(size_t(B) * C, 3.f), want(size_t(B) * C, 3.f);
        set_simd_override(level);
        attention_decode_step(got.data(), q.data(), kc.data(), vc.data(), B, L, H, D, i, 0, B);
        clear_simd_override();
        ref::attention_decode_step(want.data(), q.data(), kc.data(), vc.data(), B, L, H, D, i, 0, B);
        expect_close(got, want, 1e-5,
                     std::string(simd_name(level)) + " decode L=" + std::to_string(L) + " H=" + std::to_string(H) + " D=" + std::to_string(D) +
                         " i=" + std::to_string(i));
      }
    }
}

// Scores far apart (queries x 400: spreads of hundreds): AVX-512's tree form shifts the exps by the
// key-0 score unless a score exceeds it by more than 30, else by the max; both against the
// reference, at every position (sample 1 keeps small scores, the key-0 shift). Scores of ~1000
// carry ~1e-4 of rounding from the dot products' order, which the exps pass on: 1e-3 relative
// here (a wrong shift is off by orders of magnitude: e^88 is where the exp clamps).
TEST(Attention, DecodeStepLargeScoresMatchReference) {
  struct Shape { int H, D; };
  for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}}) {
    const int B = 3, L = 27, H = hd.H, D = hd.D, C = H * D;
    const size_t n = size_t(B) * L * C;
    auto q = random_vec<float>(size_t(B) * C, 101);
    const auto k = random_vec<float>(n, 102), v = random_vec<float>(n, 103);
    for (int b = 0; b < B; ++b)
      for (int c = 0; c < C; ++c) q[b * C + c] *= b == 1 ? 0.5f : 400.f;
    for (int i = 0; i < L; ++i) {
      std::vector<float> got(size_t(B) * C), want(size_t(B) * C);
      attention_decode_step(got.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 0, B);
      ref::attention_decode_step(want.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 0, B);
      expect_close(got, want, 1e-3, "decode large scores H=" + std::to_string(H) + " i=" + std::to_string(i));
    }
  }
}

// The decode step takes samples (AVX-512's per-head form) or (sample, head) units (AVX2) in
// groups of 2-4 per pass; a sample's result must not depend on the group it falls in: one call over the batch, one call per sample and an odd split agree
// bit for bit (the model splits envs over threads).
TEST(Attention, DecodeStepBatchSplitIsBitIdentical) {
  struct Shape { int H, D; };
  for (Shape hd : {Shape{1, 64}, Shape{4, 16}, Shape{2, 32}, Shape{1, 17}, Shape{2, 16}, Shape{1, 16}, Shape{3, 8},
                   Shape{1, 24}, Shape{1, 48}}) {
    const int B = 11, L = 27, H = hd.H, D = hd.D, C = H * D;
    const size_t n = size_t(B) * L * C;
    const auto q = random_vec<float>(size_t(B) * C, 98), k = random_vec<float>(n, 99), v = random_vec<float>(n, 100);
    for (int i : {0, 3, 16, 26}) {
      std::vector<float> whole(size_t(B) * C), single(size_t(B) * C), split(size_t(B) * C);
      attention_decode_step(whole.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 0, B);
      for (int b = 0; b < B; ++b) attention_decode_step(single.data(), q.data(), k.data(), v.data(), B, L, H, D, i, b, b + 1);
      attention_decode_step(split.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 0, 5);
      attention_decode_step(split.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 5, B);
      const std::string at = " H=" + std::to_string(H) + " D=" + std::to_string(D) + " i=" + std::to_string(i);
      expect_bitwise(whole, single, "decode whole vs per sample" + at);
      expect_bitwise(whole, split, "decode whole vs split" + at);
    }
  }
}

// A backward with some gradients not wanted (nullptr) gives the others unchanged.
TEST(Attention, OptionalGradients) {
  for (const auto [H, D] : {std::array{1, 64}, {4, 16}}) {
    const int B = 2, L = 27, C = 64;
    const size_t n = size_t(B) * L * C;
    const auto q = random_vec<float>(n, 81), k = random_vec<float>(n, 82), v = random_vec<float>(n, 83);
    const auto dout = random_vec<float>(n, 84);
    std::vector<float> out(n), att(size_t(B) * H * L * L), dq(n), dk(n), dv(n), dq1(n), dk1(n), dv1(n);
    attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
    attention_backward(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H,
                       D, true, 0, B);
    attention_backward(dq1.data(), nullptr, nullptr, dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D,
                       true, 0, B);
    attention_backward(nullptr, dk1.data(), dv1.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B, L, H,
                       D, true, 0, B);
    EXPECT_EQ(dq, dq1);
    EXPECT_EQ(dk, dk1);
    EXPECT_EQ(dv, dv1);
  }
}

}  // namespace
}  // namespace matgat::test

namespace matgat::test {
namespace {

// x (rows of 64) from the natural column order to the interleaved one (to_il) or back
std::vector<float> permute_il(const std::vector<float>& x, bool to_il) {
  std::vector<float> y(x.size());
  for (size_t r = 0; r < x.size() / 64; ++r)
    for (int c = 0; c < 64; ++c) {
      const int ci = attention_il_column(c);
      if (to_il) y[r * 64 + ci] = x[r * 64 + c];
      else y[r * 64 + c] = x[r * 64 + ci];
    }
  return y;
}

// attention_forward_il / attention_backward_il (H = 4, D = 16 in the interleaved column order)
// against attention_forward / attention_backward on the natural order, bit for bit, at every
// SIMD level (AVX-512: the kernel reading the interleaved rows; else per sample through permuted
// copies), Add and Set, causal and full, over a range of samples [1, B - 1) called whole and
// split in two (the thread split), with dq alone, att in its (B, L, L, 4) order; B = 500 at L = 27
// (streamed att, out and Set gradients on AVX-512, 64-byte aligned) as well
TEST(Attention, InterleavedColumnsEqualNatural) {
  struct Case { int L, B; };
  for (SimdLevel level : simd_levels())
    for (Case cs : {Case{1, 4}, Case{3, 4}, Case{5, 4}, Case{17, 4}, Case{27, 5}, Case{33, 4}, Case{64, 4},
                    Case{27, 500}})
      for (bool causal : {true, false})
        for (Dx mode : {Dx::Add, Dx::Set}) {
          const int L = cs.L, B = cs.B, H = 4, D = 16, C = 64;
          const size_t n = size_t(B) * L * C, na = size_t(B) * H * L * L;
          const auto q = random_vec<float>(n, 151), k = random_vec<float>(n, 152), v = random_vec<float>(n, 153);
          const auto dout = random_vec<float>(n, 154), g0 = random_vec<float>(n, 155);
          const auto qi = permute_il(q, true), ki = permute_il(k, true), vi = permute_il(v, true);
          const auto douti = permute_il(dout, true);
          set_simd_override(level);
          // natural order
          std::vector<float> out(n), att(na), dq = g0, dk = g0, dv = g0;
          attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 1, B - 1);
          attention_backward(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B,
                             L, H, D, causal, 1, B - 1, mode);
          // att in (B, L, L, 4) (samples outside the range: as the natural buffer, 0)
          std::vector<float> att_il(na);
          for (int b = 0; b < B; ++b)
            for (int h = 0; h < H; ++h)
              for (int i = 0; i < L; ++i)
                for (int j = 0; j < L; ++j)
                  att_il[((size_t(b) * L + i) * L + j) * 4 + h] = att[((size_t(b) * H + h) * L + i) * L + j];
          // interleaved order, whole range and split; 64-byte aligned copies (streamed at B = 500)
          const std::string tag = std::string(level == SimdLevel::Avx512 ? "avx512" : "avx2") + " L=" +
                                  std::to_string(L) + " B=" + std::to_string(B) + (causal ? " causal" : " full") +
                                  (mode == Dx::Set ? " set" : " add");
          for (int split = 0; split < 2; ++split) {
            BlockVector<float> o2(n), a2(na), q2(n), k2(n), v2(n);
            const auto gi = permute_il(g0, true);
            std::copy(gi.begin(), gi.end(), q2.begin());
            std::copy(gi.begin(), gi.end(), k2.begin());
            std::copy(gi.begin(), gi.end(), v2.begin());
            const int32_t mid = split ? 2 : B - 1;
            for (auto [b0, b1] : {std::array{1, mid}, {mid, B - 1}}) {
              if (b0 >= b1) continue;
              attention_forward_il(o2.data(), a2.data(), qi.data(), ki.data(), vi.data(), B, L, causal, b0, b1);
              attention_backward_il(q2.data(), k2.data(), v2.data(), douti.data(), a2.data(), qi.data(), ki.data(),
                                    vi.data(), B, L, causal, b0, b1, mode);
            }
            const auto back = [](const BlockVector<float>& x) {
              return permute_il(std::vector<float>(x.begin(), x.end()), false);
            };
            const std::string t = tag + (split ? " split" : "");
            expect_bitwise(back(o2), out, t + " out");
            expect_bitwise(std::vector<float>(a2.begin(), a2.end()), att_il, t + " att");
            expect_bitwise(back(q2), dq, t + " dq");
            expect_bitwise(back(k2), dk, t + " dk");
            expect_bitwise(back(v2), dv, t + " dv");
          }
          // dq alone
          std::vector<float> q1 = permute_il(g0, true);
          attention_backward_il(q1.data(), nullptr, nullptr, douti.data(), att_il.data(), qi.data(), ki.data(),
                                vi.data(), B, L, causal, 1, B - 1, mode);
          clear_simd_override();
          expect_bitwise(permute_il(q1, false), dq, tag + " dq alone");
        }
}

// attention_decode_step_il against attention_decode_step on the natural order (within 1e-5: the
// dots sum in another order), every position of sequences around the 4-key score vectors, rows > i
// of the caches NaN, B = 5 over the range [1, 4); with one head's scores spread by more than the
// shift bound (the max fallback) as well
// the interleaved entry points with the batch split over 1 and 2 threads: bit-identical
TEST(Attention, InterleavedBatchSplitAcrossTwoThreadsIsBitIdentical) {
  const int B = 9, L = 27, C = 64;
  const size_t n = size_t(B) * L * C;
  const auto q = random_vec<float>(n, 171), k = random_vec<float>(n, 172), v = random_vec<float>(n, 173);
  const auto dout = random_vec<float>(n, 174);
  for (Dx mode : {Dx::Add, Dx::Set}) {
    std::vector<float> got[2][5];  // out, dq, dk, dv, the decode of position L - 1
    for (int threads = 1; threads <= 2; ++threads) {
      ThreadPool pool(threads);
      std::vector<float> att(size_t(B) * 4 * L * L), out(n), dq(n, 0.5f), dk(n, 0.5f), dv(n, 0.5f), dec(size_t(B) * C);
      pool.parallel_for(B, [&](int, int64_t b0, int64_t b1) {
        attention_forward_il(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, true, b0, b1);
        attention_backward_il(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B,
                              L, true, b0, b1, mode);
        attention_decode_step_il(dec.data(), q.data(), k.data(), v.data(), B, L, L - 1, b0, b1);
      });
      got[threads - 1][0] = out, got[threads - 1][1] = dq, got[threads - 1][2] = dk, got[threads - 1][3] = dv;
      got[threads - 1][4] = dec;
    }
    for (int x = 0; x < 5; ++x) expect_bitwise(got[0][x], got[1][x], "il output " + std::to_string(x));
  }
}

TEST(Attention, InterleavedDecodeStepMatchesNatural) {
  for (SimdLevel level : simd_levels())
    for (int L : {1, 4, 5, 17, 27, 64})
      for (float big : {1.f, 40.f}) {
        const int B = 5, C = 64;
        const size_t n = size_t(B) * L * C;
        auto q = random_vec<float>(size_t(B) * C, 161);
        const auto k = random_vec<float>(n, 162), v = random_vec<float>(n, 163);
        for (int b = 0; b < B; ++b)
          for (int d = 0; d < 16; ++d) q[b * C + 32 + d] *= big;  // head 2
        const auto qi = permute_il(q, true);
        for (int i = 0; i < L; ++i) {
          auto kc = k, vc = v;
          for (int b = 0; b < B; ++b)
            for (int64_t x = (int64_t(b) * L + i + 1) * C; x < int64_t(b + 1) * L * C; ++x) kc[x] = vc[x] = NAN;
          const auto ki = permute_il(kc, true), vi = permute_il(vc, true);
          std::vector<float> got(size_t(B) * C, 3.f), want(size_t(B) * C, 3.f);
          set_simd_override(level);
          attention_decode_step_il(got.data(), qi.data(), ki.data(), vi.data(), B, L, i, 1, B - 1);
          attention_decode_step(want.data(), q.data(), kc.data(), vc.data(), B, L, 4, 16, i, 1, B - 1);
          clear_simd_override();
          expect_close(permute_il(got, false), want, 1e-5,
                       std::string(simd_name(level)) + " decode il L=" + std::to_string(L) + " i=" + std::to_string(i) +
                           " big " + std::to_string(big));
        }
      }
}

TEST(Attention, NoAllocationAfterWarmUp) {
  const int B = 4, L = 27, H = 1, D = 64, C = 64;
  const size_t n = size_t(B) * L * C;
  const auto q = random_vec<float>(n, 95), k = random_vec<float>(n, 96), v = random_vec<float>(n, 97);
  std::vector<float> out(n), att(size_t(B) * H * L * L), dq(n), dk(n), dv(n);
  for (int rep = 0; rep < 2; ++rep) {
    AllocationScope scope;
    attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, true, 0, B);
    attention_backward(dq.data(), dk.data(), dv.data(), out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H,
                       D, true, 0, B);
    if (rep == 1) {
      EXPECT_EQ(scope.count(), 0);
    }
  }
}

}  // namespace
}  // namespace matgat::test
