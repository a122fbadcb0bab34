// The Policy contract: parameter counts and init as MAT's, act() == evaluate(), MAT-GAT vs MAT
// differ only in the Mix layer, determinism at 1 and 2 threads, no allocation after warm-up.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <set>
#include <vector>

#include "core/error.h"
#include "core/thread_pool.h"
#include "model/flops.h"
#include "model/params.h"
#include "model/policy.h"
#include "tests/model/model_test_util.h"
#include "tests/support/alloc_counter.h"

namespace matgat::test {
namespace {

ModelConfig mat_config(const std::string& kind, int32_t A, int32_t O, int32_t K, bool discrete = true) {
  ModelConfig c;
  c.kind = kind;
  c.n_agents = A;
  c.obs_dim = O;
  c.action_dim = K;
  c.discrete = discrete;
  return c;
}

// mat-facts.md §4: the parameters MAT's PyTorch model trains (its dead tensors excluded).
TEST(ParamCount, MatMatchesMatsTrainedParameters) {
  EXPECT_EQ(model::param_count(mat_config("mat", 3, 64, 9)), 81610u);          // 3m, MAT wrapper obs
  EXPECT_EQ(model::param_count(mat_config("mat", 3, 30, 9)), 79366u);          // 3m, vanilla obs
  EXPECT_EQ(model::param_count(mat_config("mat", 27, 285, 36)), 99679u);       // 27m_vs_30m vanilla
  EXPECT_EQ(model::param_count(mat_config("mat", 27, 1288, 36)), 165877u);     // 27m_vs_30m MAT wrapper
  EXPECT_EQ(model::param_count(mat_config("mat", 6, 13, 1, false)), 77213u);   // HalfCheetah 6x1
}

// MAT-GAT replaces the encoder attention's 4 (C x C + C) by W (C x C) + a_l + a_r (2 C).
TEST(ParamCount, MatGatReplacesOnlyTheEncoderAttention) {
  const int C = 64;
  const size_t mat = model::param_count(mat_config("mat", 3, 64, 9));
  const size_t gat = model::param_count(mat_config("mat-gat", 3, 64, 9));
  EXPECT_EQ(mat - gat, static_cast<size_t>(4 * (C * C + C) - (C * C + 2 * C)));
  EXPECT_EQ(gat, 69194u);
}

TEST(Init, MatsInitialisation) {
  ModelConfig c = mat_config("mat", 3, 64, 9);
  auto p = make_policy(c, 4, nullptr);
  auto params = p->params();
  for (const ParamTensor& t : p->tensors()) {
    const float* v = params.data() + t.offset;
    if (t.name.ends_with(".g")) {
      for (size_t i = 0; i < t.size; ++i) ASSERT_EQ(v[i], 1.0f) << t.name;
    } else if (t.name.ends_with(".b")) {
      for (size_t i = 0; i < t.size; ++i) ASSERT_EQ(v[i], 0.0f) << t.name;
    } else if (t.name.ends_with(".W")) {
      // W (in, out): torch's (out, in) weight is orthogonal -> W^T W or W W^T = gain^2 I
      const bool gelu = t.name.find("fc1") != std::string::npos || t.name.find("obs_fc") != std::string::npos ||
                        t.name.find("act_emb") != std::string::npos;
      const double gain = gelu ? std::sqrt(2.0) : 0.01;
      const int in = t.shape[0], out = t.shape[1];
      const int m = std::min(in, out);
      // Gram of the smaller side: columns of W if out <= in... compare over the orthonormal side.
      for (int a = 0; a < m; ++a)
        for (int b = 0; b < m; ++b) {
          double dot = 0;
          if (in >= out)  // columns of W (one per output) orthonormal
            for (int i = 0; i < in; ++i) dot += double(v[i * out + a]) * v[i * out + b];
          else  // rows of W (one per input) orthonormal
            for (int o = 0; o < out; ++o) dot += double(v[a * out + o]) * v[b * out + o];
          ASSERT_NEAR(dot, a == b ? gain * gain : 0.0, 1e-5 * gain * gain + 1e-7) << t.name << " " << a << "," << b;
        }
    }
  }
  // continuous: log_std = 1 -> std = 0.5 sigmoid(1) ~ 0.366
  auto pc = make_policy(mat_config("mat", 6, 13, 1, false), 2, nullptr);
  const ParamTensor* ls = find_tensor(*pc, "decoder.log_std");
  ASSERT_NE(ls, nullptr);
  EXPECT_EQ(pc->params()[ls->offset], 1.0f);
}

TEST(Init, SameSeedSameParametersAndSharedTensorsAgreeAcrossModels) {
  auto a = make_policy(mat_config("mat", 3, 64, 9), 2, nullptr);
  auto b = make_policy(mat_config("mat", 3, 64, 9), 2, nullptr);
  auto g = make_policy(mat_config("mat-gat", 3, 64, 9), 2, nullptr);
  ASSERT_EQ(0, std::memcmp(a->params().data(), b->params().data(), a->params().size_bytes()));
  for (const ParamTensor& t : a->tensors()) {
    const ParamTensor* u = find_tensor(*g, t.name);
    if (!u) continue;
    ASSERT_EQ(0, std::memcmp(a->params().data() + t.offset, g->params().data() + u->offset, t.size * 4)) << t.name;
  }
  ModelConfig other = mat_config("mat", 3, 64, 9);
  other.init_seed = 2;
  auto d = make_policy(other, 2, nullptr);
  EXPECT_NE(0, std::memcmp(a->params().data(), d->params().data(), a->params().size_bytes()));
}

TEST(Config, BadConfigNamesTheField) {
  ModelConfig c = mat_config("mat-gta", 3, 64, 9);
  try {
    make_policy(c, 2, nullptr);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("mat-gat"), std::string::npos) << e.what();
  }
  c = mat_config("mat", 3, 64, 9);
  c.n_head = 3;
  EXPECT_THROW(make_policy(c, 2, nullptr), Error);
}

// ---- act vs evaluate ----------------------------------------------------------------------------

struct ActCase {
  const char* kind;
  bool discrete;
  bool masked;
  int32_t n_block;
};

class ActEvaluate : public ::testing::TestWithParam<ActCase> {};

TEST_P(ActEvaluate, SameLogProbsAndValuesOnTheSameActions) {
  const ActCase cs = GetParam();
  ModelConfig cfg = tiny_config(cs.kind, cs.discrete, /*A=*/5, /*O=*/7, /*K=*/6);
  cfg.n_embd = 16;
  cfg.n_block = cs.n_block;
  const int32_t B = 9;
  ThreadPool pool(2);
  auto p = make_policy(cfg, B, &pool);
  randomize_params(*p, 3, 0.5f);
  Batch b = make_batch(cfg, B, 21, cs.masked);
  const size_t N = static_cast<size_t>(B) * cfg.n_agents, per = cfg.discrete ? 1 : cfg.action_dim;
  for (bool det : {false, true}) {
    std::vector<int32_t> act(N);
    std::vector<float> act_c(N * per), logp(N * per), value(N);
    ActOut out{cfg.discrete ? act.data() : nullptr, cfg.discrete ? nullptr : act_c.data(), logp.data(), value.data()};
    p->act(B, b.obs.data(), cs.masked ? b.avail.data() : nullptr, b.graph, ActRng{17, 0, 4}, det, out);
    if (cfg.discrete) {
      for (size_t r = 0; r < N; ++r) {
        ASSERT_GE(act[r], 0);
        ASSERT_LT(act[r], cfg.action_dim);
        if (cs.masked) {
          ASSERT_TRUE(b.avail[r * cfg.action_dim + act[r]]) << "sampled an unavailable action";
        }
      }
      b.actions = act;
    } else {
      b.actions_cont = act_c;
    }
    std::vector<float> elogp(N * per), eent(N * per), evalue(N);
    p->evaluate(b.eval_in(cs.masked), {elogp.data(), eent.data(), evalue.data()});
    for (size_t i = 0; i < N * per; ++i) ASSERT_NEAR(logp[i], elogp[i], 1e-5 * std::max(1.0f, std::fabs(elogp[i]))) << i;
    for (size_t i = 0; i < N; ++i) ASSERT_NEAR(value[i], evalue[i], 1e-5) << i;
  }
}

INSTANTIATE_TEST_SUITE_P(Models, ActEvaluate,
                         ::testing::Values(ActCase{"mat", true, true, 1}, ActCase{"mat", true, false, 2},
                                           ActCase{"mat", false, false, 1}, ActCase{"mat-gat", true, true, 1},
                                           ActCase{"mat-gat", false, false, 2}),
                         [](const ::testing::TestParamInfo<ActCase>& i) {
                           return std::string(i.param.kind == std::string("mat") ? "mat" : "matgat") +
                                  (i.param.discrete ? "_discrete" : "_continuous") +
                                  (i.param.masked ? "_masked" : "_unmasked") + "_blocks" +
                                  std::to_string(i.param.n_block);
                         });

TEST(Act, SamplesDependOnTheSeedAndFollowTheDistribution) {
  ModelConfig cfg = tiny_config("mat", true, 2, 3, 3);
  const int32_t B = 4000;
  auto p = make_policy(cfg, B, nullptr);
  Batch b = make_batch(cfg, B, 1, false);
  // identical obs for every sample: the empirical frequency of agent 0's action must match exp(logp)
  for (int32_t s = 1; s < B; ++s)
    std::memcpy(b.obs.data() + s * 2 * 3, b.obs.data(), sizeof(float) * 6);
  randomize_params(*p, 5, 1.0f);
  std::vector<int32_t> act(B * 2), act2(B * 2);
  std::vector<float> logp(B * 2), value(B * 2);
  p->act(B, b.obs.data(), nullptr, b.graph, ActRng{1, 0, 0}, false, {act.data(), nullptr, logp.data(), value.data()});
  std::vector<double> freq(3, 0.0), prob(3, 0.0);
  for (int32_t s = 0; s < B; ++s) {
    freq[act[s * 2]] += 1.0 / B;
    prob[act[s * 2]] = std::exp(double(logp[s * 2]));
  }
  for (int k = 0; k < 3; ++k)
    if (prob[k] > 0) {
      EXPECT_NEAR(freq[k], prob[k], 0.03) << k;
    }
  p->act(B, b.obs.data(), nullptr, b.graph, ActRng{2, 0, 0}, false, {act2.data(), nullptr, logp.data(), value.data()});
  EXPECT_NE(act, act2);
}

// ---- MAT-GAT vs MAT -------------------------------------------------------------------------------

// With zero attention vectors, GAT on the complete graph averages Wh over all agents; MAT's
// attention with zero q/k weights averages v over all agents. Setting MAT's v = GAT's W,
// proj = identity (biases 0) makes the two Mix layers equal, so if nothing else differs the two
// models give the same outputs and the same gradients for every shared tensor.
TEST(MatGatVsMat, DifferOnlyInTheMixLayer) {
  ModelConfig gc = tiny_config("mat-gat", true, 4, 6, 5);
  gc.n_embd = 8;
  gc.n_head = 1;
  ModelConfig mc = gc;
  mc.kind = "mat";
  const int32_t B = 5;
  auto g = make_policy(gc, B, nullptr);
  auto m = make_policy(mc, B, nullptr);
  randomize_params(*m, 8);
  // names: MAT-GAT's tensors = MAT's minus the encoder attention plus the GAT tensors
  std::set<std::string> only_m, only_g;
  for (const ParamTensor& t : m->tensors())
    if (!find_tensor(*g, t.name)) only_m.insert(t.name);
  for (const ParamTensor& t : g->tensors())
    if (!find_tensor(*m, t.name)) only_g.insert(t.name);
  for (const std::string& n : only_m) EXPECT_EQ(n.rfind("encoder.block0.attn.", 0), 0u) << n;
  for (const std::string& n : only_g) EXPECT_EQ(n.rfind("encoder.block0.gat.", 0), 0u) << n;
  EXPECT_EQ(only_m.size(), 8u);
  EXPECT_EQ(only_g.size(), 3u);
  // copy the shared tensors, then make the Mix layers equal
  auto mp = m->params(), gp = g->params();
  for (const ParamTensor& t : g->tensors())
    if (const ParamTensor* u = find_tensor(*m, t.name)) std::memcpy(gp.data() + t.offset, mp.data() + u->offset, t.size * 4);
  const int C = gc.n_embd;
  auto set = [&](Policy& p, const std::string& name, auto fn) {
    const ParamTensor* t = find_tensor(p, name);
    ASSERT_NE(t, nullptr) << name;
    for (size_t i = 0; i < t->size; ++i) p.params()[t->offset + i] = fn(i);
  };
  const ParamTensor* mv = find_tensor(*m, "encoder.block0.attn.v.W");
  set(*g, "encoder.block0.gat.W", [&](size_t i) { return mp[mv->offset + i]; });
  set(*g, "encoder.block0.gat.a_l", [](size_t) { return 0.0f; });
  set(*g, "encoder.block0.gat.a_r", [](size_t) { return 0.0f; });
  for (const char* n : {"q.W", "q.b", "k.W", "k.b", "v.b", "proj.b"})
    set(*m, std::string("encoder.block0.attn.") + n, [](size_t) { return 0.0f; });
  set(*m, "encoder.block0.attn.proj.W", [&](size_t i) { return i / C == i % C ? 1.0f : 0.0f; });
  // same batch, complete graph
  const Batch b = make_batch(gc, B, 4, true, /*complete=*/true);
  const size_t N = static_cast<size_t>(B) * gc.n_agents;
  std::vector<float> lg(N), eg(N), vg(N), lm(N), em(N), vm(N);
  g->evaluate(b.eval_in(), {lg.data(), eg.data(), vg.data()});
  m->evaluate(b.eval_in(), {lm.data(), em.data(), vm.data()});
  for (size_t i = 0; i < N; ++i) {
    ASSERT_NEAR(lg[i], lm[i], 1e-5);
    ASSERT_NEAR(eg[i], em[i], 1e-5);
    ASSERT_NEAR(vg[i], vm[i], 1e-5);
  }
  std::vector<float> dl(N, 0.3f), de(N, -0.2f), dv(N, 0.7f);
  std::fill(g->grads().begin(), g->grads().end(), 0.0f);
  std::fill(m->grads().begin(), m->grads().end(), 0.0f);
  g->backward(dl.data(), de.data(), dv.data());
  m->backward(dl.data(), de.data(), dv.data());
  for (const ParamTensor& t : g->tensors()) {
    const ParamTensor* u = find_tensor(*m, t.name);
    if (!u) continue;
    for (size_t i = 0; i < t.size; ++i)
      ASSERT_NEAR(g->grads()[t.offset + i], m->grads()[u->offset + i], 1e-5) << t.name << "[" << i << "]";
  }
  // and a sparse graph does change MAT-GAT's output (the graph is used)
  const Batch sparse = make_batch(gc, B, 4, true, /*complete=*/false);
  std::vector<float> ls(N), es(N), vs(N);
  randomize_params(*g, 12);
  g->evaluate(b.eval_in(), {lg.data(), eg.data(), vg.data()});
  g->evaluate(sparse.eval_in(), {ls.data(), es.data(), vs.data()});
  EXPECT_NE(vg, vs);
}

// ---- determinism and allocation ------------------------------------------------------------------

struct Outputs {
  std::vector<int32_t> act;
  std::vector<float> act_c, act_logp, act_value, logp, ent, value, grads;
};

Outputs run_everything(const ModelConfig& cfg, int threads, int32_t B, double obs_density = 1.0,
                       const Batch* given = nullptr, uint64_t obs_tag = 0, int evaluates = 1) {
  ThreadPool pool(threads);
  auto p = make_policy(cfg, B, &pool);
  randomize_params(*p, 31, 0.5f);
  Batch b = given ? *given : make_batch(cfg, B, 77, true, false, obs_density);
  const size_t N = static_cast<size_t>(B) * cfg.n_agents, per = cfg.discrete ? 1 : cfg.action_dim;
  Outputs o;
  o.act.resize(N);
  o.act_c.resize(N * per);
  o.act_logp.resize(N * per);
  o.act_value.resize(N);
  p->act(B, b.obs.data(), b.avail.empty() ? nullptr : b.avail.data(), b.graph, ActRng{3, 100, 9}, false,
         {o.act.data(), o.act_c.data(), o.act_logp.data(), o.act_value.data()});
  o.logp.resize(N * per);
  o.ent.resize(N * per);
  o.value.resize(N);
  EvalIn in = b.eval_in();
  in.obs_tag = obs_tag;
  for (int e = 0; e < evaluates; ++e) p->evaluate(in, {o.logp.data(), o.ent.data(), o.value.data()});
  std::vector<float> dl(N * per, 0.25f), de(N * per, 0.1f), dv(N, -0.5f);
  std::fill(p->grads().begin(), p->grads().end(), 0.0f);
  p->backward(dl.data(), de.data(), dv.data());
  o.grads.assign(p->grads().begin(), p->grads().end());
  return o;
}

void expect_same(const Outputs& a, const Outputs& b, const std::string& what) {
  EXPECT_EQ(a.act, b.act) << what;
  EXPECT_EQ(a.act_c, b.act_c) << what;
  EXPECT_EQ(a.act_logp, b.act_logp) << what;
  EXPECT_EQ(a.act_value, b.act_value) << what;
  EXPECT_EQ(a.logp, b.logp) << what;
  EXPECT_EQ(a.ent, b.ent) << what;
  EXPECT_EQ(a.value, b.value) << what;
  EXPECT_EQ(a.grads, b.grads) << what;
}

void expect_near(const std::vector<float>& a, const std::vector<float>& b, double rel, const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  double scale = 0;
  for (float v : b) scale = std::max(scale, double(std::fabs(v)));
  for (size_t i = 0; i < a.size(); ++i)
    ASSERT_NEAR(a[i], b[i], rel * std::max(double(std::fabs(b[i])), 0.1 * scale) + 1e-7) << what << "[" << i << "]";
}

// H = 4 heads of D = 16 run the attention in the head-interleaved column order (permuted copies of
// the q/k/v and output projections, attention_forward_il and its twins); MATGAT_ATTENTION=natural
// keeps the natural kernels. Same function: evaluate's outputs and every gradient agree to float
// rounding (the output projection sums its inputs in another order), act() is the natural form's
// bit for bit, for MAT (encoder and decoder attention) and MAT-GAT (decoder), two blocks; the
// interleaved form is bit-identical at one and two threads. A wrong permutation of the output
// projection, or a bias gradient left unfolded, fails it.
Outputs run_with_attention(const char* mode, const ModelConfig& cfg, int threads, int32_t B) {
  setenv("MATGAT_ATTENTION", mode, 1);
  Outputs o = run_everything(cfg, threads, B);
  unsetenv("MATGAT_ATTENTION");
  return o;
}

TEST(InterleavedAttention, SameResultsAsTheNaturalKernels) {
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false}) {
      ModelConfig cfg = tiny_config(kind, discrete, 5, 12, 6);
      cfg.n_embd = 64, cfg.n_head = 4, cfg.n_block = 2;
      const std::string what = std::string(kind) + (discrete ? " discrete" : " continuous");
      for (const char* mode : {"interleaved", "natural"}) {
        setenv("MATGAT_ATTENTION", mode, 1);
        EXPECT_STREQ(make_policy(cfg, 2, nullptr)->attention_order(), mode) << what;
        unsetenv("MATGAT_ATTENTION");
      }
      const Outputs il = run_with_attention("interleaved", cfg, 2, 7), nat = run_with_attention("natural", cfg, 2, 7);
      // act() keeps the natural order in both
      EXPECT_EQ(il.act, nat.act) << what;
      EXPECT_EQ(il.act_c, nat.act_c) << what;
      EXPECT_EQ(il.act_logp, nat.act_logp) << what;
      EXPECT_EQ(il.act_value, nat.act_value) << what;
      // the update's pass: two blocks of another sum order (measured up to 3e-5 of a value at AVX2)
      expect_near(il.logp, nat.logp, 1e-4, what + " logp");
      expect_near(il.ent, nat.ent, 1e-4, what + " entropy");
      expect_near(il.value, nat.value, 1e-4, what + " value");
      expect_near(il.grads, nat.grads, 1e-4, what + " grads");
      expect_same(il, run_with_attention("interleaved", cfg, 1, 7), what + " 1 vs 2 threads");
    }
  ModelConfig h2 = tiny_config("mat", true);  // other head shapes keep the natural order
  EXPECT_STREQ(make_policy(h2, 2, nullptr)->attention_order(), "natural");
  setenv("MATGAT_ATTENTION", "sideways", 1);
  EXPECT_THROW(make_policy(h2, 2, nullptr), Error);
  unsetenv("MATGAT_ATTENTION");
}

