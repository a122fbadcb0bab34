// Kernel benchmark cases (single thread, the shapes of issue 3): linear, layernorm, GELU,
// categorical, attention (causal, MAT's decoder), fused GAT vs GraphBLAS vs dense attention,
// CSR build/transpose direct vs CXSparse. Names: <kernel>/<variant>/<shape...>.
#include "bench/kernels/kernel_bench.h"

#include <benchmark/benchmark.h>

#include <algorithm>
#include <memory>
#include <new>
#include <random>
#include <string>
#include <vector>

#include "core/buffer.h"
#include "core/cpu.h"
#include "kernels/attention.h"
#include "kernels/csr.h"
#include "kernels/dense.h"
#include "kernels/distributions.h"
#include "kernels/gat.h"
#include "kernels/gat_graphblas.h"
#include "kernels/sparse_rows.h"
#include "kernels/ref/dense_ref.h"
#include "kernels/ref/distributions_ref.h"

namespace matgat {
namespace {

constexpr int kC = 64;  // model width (MAT n_embd)

// Float storage as the model's activation arena hands it out (model/acts.cpp, core/buffer.h):
// 64-byte aligned, since a std::vector's 16-byte alignment makes every 64-byte row load of the
// AVX-512 kernels split two cache lines (the fused GAT at E32 A27 H1 sight: 82.6 us aligned, 108.4
// us at 16 bytes), and from 4 MiB on transparent huge pages (causal attention fwd+bwd B3200 H4
// 1.13x, the Set form at H1 1.16x over 4 KiB pages).
using Floats = BlockVector<float>;

Floats random_floats(size_t n, uint32_t seed, float lo = -1.f, float hi = 1.f) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  Floats v(n);
  for (auto& x : v) x = u(gen);
  return v;
}

void set_counters(benchmark::State& st, double flop, double byte) {
  st.counters["flop"] = flop;
  st.counters["byte"] = byte;
}

// ---- dense -------------------------------------------------------------------------------

void bm_linear_forward(benchmark::State& st, int M, int K, int N) {
  const auto x = random_floats(size_t(M) * K, 1), W = random_floats(size_t(K) * N, 2), b = random_floats(N, 3);
  Floats y(size_t(M) * N);
  for (auto _ : st) {
    linear_forward(y.data(), x.data(), W.data(), b.data(), M, K, N, 0, M);
    benchmark::DoNotOptimize(y.data());
  }
  set_counters(st, 2.0 * M * K * N, 4.0 * (double(M) * K + double(K) * N + double(M) * N + N));
}

void bm_linear_backward(benchmark::State& st, int M, int K, int N) {
  const auto x = random_floats(size_t(M) * K, 1), W = random_floats(size_t(K) * N, 2), dy = random_floats(size_t(M) * N, 3);
  Floats dx(size_t(M) * K), dW(size_t(K) * N), db(N);
  for (auto _ : st) {
    linear_backward(dx.data(), dW.data(), db.data(), dy.data(), x.data(), W.data(), M, K, N, 0, M);
    benchmark::DoNotOptimize(dx.data());
  }
  // dx = dy W^T, dW = x^T dy (2 GEMMs); bytes: dy, x read, dx read+write, W read, dW read+write
  set_counters(st, 4.0 * M * K * N + double(M) * N,
               4.0 * (double(M) * N + double(M) * K * 3 + 3.0 * K * N + 2.0 * N));
}

// The bf16 linear (AVX512-BF16; registered only where it runs): x / dy converted in the call, W
// packed once outside the loop (the model packs once per weight update). The counts are the fp32
// lines' (useful FLOPs, fp32 bytes in and out), so the two read side by side; the "bf16" counter
// holds them to the roofline's bf16 peak (vdpbf16ps, ~1.85x the fp32 FMA's on this Zen 5).
void bm_linear_forward_bf16(benchmark::State& st, int M, int K, int N) {
  const auto x = random_floats(size_t(M) * K, 1), W = random_floats(size_t(K) * N, 2), b = random_floats(N, 3);
  Floats y(size_t(M) * N);
  BlockVector<uint32_t> Wp(size_t(linear_bf16_packed_words(K, N)));
  linear_bf16_pack(Wp.data(), W.data(), K, N);
  for (auto _ : st) {
    linear_forward_bf16(y.data(), x.data(), Wp.data(), b.data(), M, K, N, 0, M);
    benchmark::DoNotOptimize(y.data());
  }
  set_counters(st, 2.0 * M * K * N, 4.0 * (double(M) * K + double(K) * N + double(M) * N + N));
  st.counters["bf16"] = 1;
}

void bm_linear_backward_bf16(benchmark::State& st, int M, int K, int N) {
  const auto x = random_floats(size_t(M) * K, 1), W = random_floats(size_t(K) * N, 2), dy = random_floats(size_t(M) * N, 3);
  Floats dx(size_t(M) * K), dW(size_t(K) * N), db(N);
  BlockVector<uint32_t> Wtp(size_t(linear_bf16_packed_t_words(K, N)));
  linear_bf16_pack_t(Wtp.data(), W.data(), K, N);
  for (auto _ : st) {
    linear_backward_bf16(dx.data(), dW.data(), db.data(), dy.data(), x.data(), Wtp.data(), M, K, N, 0, M);
    benchmark::DoNotOptimize(dx.data());
  }
  set_counters(st, 4.0 * M * K * N + double(M) * N,
               4.0 * (double(M) * N + double(M) * K * 3 + 3.0 * K * N + 2.0 * N));
  st.counters["bf16"] = 1;
}

// reference = the plain loops of kernels/ref/dense_ref.h, the baseline of the SIMD path in the
// same run; with_dx = false is the observation layernorm's backward (no input gradient)
void bm_layernorm(benchmark::State& st, int M, int C, bool reference, bool with_dx = true) {
  const auto x = random_floats(size_t(M) * C, 4), g = random_floats(C, 5), b = random_floats(C, 6);
  const auto dy = random_floats(size_t(M) * C, 7);
  Floats y(size_t(M) * C), mean(M), rstd(M), dx(size_t(M) * C), dg(C), dbt(C);
  float* dxp = with_dx ? dx.data() : nullptr;
  for (auto _ : st) {
    if (reference) {
      ref::layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M,
                             kLayerNormEps);
      ref::layernorm_backward(dxp, dg.data(), dbt.data(), dy.data(), x.data(), mean.data(), rstd.data(), g.data(), M,
                              C, 0, M);
    } else {
      layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), M, C, 0, M);
      layernorm_backward(dxp, dg.data(), dbt.data(), dy.data(), x.data(), mean.data(), rstd.data(), g.data(), M, C, 0,
                         M);
    }
    benchmark::DoNotOptimize(dg.data());
  }
  // forward ~8 flop/element, backward ~12 (~4 without dx); bytes: x read, y write (fwd); dy,
  // x read, dx read+write (bwd)
  set_counters(st, (with_dx ? 20.0 : 12.0) * M * C, 4.0 * double(M) * C * (with_dx ? 6 : 4));
}

