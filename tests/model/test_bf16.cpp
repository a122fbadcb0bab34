// ModelConfig::update_precision = "bf16": the update's passes run the linear layers with K and N
// in [17, 128] on the bf16 kernels (kernels/dense.h linear_*_bf16). Within a stated tolerance of
// the fp32 path (outputs and every gradient), act() bit for bit fp32, packed weights never stale,
// bitwise at 1 and 2 threads and between the fused and the two-call update, and the option's
// errors. The tests skip where the CPU has no AVX512-BF16 (the error test runs everywhere).
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <string>
#include <vector>

#include "core/cpu.h"
#include "core/error.h"
#include "core/thread_pool.h"
#include "model/policy.h"
#include "tests/model/model_test_util.h"
#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

// Every eligible layer kind: 64-wide blocks (MAT's attention, MAT-GAT's W, the MLPs, the heads'
// first layers), a 20-wide action head, and the continuous act_emb (K = 20). The batch spans
// 3 chunks in each shard (dW pairs rows in 128-row chunks).
ModelConfig bf16_config(const std::string& kind, bool discrete, const char* precision, int32_t n_head = 1) {
  ModelConfig c = tiny_config(kind, discrete, 6, 40, 20);
  c.n_embd = 64, c.n_head = n_head, c.n_block = 2;
  c.update_precision = precision;
  return c;
}

struct PassResult {
  std::vector<int32_t> act;
  std::vector<float> act_c, act_logp, act_value, logp, ent, value, grads;
};

// act(), then evaluate and backward (or the fused evaluate_backward) on the same batch.
PassResult run_policy(const ModelConfig& cfg, int threads, int32_t B, bool fused = false) {
  ThreadPool pool(threads);
  auto p = make_policy(cfg, B, &pool);
  randomize_params(*p, 31, 0.15f);
  const Batch b = make_batch(cfg, B, 77, true, false, 0.5);
  const size_t N = static_cast<size_t>(B) * cfg.n_agents, per = cfg.discrete ? 1 : cfg.action_dim;
  PassResult o;
  o.act.resize(N), o.act_c.resize(N * per), o.act_logp.resize(N * per), o.act_value.resize(N);
  p->act(B, b.obs.data(), b.avail.empty() ? nullptr : b.avail.data(), b.graph, ActRng{3, 100, 9}, false,
         {o.act.data(), o.act_c.data(), o.act_logp.data(), o.act_value.data()});
  o.logp.resize(N * per), o.ent.resize(N * per), o.value.resize(N);
  std::vector<float> dl(N * per, 0.25f), de(N * per, 0.1f), dv(N, -0.5f);
  std::fill(p->grads().begin(), p->grads().end(), 0.0f);
  const EvalOut out{o.logp.data(), o.ent.data(), o.value.data()};
  auto no_loss = [](int32_t, int32_t) {};
  if (fused) {
    p->evaluate_backward(b.eval_in(), out, {dl.data(), de.data(), dv.data()}, no_loss);
  } else {
    p->evaluate(b.eval_in(), out);
    p->backward(dl.data(), de.data(), dv.data());
  }
  o.grads.assign(p->grads().begin(), p->grads().end());
  return o;
}

// max |a - b| over max |b|: the error as a fraction of the array's scale
double scaled_error(const std::vector<float>& a, const std::vector<float>& b) {
  double err = 0, scale = 0;
  for (size_t i = 0; i < a.size(); ++i)
    err = std::max(err, std::fabs(double(a[i]) - b[i])), scale = std::max(scale, std::fabs(double(b[i])));
  return scale > 0 ? err / scale : err;
}

// ||a - b|| / ||b|| over one tensor's slice
double norm_error(const float* a, const float* b, size_t n) {
  double d = 0, r = 0;
  for (size_t i = 0; i < n; ++i) d += (double(a[i]) - b[i]) * (double(a[i]) - b[i]), r += double(b[i]) * b[i];
  return r > 0 ? std::sqrt(d / r) : std::sqrt(d);
}

#define SKIP_WITHOUT_BF16() \
  if (!avx512_bf16_available()) GTEST_SKIP() << "no AVX512-BF16 (or MATGAT_SIMD below avx512)"