// SMAC-like sparse obs take the folded sparse embedding; the same obs with every zero replaced by
// 1e-30 (a change far below float rounding of the result) are dense and take LN then linear.
// Outputs and every gradient agree, so the folding (forward and backward) is the same function.
// O = 1288 (27m_vs_30m's width) takes the sparse products' K blocks of rows wider than 768. Its
// forward outputs get 5e-5: the two forms' rounding grows with the row's length (measured as a
// fraction of 1e-5: O = 40 up to 0.55, O = 700, below the blocks, up to 1.7, O = 1288 up to 1.0,
// O = 1500 up to 2.7, all in the value head; the gradients within 0.06 of 1e-4 at every width).
TEST(SparseObs, SameResultsAsTheDensePath) {
  for (int32_t O : {40, 1288})
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false}) {
      ModelConfig cfg = tiny_config(kind, discrete, 6, O, 5);
      cfg.n_embd = 16;
      const int32_t B = 13;
      const Batch sparse = make_batch(cfg, B, 77, true, false, 0.15);
      ASSERT_LT(model::obs_embed_inputs(sparse.obs.data(), int64_t(B) * 6, O), double(O)) << "not sparse";
      Batch dense = sparse;
      for (float& x : dense.obs) x = x == 0.0f ? 1e-30f : x;
      ASSERT_EQ(model::obs_embed_inputs(dense.obs.data(), int64_t(B) * 6, O), double(O));
      const Outputs a = run_everything(cfg, 2, B, 1.0, &sparse), b = run_everything(cfg, 2, B, 1.0, &dense);
      const std::string what = std::string(kind) + (discrete ? " discrete" : " continuous") + " O=" + std::to_string(O);
      const double rel = O > 64 ? 5e-5 : 1e-5;
      EXPECT_EQ(a.act, b.act) << what;
      expect_near(a.act_logp, b.act_logp, rel, what + " act logp");
      expect_near(a.logp, b.logp, rel, what + " logp");
      expect_near(a.value, b.value, rel, what + " value");
      expect_near(a.grads, b.grads, 1e-4, what + " grads");
    }
}