// Obs rows at SMAC's sparsity: each entry nonzero (U(0, 1)) with probability `density`
// (random-play 27m_vs_30m: ~0.08 of 1288).
Floats sparse_obs(int M, int K, double density, uint32_t seed) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Floats x(size_t(M) * K, 0.0f);
  for (auto& v : x)
    if (u(gen) < density) v = float(u(gen));
  return x;
}

// Obs rows shaped like random-play 27m_vs_30m MAT rows (K = 1288), where the sparse kernels
// behave unlike i.i.d. rows (session 23: a live agent's ~180 nonzeros, 45 KB of W rows at N = 64,
// mostly shared with the next agent of its env): envs of 27 agents; an env sees each of 30
// 41-column unit blocks with probability 0.97, a live agent a seen unit with 0.9 (6 fixed
// feature columns; the allies, blocks 15-29, also their last action's one-hot, one per env and
// ally), 8 own features and the agent id in the last 58 columns; an agent is dead with
// probability 0.46 (its id and 4 own features only). ~7.7% nonzero, as the real rows' 7.5%.
Floats env_obs(int M, uint32_t seed) {
  constexpr int K = 1288, A = 27, U = 30, B = 41;
  std::mt19937 gen(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Floats x(size_t(M) * K, 0.0f);
  bool seen[U];
  int act[U];
  for (int r = 0; r < M; ++r) {
    if (r % A == 0)
      for (int k = 0; k < U; ++k) seen[k] = u(gen) < 0.97, act[k] = int(u(gen) * 35.999);
    float* row = x.data() + size_t(r) * K;
    const bool live = u(gen) >= 0.46;
    for (int k = 0; live && k < U; ++k)
      if (seen[k] && u(gen) < 0.9) {
        for (int f : {0, 1, 2, 3, 4, 7}) row[B * k + f] = float(0.1 + 0.9 * u(gen));
        if (k >= U / 2) row[B * k + std::min(5 + act[k], B - 1)] = 1.0f;
      }
    for (int f = 0; f < (live ? 8 : 4); ++f) row[U * B + 3 * f] = float(0.1 + 0.9 * u(gen));
    row[K - A + r % A] = 1.0f;
  }
  return x;
}

// The obs embedding z = LN(x)·W + b forward and its weight gradient, as the model runs it on a
// chunk of rows: sparse = from the rows' nonzeros (kept compressed, as across PPO epochs) through
// the folded form; dense = LN, linear, then dW += yᵀ·dz (the model's dense path, which rebuilds
// x̂ instead of y). flop: the multiply-adds done; bytes: what each path streams (the nonzeros'
// index and value twice, or x and the LN output; z written, dz read; W, dW once).
// (envs: env_obs's rows, K = 1288, density unused)
void bm_obs_embed(benchmark::State& st, int M, int K, int N, double density, bool sparse, bool envs = false) {
  const auto x = envs ? env_obs(M, 21) : sparse_obs(M, K, density, 21), W = random_floats(size_t(K) * N, 22), dz = random_floats(size_t(M) * N, 23);
  const auto gamma = random_floats(K, 24, 0.5f, 1.5f), beta = random_floats(K, 25), b = random_floats(N, 26);
  const auto gc = random_floats(2 * size_t(N), 27);
  Floats z(size_t(M) * N), y(sparse ? 0 : size_t(M) * K), mean(M), rstd(M), dW(size_t(K) * N), db(N);
  std::vector<int32_t> rp(size_t(M) + 1), col(size_t(M) * K);
  Floats val(size_t(M) * K);
  const int64_t nnz = compress_rows(rp.data(), col.data(), val.data(), x.data(), M, K);
  const SparseRows xs{rp.data(), col.data(), val.data(), M, K};
  for (auto _ : st) {
    if (sparse) {
      sparse_rows_ln_stats(mean.data(), rstd.data(), xs);
      sparse_rows_ln_linear_forward(z.data(), xs, mean.data(), rstd.data(), gamma.data(), W.data(), gc.data(),
                                    gc.data() + N, N);
      sparse_rows_tmatmul_acc(dW.data(), xs, rstd.data(), dz.data(), N);
    } else {
      layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), gamma.data(), beta.data(), M, K, 0, M);
      linear_forward(z.data(), y.data(), W.data(), b.data(), M, K, N, 0, M);
      linear_backward(nullptr, dW.data(), db.data(), dz.data(), y.data(), W.data(), M, K, N, 0, M);
    }
    benchmark::DoNotOptimize(dW.data());
  }
  const double io = 4.0 * (2.0 * M * N + 3.0 * K * N);  // z, dz; W, dW read + write
  if (sparse)
    set_counters(st, 4.0 * double(nnz) * N, io + 2 * 8.0 * double(nnz));
  else
    set_counters(st, 4.0 * double(M) * K * N, io + 4.0 * double(M) * K * 4);  // x; y written, read twice
  st.counters["nnz"] = double(nnz);
}