// Tolerances: log-probs, entropies and values within 1e-2 of their scale; the whole gradient
// within 1e-2 of its norm; each tensor's within 3e-2 of its own norm plus 1e-3 of the whole
// gradient's. The second term is for tensors whose true gradient is zero or cancels: the key
// biases (softmax is shift-invariant: their fp32 "gradient" is rounding, ~1e-10 of the whole) and
// GAT's a_l (under 1% of the whole, measured 8e-2 of its own norm). bf16 rounds each input to
// 2^-9, so a layer's output moves by ~2e-3 of its scale, a chain of layers by a few times that.
TEST(Bf16Update, NearTheFp32PathAndActStaysFp32) {
  SKIP_WITHOUT_BF16();
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false})
      for (int32_t H : {1, 4}) {
        const std::string what = std::string(kind) + (discrete ? " discrete" : " continuous") + " H=" + std::to_string(H);
        const ModelConfig f = bf16_config(kind, discrete, "fp32", H), h = bf16_config(kind, discrete, "bf16", H);
        const PassResult a = run_policy(f, 2, 50), b = run_policy(h, 2, 50);
        EXPECT_EQ(a.act, b.act) << what;
        EXPECT_EQ(a.act_c, b.act_c) << what;
        EXPECT_EQ(a.act_logp, b.act_logp) << what;
        EXPECT_EQ(a.act_value, b.act_value) << what;
        EXPECT_NE(a.logp, b.logp) << what << ": the bf16 path did not run";
        EXPECT_LT(scaled_error(b.logp, a.logp), 1e-2) << what << " logp";
        EXPECT_LT(scaled_error(b.ent, a.ent), 1e-2) << what << " entropy";
        EXPECT_LT(scaled_error(b.value, a.value), 1e-2) << what << " value";
        auto p = make_policy(f, 1, nullptr);
        const double total = norm_error(a.grads.data(), std::vector<float>(a.grads.size()).data(), a.grads.size());
        const double all = norm_error(b.grads.data(), a.grads.data(), a.grads.size());
        EXPECT_LT(all, 1e-2) << what << " the whole gradient";
        double worst = 0;
        std::string worst_name;
        for (const ParamTensor& t : p->tensors()) {
          const float *g = b.grads.data() + t.offset, *r = a.grads.data() + t.offset;
          const double ref = norm_error(r, std::vector<float>(t.size).data(), t.size), e = norm_error(g, r, t.size) * ref;
          EXPECT_LT(e, 3e-2 * ref + 1e-3 * total) << what << " grad " << t.name << " (norm " << ref << ")";
          if (e / ref > worst && ref > 1e-2 * total) worst = e / ref, worst_name = t.name;
        }
        std::printf("%s: logp %.2e entropy %.2e value %.2e; gradient %.2e, worst tensor over 1%% of it %.2e (%s)\n",
                    what.c_str(), scaled_error(b.logp, a.logp), scaled_error(b.ent, a.ent),
                    scaled_error(b.value, a.value), all, worst, worst_name.c_str());
      }
}

TEST(Bf16Update, BitIdenticalAtOneAndTwoThreadsAndFused) {
  SKIP_WITHOUT_BF16();
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false}) {
      const std::string what = std::string(kind) + (discrete ? " discrete" : " continuous");
      const ModelConfig cfg = bf16_config(kind, discrete, "bf16");
      const PassResult two = run_policy(cfg, 2, 150), one = run_policy(cfg, 1, 150);
      EXPECT_EQ(one.logp, two.logp) << what;
      EXPECT_EQ(one.ent, two.ent) << what;
      EXPECT_EQ(one.value, two.value) << what;
      EXPECT_EQ(one.grads, two.grads) << what;
      for (int threads : {1, 2}) {
        const PassResult fused = run_policy(cfg, threads, 150, /*fused=*/true);
        EXPECT_EQ(fused.logp, two.logp) << what << " fused, threads " << threads;
        EXPECT_EQ(fused.value, two.value) << what << " fused, threads " << threads;
        // MAT-GAT at C = 64 differs in fp32 too (AVX-512's H = 1, F = 64 GAT backward tiles,
        // kernels/gat.h: within 1e-5 of the row-phase form), so it gets that bound here
        if (std::string(kind) == "mat") EXPECT_EQ(fused.grads, two.grads) << what << " fused, threads " << threads;
        else EXPECT_LT(scaled_error(fused.grads, two.grads), 1e-5) << what << " fused, threads " << threads;
      }
    }
}