// A minibatch evaluated again under the same EvalIn::obs_tag reuses the obs nonzeros kept by the
// first evaluate(): the results are bit-identical to a fresh compression.
TEST(SparseObs, ReusedNonzerosGiveBitIdenticalResults) {
  for (const char* kind : {"mat", "mat-gat"}) {
    ModelConfig cfg = tiny_config(kind, true, 6, 40, 5);
    cfg.n_embd = 16;
    const Outputs fresh = run_everything(cfg, 2, 13, 0.15);
    const Outputs reused = run_everything(cfg, 2, 13, 0.15, nullptr, /*obs_tag=*/42, /*evaluates=*/3);
    expect_same(fresh, reused, kind);
  }
}

TEST(Determinism, BitIdenticalAtOneAndTwoThreads) {
  for (double density : {1.0, 0.15})
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false}) {
      ModelConfig cfg = tiny_config(kind, discrete, 6, density < 1 ? 40 : 9, 5);
      cfg.n_embd = 16;
      const Outputs a = run_everything(cfg, 1, 13, density), b = run_everything(cfg, 2, 13, density);
      expect_same(a, b, std::string(kind) + (discrete ? " discrete" : " continuous") + " obs density " +
                            std::to_string(density));
    }
}

// A loss whose gradients depend on the outputs, so a fused pass that handed the chunk loss the
// wrong rows (or rows not yet written) would change the gradients.
void chunk_loss_grads(const Outputs& o, int32_t A, size_t per, int32_t s0, int32_t s1, std::vector<float>& dl,
                      std::vector<float>& de, std::vector<float>& dv) {
  for (size_t j = size_t(s0) * A; j < size_t(s1) * A; ++j) {
    for (size_t d = 0; d < per; ++d) {
      const size_t i = j * per + d;
      dl[i] = 0.3f * o.logp[i] - 0.01f * float(i % 7);
      de[i] = 0.05f * o.ent[i];
    }
    dv[j] = o.value[j] - 0.2f;
  }
}