// Compressing the obs rows (once per update in the trainer): x read, the nonzeros written.
void bm_compress_rows(benchmark::State& st, int M, int K, double density, bool envs = false) {
  const auto x = envs ? env_obs(M, 21) : sparse_obs(M, K, density, 21);
  std::vector<int32_t> rp(size_t(M) + 1), col(size_t(M) * K);
  Floats val(size_t(M) * K);
  int64_t nnz = 0;
  for (auto _ : st) {
    nnz = compress_rows(rp.data(), col.data(), val.data(), x.data(), M, K);
    benchmark::DoNotOptimize(val.data());
  }
  set_counters(st, 0, 4.0 * double(M) * K + 8.0 * double(nnz) + 4.0 * M);
  st.counters["nnz"] = double(nnz);
}

void bm_gelu(benchmark::State& st, int64_t n, bool reference) {
  const auto x = random_floats(n, 8, -3, 3), dy = random_floats(n, 9);
  Floats y(n), dx(n);
  for (auto _ : st) {
    if (reference) {
      ref::gelu_forward(y.data(), x.data(), 0, n);
      ref::gelu_backward(dx.data(), dy.data(), x.data(), 0, n);
    } else {
      gelu_forward(y.data(), x.data(), 0, n);
      gelu_backward(dx.data(), dy.data(), x.data(), 0, n);
    }
    benchmark::DoNotOptimize(dx.data());
  }
  // erf and exp counted as ~20 flop each (polynomial evaluations)
  set_counters(st, 50.0 * n, 4.0 * n * 5);
}

// The pair evaluate() / backward() run: the forward leaves gelu'(x) in x's place (restored from
// x0 each iteration, a copy counted in the bytes), the backward streams dx += dy·slope.
void bm_gelu_train(benchmark::State& st, int64_t n, bool reference) {
  const auto x0 = random_floats(n, 8, -3, 3), dy = random_floats(n, 9);
  Floats y(n), s(n), dx(n);
  for (auto _ : st) {
    std::copy(x0.begin(), x0.end(), s.begin());
    if (reference) {
      ref::gelu_forward_train(y.data(), s.data(), 0, n);
      ref::gelu_backward_slope(dx.data(), dy.data(), s.data(), 0, n);
    } else {
      gelu_forward_train(y.data(), s.data(), 0, n);
      gelu_backward_slope(dx.data(), dy.data(), s.data(), 0, n);
    }
    benchmark::DoNotOptimize(dx.data());
  }
  // one erf and one exp (~20 flop each) and ~6 more; bytes: the copy (2), x read, y and the slope
  // written (3), dy, slope, dx read and dx written (4)
  set_counters(st, 46.0 * n, 4.0 * n * 9);
}