// Every pass packs the current weights: evaluate, change the parameters, evaluate again gives what
// a fresh policy with the new parameters gives (packed copies kept from the first pass would not).
TEST(Bf16Update, PacksTheCurrentWeightsEveryPass) {
  SKIP_WITHOUT_BF16();
  for (const char* kind : {"mat", "mat-gat"})
    for (int32_t H : {1, 4}) {
      const ModelConfig cfg = bf16_config(kind, true, "bf16", H);
      const int32_t B = 20;
      const Batch b = make_batch(cfg, B, 5, true);
      const size_t N = static_cast<size_t>(B) * cfg.n_agents;
      auto no_loss = [](int32_t, int32_t) {};
      const auto pass = [&](Policy& p, bool fused) {
        std::vector<float> logp(N), ent(N), value(N), dl(N, 0.2f), dv(N, 0.3f);
        std::fill(p.grads().begin(), p.grads().end(), 0.0f);
        if (fused) {
          p.evaluate_backward(b.eval_in(), {logp.data(), ent.data(), value.data()}, {dl.data(), nullptr, dv.data()},
                              no_loss);
        } else {
          p.evaluate(b.eval_in(), {logp.data(), ent.data(), value.data()});
          p.backward(dl.data(), nullptr, dv.data());
        }
        std::vector<float> all = logp;
        all.insert(all.end(), value.begin(), value.end());
        all.insert(all.end(), p.grads().begin(), p.grads().end());
        return all;
      };
      for (bool fused : {false, true}) {
        const std::string what = std::string(kind) + " H=" + std::to_string(H) + (fused ? " fused" : "");
        auto p = make_policy(cfg, B, nullptr), q = make_policy(cfg, B, nullptr);
        randomize_params(*p, 1, 0.15f);
        const std::vector<float> first = pass(*p, fused);
        randomize_params(*p, 2, 0.15f);
        randomize_params(*q, 2, 0.15f);
        const std::vector<float> again = pass(*p, fused), fresh = pass(*q, fused);
        EXPECT_NE(first, again) << what;
        EXPECT_EQ(again, fresh) << what;
      }
    }
}

// The per-pass packing writes into the arena sized at construction: no allocation after warm-up.
TEST(Bf16Update, NoAllocationInTheUpdateAfterWarmUp) {
  SKIP_WITHOUT_BF16();
  for (const char* kind : {"mat", "mat-gat"}) {
    const ModelConfig cfg = bf16_config(kind, true, "bf16", 4);
    ThreadPool pool(2);
    const int32_t B = 30;
    auto p = make_policy(cfg, B, &pool);
    const Batch b = make_batch(cfg, B, 2, true);
    const size_t N = static_cast<size_t>(B) * cfg.n_agents;
    std::vector<float> logp(N), ent(N), value(N), dl(N, 0.25f), de(N, 0.1f), dv(N, -0.5f);
    const EvalOut eo{logp.data(), ent.data(), value.data()};
    auto no_loss = [](int32_t, int32_t) {};
    const auto update = [&] {
      p->evaluate(b.eval_in(), eo);
      p->backward(dl.data(), de.data(), dv.data());
      p->evaluate_backward(b.eval_in(), eo, {dl.data(), de.data(), dv.data()}, no_loss);
    };
    update();
    AllocationScope scope;
    for (int it = 0; it < 3; ++it) update();
    EXPECT_EQ(scope.count(), 0) << kind;
  }
}

// fp32 policies do not change with the option's existence: the default is "fp32", and a bf16
// policy's act() is the fp32 one's (above). Bad values name the key; bf16 without AVX512-BF16
// (here forced by the SIMD override, as MATGAT_SIMD=avx2 does) is a config error naming it.
TEST(Bf16Update, BadPrecisionAndMissingBf16NameTheKey) {
  EXPECT_EQ(ModelConfig{}.update_precision, "fp32");
  ModelConfig cfg = bf16_config("mat", true, "fp16");
  try {
    make_policy(cfg, 4, nullptr);
    ADD_FAILURE() << "fp16 accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("model.update_precision"), std::string::npos) << e.what();
  }
  set_simd_override(SimdLevel::Avx2);
  cfg.update_precision = "bf16";
  try {
    make_policy(cfg, 4, nullptr);
    ADD_FAILURE() << "bf16 accepted without AVX512-BF16";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("model.update_precision"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("AVX512-BF16"), std::string::npos) << e.what();
  }
  EXPECT_THROW(check_update_precision("bf16", "update-precision"), Error);
  clear_simd_override();
  EXPECT_NO_THROW(check_update_precision("fp32", "update-precision"));
}

}  // namespace
}  // namespace matgat::test