// evaluate_backward (chunk by chunk: forward, loss, backward) against evaluate, the loss over the
// whole batch, backward: the same outputs, loss gradients and parameter gradients, bit for bit, in
// two PPO epochs over the same obs (the second reuses the obs nonzeros), at 1 and 2 threads, with
// several chunks per shard.
TEST(Fused, EvaluateBackwardEqualsEvaluateThenBackward) {
  for (double density : {1.0, 0.15})
    for (const char* kind : {"mat", "mat-gat"})
      for (bool discrete : {true, false}) {
        ModelConfig cfg = tiny_config(kind, discrete, 6, 40, 5);
        cfg.n_embd = 16;
        const int32_t B = 200, A = cfg.n_agents;  // 1,200 rows: 3 chunks in each of the 2 shards
        const Batch b = make_batch(cfg, B, 77, true, false, density);
        const size_t N = size_t(B) * A, per = discrete ? 1 : size_t(cfg.action_dim);
        EvalIn in = b.eval_in();
        in.obs_tag = 5;
        const std::string what = std::string(kind) + (discrete ? " discrete" : " continuous") + " obs density " +
                                 std::to_string(density);
        // two passes, two epochs (an Adam-like change of the parameters between them)
        std::vector<Outputs> two(2);
        {
          ThreadPool pool(2);
          auto p = make_policy(cfg, B, &pool);
          randomize_params(*p, 31, 0.5f);
          for (Outputs& o : two) {
            o.logp.resize(N * per), o.ent.resize(N * per), o.value.resize(N);
            std::vector<float> dl(N * per), de(N * per), dv(N);
            p->evaluate(in, {o.logp.data(), o.ent.data(), o.value.data()});
            chunk_loss_grads(o, A, per, 0, B, dl, de, dv);
            std::fill(p->grads().begin(), p->grads().end(), 0.0f);
            p->backward(dl.data(), de.data(), dv.data());
            o.grads.assign(p->grads().begin(), p->grads().end());
            o.act_c = dl;  // the loss gradients, compared too
            for (size_t i = 0; i < p->params().size(); ++i) p->params()[i] -= 1e-2f * p->grads()[i];
          }
        }
        for (int threads : {1, 2}) {
          ThreadPool pool(threads);
          auto p = make_policy(cfg, B, &pool);
          randomize_params(*p, 31, 0.5f);
          for (int epoch = 0; epoch < 2; ++epoch) {
            Outputs o;
            o.logp.resize(N * per), o.ent.resize(N * per), o.value.resize(N);
            std::vector<float> dl(N * per, NAN), de(N * per, NAN), dv(N, NAN);
            std::atomic<int> calls{0};
            std::atomic<int32_t> rows{0};
            auto loss = [&](int32_t s0, int32_t s1) {
              chunk_loss_grads(o, A, per, s0, s1, dl, de, dv);
              rows += s1 - s0;
              ++calls;
            };
            std::fill(p->grads().begin(), p->grads().end(), 0.0f);
            p->evaluate_backward(in, {o.logp.data(), o.ent.data(), o.value.data()}, {dl.data(), de.data(), dv.data()},
                                 loss);
            o.grads.assign(p->grads().begin(), p->grads().end());
            o.act_c = dl;
            const std::string at = what + " threads " + std::to_string(threads) + " epoch " + std::to_string(epoch);
            EXPECT_EQ(rows.load(), B) << at;
            EXPECT_GE(calls.load(), 6) << at;
            EXPECT_EQ(o.logp, two[epoch].logp) << at;
            EXPECT_EQ(o.ent, two[epoch].ent) << at;
            EXPECT_EQ(o.value, two[epoch].value) << at;
            EXPECT_EQ(o.act_c, two[epoch].act_c) << at;
            EXPECT_EQ(o.grads, two[epoch].grads) << at;
            for (size_t i = 0; i < p->params().size(); ++i) p->params()[i] -= 1e-2f * p->grads()[i];
          }
        }
      }
}