void bm_categorical(benchmark::State& st, int M, int K, bool reference) {
  const auto z = random_floats(size_t(M) * K, 10, -3, 3);
  std::vector<uint8_t> avail(size_t(M) * K, 1);
  std::vector<int32_t> act(M);
  for (int i = 0; i < M; ++i) act[i] = i % K, avail[size_t(i) * K + (i + 1) % K] = 0;
  Floats la(M), ent(M), lse(M), dz(size_t(M) * K), g(M, 1.f);
  for (auto _ : st) {
    // the model's use: dz written (Dx::Set), not accumulated
    if (reference) {
      ref::categorical_forward(la.data(), ent.data(), lse.data(), z.data(), avail.data(), act.data(), M, K, 0, M);
      ref::categorical_backward(dz.data(), g.data(), g.data(), z.data(), lse.data(), avail.data(), ent.data(),
                                act.data(), M, K, 0, M, Dx::Set);
    } else {
      categorical_forward(la.data(), ent.data(), lse.data(), z.data(), avail.data(), act.data(), M, K, 0, M);
      categorical_backward(dz.data(), g.data(), g.data(), z.data(), lse.data(), avail.data(), ent.data(), act.data(),
                           M, K, 0, M, Dx::Set);
    }
    benchmark::DoNotOptimize(dz.data());
  }
  // flop: an exp (~20) per entry in each pass; bytes: z and the mask read by the forward and again
  // by the backward, dz written (the per-row lse, entropy, logp_a are K times smaller: left out)
  set_counters(st, 2.0 * 20.0 * M * K, double(M) * K * (4 + 1 + 4 + 1 + 4));
}

// masked log-softmax forward + backward (the decoder's action head at decode time)
void bm_log_softmax(benchmark::State& st, int M, int K, bool reference) {
  const auto z = random_floats(size_t(M) * K, 18, -3, 3), g = random_floats(size_t(M) * K, 19);
  std::vector<uint8_t> avail(size_t(M) * K, 1);
  for (int i = 0; i < M; ++i) avail[size_t(i) * K + (i + 1) % K] = 0;
  Floats lp(size_t(M) * K), dz(size_t(M) * K);
  for (auto _ : st) {
    if (reference) {
      ref::log_softmax_forward(lp.data(), z.data(), avail.data(), M, K, 0, M);
      ref::log_softmax_backward(dz.data(), g.data(), lp.data(), avail.data(), M, K, 0, M);
    } else {
      log_softmax_forward(lp.data(), z.data(), avail.data(), M, K, 0, M);
      log_softmax_backward(dz.data(), g.data(), lp.data(), avail.data(), M, K, 0, M);
    }
    benchmark::DoNotOptimize(dz.data());
  }
  // exp counted as ~20 flop, twice (forward, backward); bytes: z, mask, logp w+r, dlogp, dz rw
  set_counters(st, 2.0 * 24.0 * M * K, double(M) * K * (4 + 2 + 8 + 4 + 8));
}

// ---- attention ---------------------------------------------------------------------------

double attention_flop(int B, int L, int H, int D, bool causal) {
  const double pairs = causal ? 0.5 * L * (L + 1) : double(L) * L;
  return double(B) * H * pairs * (12.0 * D + 8.0);  // fwd: QK^T, PV; bwd: dP, dV, dQ, dK; softmax
}
double attention_byte(int B, int L, int H, int D, Dx mode = Dx::Add) {
  const double act = double(B) * L * H * D;
  // the two calls' compulsory bytes, as gat_byte counts Wh in both of its calls: the forward reads
  // q, k, v and writes out (4), the backward reads q, k, v, dout (4) and reads and writes dq, dk,
  // dv, since it accumulates (6; written only, 3, under Dx::Set); att written and read. (Until
  // session 21 q, k, v were counted once, the bytes of a fused forward + backward that the
  // two-call contract cannot be: at B3200 each call reads them from memory.)
  return 4.0 * (act * (mode == Dx::Set ? 11 : 14) + 2.0 * B * H * double(L) * L);
}