// Two PPO epochs over one batch given as `in`: the outputs, the loss gradients (in act_c) and the
// parameter gradients of each, through evaluate then backward, or evaluate_backward (fused).
std::vector<Outputs> two_epochs(const ModelConfig& cfg, const EvalIn& in, int threads, bool fused) {
  const int32_t B = in.batch, A = cfg.n_agents;
  const size_t N = size_t(B) * A, per = cfg.discrete ? 1 : size_t(cfg.action_dim);
  ThreadPool pool(threads);
  auto p = make_policy(cfg, B, &pool);
  randomize_params(*p, 31, 0.5f);
  std::vector<Outputs> two(2);
  for (Outputs& o : two) {
    o.logp.resize(N * per), o.ent.resize(N * per), o.value.resize(N);
    std::vector<float> dl(N * per, NAN), de(N * per, NAN), dv(N, NAN);
    std::fill(p->grads().begin(), p->grads().end(), 0.0f);
    if (fused) {
      auto loss = [&](int32_t s0, int32_t s1) { chunk_loss_grads(o, A, per, s0, s1, dl, de, dv); };
      p->evaluate_backward(in, {o.logp.data(), o.ent.data(), o.value.data()}, {dl.data(), de.data(), dv.data()}, loss);
    } else {
      p->evaluate(in, {o.logp.data(), o.ent.data(), o.value.data()});
      chunk_loss_grads(o, A, per, 0, B, dl, de, dv);
      p->backward(dl.data(), de.data(), dv.data());
    }
    o.grads.assign(p->grads().begin(), p->grads().end());
    o.act_c = dl;
    for (size_t i = 0; i < p->params().size(); ++i) p->params()[i] -= 1e-2f * p->grads()[i];
  }
  return two;
}