// Dx::Set: the backward writes dq, dk, dv (the model's call, no zero fill before it). il: H = 4 in
// the head-interleaved column order (attention_forward_il: the model's order for H = 4, D = 16)
void bm_attention(benchmark::State& st, int B, int L, int H, bool causal, Dx mode = Dx::Add, bool il = false) {
  const int D = kC / H;
  const size_t n = size_t(B) * L * kC;
  const auto q = random_floats(n, 11), k = random_floats(n, 12), v = random_floats(n, 13), dout = random_floats(n, 14);
  Floats out(n), att(size_t(B) * H * L * L), dq(n), dk(n), dv(n);
  for (auto _ : st) {
    if (il) {
      attention_forward_il(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, causal, 0, B);
      attention_backward_il(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B,
                            L, causal, 0, B, mode);
    } else {
      attention_forward(out.data(), att.data(), q.data(), k.data(), v.data(), B, L, H, D, causal, 0, B);
      attention_backward(dq.data(), dk.data(), dv.data(), dout.data(), att.data(), q.data(), k.data(), v.data(), B, L,
                         H, D, causal, 0, B, mode);
    }
    benchmark::DoNotOptimize(dq.data());
  }
  set_counters(st, attention_flop(B, L, H, D, causal), attention_byte(B, L, H, D, mode));
}

void bm_attention_decode(benchmark::State& st, int B, int L, int H) {
  const int D = kC / H;
  const size_t n = size_t(B) * L * kC;
  const auto q = random_floats(size_t(B) * kC, 15), k = random_floats(n, 16), v = random_floats(n, 17);
  Floats out(size_t(B) * kC);
  for (auto _ : st) {
    for (int i = 0; i < L; ++i)
      attention_decode_step(out.data(), q.data(), k.data(), v.data(), B, L, H, D, i, 0, B);
    benchmark::DoNotOptimize(out.data());
  }
  set_counters(st, double(B) * H * 0.5 * L * (L + 1) * (4.0 * D + 6), 4.0 * double(B) * L * kC * 2 + 8.0 * B * kC * L);
  // the per-step contract re-reads each sample's whole prefix: step i reads i + 1 rows of k and v
  st.counters["reread_byte"] = 4.0 * double(B) * kC * 2 * 0.5 * L * (L + 1) + 8.0 * B * kC * L;
  st.counters["reread_set_byte"] = 4.0 * double(B) * L * kC * 2;  // the k and v caches the re-reads come from
}

// ---- graph attention ---------------------------------------------------------------------

// E blocks of A agents, pair (i, j) an edge with probability density, self-loops always.
struct BenchGraph {
  int32_t n = 0;
  std::vector<int32_t> rp, col, trp, tcol, perm;
  CsrView view() const { return {n, rp[n], rp.data(), col.data()}; }
  CsrTransposeView tview() const { return {{n, trp[n], trp.data(), tcol.data()}, perm.data()}; }
};

std::vector<uint8_t> block_adjacency(int E, int A, double density, uint32_t seed) {
  std::mt19937 gen(seed);
  std::bernoulli_distribution coin(density);
  std::vector<uint8_t> adj(size_t(E) * A * A);
  for (auto& a : adj) a = coin(gen) ? 1 : 0;
  return adj;
}

BenchGraph make_graph(int E, int A, double density) {
  BenchGraph g;
  g.n = E * A;
  const auto adj = block_adjacency(E, A, density, 21);
  g.rp.resize(g.n + 1), g.col.resize(size_t(E) * A * A);
  CsrOut out{g.n, int32_t(g.col.size()), g.rp.data(), g.col.data()};
  csr_from_adjacency(out, adj.data(), E, A, true);
  g.trp.resize(g.n + 1), g.tcol.resize(g.col.size()), g.perm.resize(g.col.size());
  CsrOut t{g.n, int32_t(g.tcol.size()), g.trp.data(), g.tcol.data()};
  csr_transpose(t, g.perm.data(), g.view(), g.n);
  return g;
}

// Per-edge-head: fwd score/exp/normalise ~6 + weighted sum 2F; bwd rows dot 2F + ~6; bwd cols
// axpy 2F + 1. Per node-head: score part of dWh and da_l/da_r, 8F.
double gat_flop(double nnz, double N, int H, int F) { return nnz * H * (6.0 * F + 13) + N * H * 8.0 * F; }
double gat_byte(double nnz, double N, int H, int F) {
  const double node = N * H * F;
  // fwd: csr, s_l/s_r, Wh, out, alpha; the one-pass backward: csr, csr^T+perm, s_l/s_r, dout, Wh,
  // alpha, dWh written (Dx::Set); dpre and ds_l stay in a block's stack tiles (until session 12
  // the two-phase backward's 3(N + nnz) + nnz + 4NH + 7 node + 5 nnz·H: dpre out and back, dWh rw)
  return 4.0 * (3 * (N + nnz) + nnz + 4 * N * H + node * 5 + nnz * H * 2);
}