// The batch's nonzeros (EvalIn::obs_rows) in place of its dense obs: the same outputs, loss
// gradients and parameter gradients, bit for bit, through evaluate + backward and through
// evaluate_backward (its shifted views), over two epochs (the dense form reuses its cached
// nonzeros in the second), at 1 and 2 threads. Batches: sparse chunks with one made dense by a
// full row (the widest-row rule) and an all-zero sample; all chunks dense (expanded from the
// nonzeros); a band of dense samples amid sparse ones (both kinds in a shard).
TEST(ObsRows, NonzerosInputEqualsDenseObsBitwise) {
  for (int mix : {0, 1, 2})
    for (const char* kind : {"mat", "mat-gat"})
      for (bool discrete : {true, false}) {
        ModelConfig cfg = tiny_config(kind, discrete, 6, 40, 5);
        cfg.n_embd = 16;
        const int32_t B = 200, A = 6, O = 40;  // 1,200 rows: 3 chunks in each of the 2 shards
        Batch b = make_batch(cfg, B, 77, true, false, mix == 1 ? 0.6 : 0.15);
        if (mix == 0) {
          std::fill(b.obs.begin() + 3 * A * O, b.obs.begin() + 4 * A * O, 0.0f);       // sample 3: empty rows
          std::fill(b.obs.begin() + 190 * A * O, b.obs.begin() + 190 * A * O + O, 0.5f);  // a full row
        }
        if (mix == 2)
          for (size_t i = size_t(50) * A * O; i < size_t(120) * A * O; i += 2) b.obs[i] = b.obs[i] == 0.0f ? 0.5f : b.obs[i];
        const ObsRows r = obs_rows_of(b, O);
        EvalIn dense = b.eval_in(), rows = rows_eval_in(b, r, O);
        dense.obs_tag = rows.obs_tag = 5;
        for (bool fused : {false, true})
          for (int threads : {1, 2}) {
            const std::vector<Outputs> d = two_epochs(cfg, dense, threads, fused), s = two_epochs(cfg, rows, threads, fused);
            for (int e = 0; e < 2; ++e)
              expect_same(d[e], s[e], std::string(kind) + (discrete ? " discrete" : " continuous") + " mix " +
                                          std::to_string(mix) + (fused ? " fused" : " evaluate+backward") + " threads " +
                                          std::to_string(threads) + " epoch " + std::to_string(e));
          }
      }
}

TEST(ObsRows, ExactlyOneObsForm) {
  ModelConfig cfg = tiny_config("mat-gat", true, 3, 8, 4);
  auto p = make_policy(cfg, 4, nullptr);
  const Batch b = make_batch(cfg, 4, 3, true, false, 0.2);
  const ObsRows r = obs_rows_of(b, 8);
  const size_t N = 12;
  std::vector<float> logp(N), ent(N), value(N);
  EvalIn both = rows_eval_in(b, r, 8);
  both.obs = b.obs.data();
  EXPECT_THROW(p->evaluate(both, {logp.data(), ent.data(), value.data()}), Error);
  EvalIn neither = b.eval_in();
  neither.obs = nullptr;
  EXPECT_THROW(p->evaluate(neither, {logp.data(), ent.data(), value.data()}), Error);
  EvalIn short_rows = rows_eval_in(b, r, 8);
  short_rows.obs_rows.n -= 1;
  EXPECT_THROW(p->evaluate(short_rows, {logp.data(), ent.data(), value.data()}), Error);
  EXPECT_NO_THROW(p->evaluate(rows_eval_in(b, r, 8), {logp.data(), ent.data(), value.data()}));
}

TEST(Allocation, NoneInsideActEvaluateBackwardAfterWarmUp) {
  for (double density : {1.0, 0.15})  // dense obs and sparse obs (the sparse embedding's stores)
  for (const char* kind : {"mat", "mat-gat"})
    for (bool discrete : {true, false}) {
      ModelConfig cfg = tiny_config(kind, discrete, 5, 11, 6);
      cfg.n_embd = 16;
      ThreadPool pool(2);
      const int32_t B = 8;
      auto p = make_policy(cfg, B, &pool);
      Batch b = make_batch(cfg, B, 2, true, false, density);
      const size_t N = static_cast<size_t>(B) * cfg.n_agents, per = cfg.discrete ? 1 : cfg.action_dim;
      std::vector<int32_t> act(N);
      std::vector<float> act_c(N * per), logp(N * per), ent(N * per), value(N);
      std::vector<float> dl(N * per, 0.25f), de(N * per, 0.1f), dv(N, -0.5f);
      const ActOut out{act.data(), act_c.data(), logp.data(), value.data()};
      const EvalIn in = b.eval_in();
      const ObsRows r = obs_rows_of(b, cfg.obs_dim);
      const EvalIn in_rows = rows_eval_in(b, r, cfg.obs_dim);  // the nonzeros input too
      const EvalOut eo{logp.data(), ent.data(), value.data()};
      const LossGrads d{dl.data(), de.data(), dv.data()};
      auto no_loss = [](int32_t, int32_t) {};
      for (int warm = 0; warm < 2; ++warm) {
        p->act(B, b.obs.data(), in.avail, b.graph, ActRng{}, false, out);
        p->evaluate(in, eo);
        p->backward(dl.data(), de.data(), dv.data());
        p->evaluate_backward(in, eo, d, no_loss);
        p->evaluate_backward(in_rows, eo, d, no_loss);
      }
      AllocationScope scope;
      for (int it = 0; it < 3; ++it) {
        const int32_t Bs = B - it;  // smaller batches too: the graph's prefix over their nodes
        const CsrView gs{Bs * cfg.n_agents, b.row_ptr[Bs * cfg.n_agents], b.row_ptr.data(), b.col_idx.data()};
        p->act(Bs, b.obs.data(), in.avail, gs, ActRng{}, false, out);
        p->evaluate(in, eo);
        p->backward(dl.data(), de.data(), dv.data());
        p->evaluate_backward(in, eo, d, no_loss);
        p->evaluate(in_rows, eo);
        p->backward(dl.data(), de.data(), dv.data());
        p->evaluate_backward(in_rows, eo, d, no_loss);
      }
      EXPECT_EQ(scope.count(), 0) << kind << (discrete ? " discrete" : " continuous");
    }
}