struct GatData {
  BenchGraph g;
  int H, F;
  Floats wh, sl, sr, dout, al, ar, out, alpha, dwh, dal, dar;
  GatData(int E, int A, double density, int heads) : g(make_graph(E, A, density)), H(heads), F(kC / heads) {
    const size_t n = size_t(g.n), nnz = size_t(g.rp[g.n]);
    wh = random_floats(n * kC, 31), sl = random_floats(n * H, 32), sr = random_floats(n * H, 33);
    dout = random_floats(n * kC, 34), al = random_floats(kC, 35), ar = random_floats(kC, 36);
    out.resize(n * kC), alpha.resize(nnz * H), dwh.resize(n * kC);
    dal.resize(kC), dar.resize(kC);
  }
  double nnz() const { return g.rp[g.n]; }
};

void bm_gat_fused(benchmark::State& st, int E, int A, double density, int H) {
  GatData d(E, A, density, H);
  const int n = d.g.n;
  for (auto _ : st) {
    gat_aggregate_forward(d.out.data(), d.alpha.data(), d.wh.data(), d.sl.data(), d.sr.data(), d.g.view(), H, d.F,
                          GatHeads::Concat, 0, n);
    // the model's call (model/mat_policy.cpp mix_backward): one pass, dWh written
    gat_aggregate_backward(d.dwh.data(), d.dal.data(), d.dar.data(), d.dout.data(), d.alpha.data(), d.wh.data(),
                           d.sl.data(), d.sr.data(), d.al.data(), d.ar.data(), d.g.view(), d.g.tview(), H, d.F,
                           GatHeads::Concat, 0, n, Dx::Set);
    benchmark::DoNotOptimize(d.dwh.data());
  }
  set_counters(st, gat_flop(d.nnz(), n, H, d.F), gat_byte(d.nnz(), n, H, d.F));
  st.counters["nnz"] = d.nnz();
}

void bm_gat_graphblas(benchmark::State& st, int E, int A, double density, int H) {
  GatData d(E, A, density, H);
  GatGraphBlas oracle(d.g.view());
  for (auto _ : st) {
    oracle.forward(d.out.data(), d.alpha.data(), d.wh.data(), d.sl.data(), d.sr.data(), H, d.F, GatHeads::Concat);
    oracle.backward(d.dwh.data(), d.dal.data(), d.dar.data(), d.dout.data(), d.wh.data(), d.sl.data(), d.sr.data(),
                    d.al.data(), d.ar.data(), H, d.F, GatHeads::Concat);
    benchmark::DoNotOptimize(d.dwh.data());
  }
  // the same useful work as the fused kernel, so GFLOP/s compare directly
  set_counters(st, gat_flop(d.nnz(), d.g.n, H, d.F), gat_byte(d.nnz(), d.g.n, H, d.F));
  st.counters["nnz"] = d.nnz();
}

// ---- CSR construction --------------------------------------------------------------------

// Edges in row order (as a producer walking its rows emits them: the direct builder's one-pass
// path) or shuffled (its counting sort).
void bm_csr_build(benchmark::State& st, int E, int A, bool suitesparse, bool shuffled = false) {
  const auto adj = block_adjacency(E, A, 0.5, 41);
  std::vector<int32_t> rows, cols;
  for (int e = 0; e < E; ++e)
    for (int i = 0; i < A; ++i)
      for (int j = 0; j < A; ++j)
        if (adj[(size_t(e) * A + i) * A + j] || i == j) rows.push_back(e * A + i), cols.push_back(e * A + j);
  const int n = E * A, m = int(rows.size());
  if (shuffled) {
    std::mt19937 gen(42);
    for (int k = m - 1; k > 0; --k) {
      const int j = int(gen() % uint32_t(k + 1));
      std::swap(rows[k], rows[j]), std::swap(cols[k], cols[j]);
    }
  }
  std::vector<int32_t> rp(n + 1), col(m), trp(n + 1), tcol(m), perm(m);
  CsrOut out{n, m, rp.data(), col.data()}, t{n, m, trp.data(), tcol.data()};
  for (auto _ : st) {
    if (suitesparse) {
      csr_from_edges_suitesparse(out, rows.data(), cols.data(), m, n, n);
      csr_transpose_suitesparse(t, perm.data(), out.view(), n);
    } else {
      csr_from_edges(out, rows.data(), cols.data(), m, n, n);
      csr_transpose(t, perm.data(), out.view(), n);
    }
    benchmark::DoNotOptimize(perm.data());
  }
  set_counters(st, 0, 4.0 * (2.0 * m + m + n + 3.0 * m + n));
  st.counters["nnz"] = m;
}

void bm_csr_adjacency(benchmark::State& st, int E, int A) {
  const auto adj = block_adjacency(E, A, 0.5, 41);
  const int n = E * A;
  std::vector<int32_t> rp(n + 1), col(size_t(E) * A * A);
  CsrOut out{n, int32_t(col.size()), rp.data(), col.data()};
  for (auto _ : st) {
    csr_from_adjacency(out, adj.data(), E, A, true);
    benchmark::DoNotOptimize(col.data());
  }
  set_counters(st, 0, double(E) * A * A + 4.0 * (rp[n] + n));
  st.counters["nnz"] = rp[n];
}

template <typename F>
void add(const std::string& name, double min_time, F&& fn) {
  benchmark::RegisterBenchmark(name.c_str(), std::forward<F>(fn))->MinTime(min_time)->Unit(benchmark::kMicrosecond);
}

std::string s(int v) { return std::to_string(v); }

}  // namespace

void register_kernel_benchmarks(const KernelBenchOptions& o) {
  static bool done = false;
  if (done) return;
  done = true;
  const double t = o.quick ? std::min(o.min_time, 0.05) : o.min_time;
  // PPO batch rows: 32 envs x 100 steps x 27 agents; a rollout step: 32 envs x 27 agents
  const std::vector<int> rows = o.quick ? std::vector<int>{864} : std::vector<int>{864, 86400};
  for (int M : rows) {
    add("linear_forward/M" + s(M) + "/K64/N64", t, [M](benchmark::State& st) { bm_linear_forward(st, M, 64, 64); });
    add("linear_backward/M" + s(M) + "/K64/N64", t, [M](benchmark::State& st) { bm_linear_backward(st, M, 64, 64); });
    // the action head of 27m_vs_30m (36 actions): the masked tiles of the narrow layers
    add("linear_forward/M" + s(M) + "/K64/N36", t, [M](benchmark::State& st) { bm_linear_forward(st, M, 64, 36); });
    add("linear_backward/M" + s(M) + "/K64/N36", t, [M](benchmark::State& st) { bm_linear_backward(st, M, 64, 36); });
    // diagnostics: MMM2's action head (18 actions) and the value head (1), the narrow backward's bands
    add("linear_backward/M" + s(M) + "/K64/N18", t, [M](benchmark::State& st) { bm_linear_backward(st, M, 64, 18); });
    add("linear_backward/M" + s(M) + "/K64/N1", t, [M](benchmark::State& st) { bm_linear_backward(st, M, 64, 1); });
    if (avx512_bf16_available())
      for (int N : {64, 36, 18}) {  // 18: MMM2's action head (the tailed forward at FV 1, the dWᵀ bands)
        add("linear_forward_bf16/M" + s(M) + "/K64/N" + s(N), t,
            [M, N](benchmark::State& st) { bm_linear_forward_bf16(st, M, 64, N); });
        add("linear_backward_bf16/M" + s(M) + "/K64/N" + s(N), t,
            [M, N](benchmark::State& st) { bm_linear_backward_bf16(st, M, 64, N); });
      }
    add("layernorm_fwd_bwd/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_layernorm(st, M, 64, false); });
    add("layernorm_fwd_bwd_ref/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_layernorm(st, M, 64, true); });
    add("gelu_fwd_bwd/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_gelu(st, int64_t(M) * 64, false); });
    add("gelu_fwd_bwd_ref/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_gelu(st, int64_t(M) * 64, true); });
    add("gelu_train_pair/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_gelu_train(st, int64_t(M) * 64, false); });
    add("gelu_train_pair_ref/M" + s(M) + "/C64", t, [M](benchmark::State& st) { bm_gelu_train(st, int64_t(M) * 64, true); });
    add("categorical_fwd_bwd/M" + s(M) + "/K36", t, [M](benchmark::State& st) { bm_categorical(st, M, 36, false); });
    add("categorical_fwd_bwd_ref/M" + s(M) + "/K36", t, [M](benchmark::State& st) { bm_categorical(st, M, 36, true); });
    add("log_softmax_fwd_bwd/M" + s(M) + "/K36", t, [M](benchmark::State& st) { bm_log_softmax(st, M, 36, false); });
    add("log_softmax_fwd_bwd_ref/M" + s(M) + "/K36", t, [M](benchmark::State& st) { bm_log_softmax(st, M, 36, true); });
  }
  // the observation layernorm of 27m_vs_30m (width 1288, no input gradient), a tenth of a batch
  const int obs_rows = o.quick ? 256 : 8640;
  add("layernorm_fwd_bwd_nodx/M" + s(obs_rows) + "/C1288", t,
      [obs_rows](benchmark::State& st) { bm_layernorm(st, obs_rows, 1288, false, false); });
  add("layernorm_fwd_bwd_nodx_ref/M" + s(obs_rows) + "/C1288", t,
      [obs_rows](benchmark::State& st) { bm_layernorm(st, obs_rows, 1288, true, false); });
  // the whole obs embedding at 27m_vs_30m's width and sparsity (8% nonzero): from the nonzeros,
  // and LN + the dense linear layer (the baseline in the same run); and the compression
  add("obs_embed_fwd_bwd/sparse/M" + s(obs_rows) + "/K1288/N64/d8", t,
      [obs_rows](benchmark::State& st) { bm_obs_embed(st, obs_rows, 1288, 64, 0.08, true); });
  add("obs_embed_fwd_bwd/dense/M" + s(obs_rows) + "/K1288/N64/d8", t,
      [obs_rows](benchmark::State& st) { bm_obs_embed(st, obs_rows, 1288, 64, 0.08, false); });
  add("compress_rows/M" + s(obs_rows) + "/K1288/d8", t,
      [obs_rows](benchmark::State& st) { bm_compress_rows(st, obs_rows, 1288, 0.08); });
  // the same on rows shaped like the model's (env_obs), where the kernels' caching differs
  add("obs_embed_fwd_bwd/sparse_envs/M" + s(obs_rows) + "/K1288/N64", t,
      [obs_rows](benchmark::State& st) { bm_obs_embed(st, obs_rows, 1288, 64, 0.0, true, true); });
  add("compress_rows_envs/M" + s(obs_rows) + "/K1288", t,
      [obs_rows](benchmark::State& st) { bm_compress_rows(st, obs_rows, 1288, 0.0, true); });
  // attention: B = envs x steps, L = agents
  const std::vector<int> batches = o.quick ? std::vector<int>{32} : std::vector<int>{32, 3200};
  for (int B : batches)
    for (int H : {1, 4}) {
      add("attention_causal_fwd_bwd/B" + s(B) + "/L27/H" + s(H), t,
          [B, H](benchmark::State& st) { bm_attention(st, B, 27, H, true); });
      add("attention_causal_fwd_bwd_set/B" + s(B) + "/L27/H" + s(H), t,
          [B, H](benchmark::State& st) { bm_attention(st, B, 27, H, true, Dx::Set); });
      add("attention_decode_all/B" + s(B) + "/L27/H" + s(H), t,
          [B, H](benchmark::State& st) { bm_attention_decode(st, B, 27, H); });
      if (H != 4) continue;
      // the order the model's update runs H = 4 in (model/mat_policy.cpp): the same counts
      add("attention_causal_fwd_bwd_il/B" + s(B) + "/L27/H4", t,
          [B](benchmark::State& st) { bm_attention(st, B, 27, 4, true, Dx::Add, true); });
      add("attention_causal_fwd_bwd_set_il/B" + s(B) + "/L27/H4", t,
          [B](benchmark::State& st) { bm_attention(st, B, 27, 4, true, Dx::Set, true); });
    }
  // GAT aggregation forward+backward: fused vs GraphBLAS vs dense attention on the same nodes
  for (int E : batches)
    for (int A : {3, 27})
      for (int H : {1, 4})
        for (double density : {0.5, 1.0}) {
          const std::string shape =
              "/E" + s(E) + "/A" + s(A) + "/H" + s(H) + (density < 1.0 ? "/sight" : "/complete");
          add("gat_fused_fwd_bwd" + shape, t,
              [=](benchmark::State& st) { bm_gat_fused(st, E, A, density, H); });
          if (!(E > 32 && A > 3 && o.quick))
            add("gat_graphblas_fwd_bwd" + shape, t,
                [=](benchmark::State& st) { bm_gat_graphblas(st, E, A, density, H); });
          add("gat_dense_attention_fwd_bwd" + shape, t,
              [=](benchmark::State& st) { bm_attention(st, E, A, H, false); });
        }
  // CSR: a rollout step's graph (32 envs x 27 agents) and a whole rollout's worth
  for (int E : batches) {
    add("csr_build_transpose/direct/E" + s(E) + "/A27", t, [E](benchmark::State& st) { bm_csr_build(st, E, 27, false); });
    add("csr_build_transpose/direct_shuffled/E" + s(E) + "/A27", t,
        [E](benchmark::State& st) { bm_csr_build(st, E, 27, false, true); });
    add("csr_build_transpose/cxsparse/E" + s(E) + "/A27", t,
        [E](benchmark::State& st) { bm_csr_build(st, E, 27, true); });
    add("csr_from_adjacency/E" + s(E) + "/A27", t, [E](benchmark::State& st) { bm_csr_adjacency(st, E, 27); });
  }
}

}  // namespace matgat