// how many entries of a and b differ (bits, not ==), and the first: a summary that stays short
std::string bit_differences(const std::vector<float>& a, const std::vector<float>& b) {
  if (a.size() != b.size()) return "sizes " + std::to_string(a.size()) + " vs " + std::to_string(b.size());
  size_t n = 0, first = 0;
  for (size_t i = 0; i < a.size(); ++i)
    if (std::memcmp(&a[i], &b[i], sizeof(float)) != 0) first = n++ ? first : i;
  if (n == 0) return "";
  return std::to_string(n) + " of " + std::to_string(a.size()) + " differ, first [" + std::to_string(first) +
         "] " + std::to_string(a[first]) + " vs " + std::to_string(b[first]);
}

// MAT-GAT at the AVX-512 GAT tiles' shapes (C = 64, one head of 64 or four of 16, concatenated):
// evaluate_backward's outputs, loss gradients and parameter gradients bit for bit those of
// evaluate() + the same loss + backward(), at 1 and 2 threads, over two epochs, on sight and
// complete graphs of 6 and 27 agents. The fused pass runs each chunk on rows shifted to its shard's
// first chunk (chunks of 42 samples x 6 = 252 rows or 9 x 27 = 243: shifts that are not multiples
// of the tiles' 32 lanes), so an env's GAT gradients must not depend on where it sits in the batch
TEST(Fused, MatGatTileShapesEqualEvaluateThenBackward) {
  for (const auto& [A, B] : {std::pair{6, 200}, std::pair{27, 40}})
    for (int32_t H : {1, 4})
      for (bool complete : {false, true}) {
        ModelConfig cfg = tiny_config("mat-gat", true, A, 40, 5);
        cfg.n_embd = 64, cfg.n_head = H;
        const Batch b = make_batch(cfg, B, 93, true, complete);
        const EvalIn in = b.eval_in();
        const std::vector<Outputs> two = two_epochs(cfg, in, 2, false);
        for (int threads : {1, 2}) {
          const std::vector<Outputs> fused = two_epochs(cfg, in, threads, true);
          for (int epoch = 0; epoch < 2; ++epoch) {
            const std::string at = "A " + std::to_string(A) + " H " + std::to_string(H) +
                                   (complete ? " complete" : " sight") + " threads " + std::to_string(threads) +
                                   " epoch " + std::to_string(epoch);
            EXPECT_EQ(bit_differences(fused[epoch].logp, two[epoch].logp), "") << at << " logp";
            EXPECT_EQ(bit_differences(fused[epoch].value, two[epoch].value), "") << at << " value";
            EXPECT_EQ(bit_differences(fused[epoch].act_c, two[epoch].act_c), "") << at << " loss gradients";
            EXPECT_EQ(bit_differences(fused[epoch].grads, two[epoch].grads), "") << at << " parameter gradients";
          }
        }
      }
}

}  // namespace
}  // namespace matgat::test
