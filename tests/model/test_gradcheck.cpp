// Whole-model finite-difference gradient check: every parameter tensor of MAT and MAT-GAT,
// discrete and continuous heads, with and without masked actions, at tiny dims.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "model/flops.h"
#include "model/policy.h"
#include "tests/model/model_test_util.h"

namespace matgat::test {
namespace {

// L = sum(cl * logp) + sum(ce * entropy) + sum(cv * value), in double.
struct LossCoeffs {
  std::vector<float> cl, ce, cv;
};

LossCoeffs make_coeffs(const ModelConfig& c, int32_t B, uint64_t seed) {
  Rng rng(seed, rng_stream(RngDomain::Test, 3));
  const size_t n = static_cast<size_t>(B) * c.n_agents, per = c.discrete ? 1 : static_cast<size_t>(c.action_dim);
  LossCoeffs k;
  k.cl.resize(n * per);
  k.ce.resize(n * per);
  k.cv.resize(n);
  for (float& x : k.cl) x = rng.uniform(-1.0f, 1.0f);
  for (float& x : k.ce) x = rng.uniform(-1.0f, 1.0f);
  for (float& x : k.cv) x = rng.uniform(-1.0f, 1.0f);
  return k;
}

double eval_loss(Policy& p, const Batch& b, bool mask, const LossCoeffs& k) {
  std::vector<float> logp(k.cl.size()), ent(k.ce.size()), val(k.cv.size());
  p.evaluate(b.eval_in(mask), {logp.data(), ent.data(), val.data()});
  double L = 0;
  for (size_t i = 0; i < logp.size(); ++i) L += double(k.cl[i]) * logp[i] + double(k.ce[i]) * ent[i];
  for (size_t i = 0; i < val.size(); ++i) L += double(k.cv[i]) * val[i];
  return L;
}

struct Case {
  const char* kind;
  bool discrete;
  bool masked;
  int32_t n_block;
  const char* heads;
  double obs_density = 1.0;  // < 1: sparse obs rows (the policy's sparse obs embedding)
};

class GradCheck : public ::testing::TestWithParam<Case> {};

TEST_P(GradCheck, EveryTensorMatchesFiniteDifferences) {
  const Case cs = GetParam();
  ModelConfig cfg = tiny_config(cs.kind, cs.discrete);
  cfg.n_block = cs.n_block;
  cfg.gat_heads = cs.heads;
  if (cs.obs_density < 1.0) cfg.obs_dim = 16;
  const int32_t B = 3;
  auto p = make_policy(cfg, B, nullptr);
  randomize_params(*p, 11);
  const Batch b = make_batch(cfg, B, 5, cs.masked, false, cs.obs_density);
  if (cs.obs_density < 1.0) {  // the batch is one chunk of rows: check it takes the sparse path
    const double per_row = model::obs_embed_inputs(b.obs.data(), int64_t(B) * cfg.n_agents, cfg.obs_dim);
    ASSERT_LT(per_row, cfg.obs_dim) << "the sparse-obs case must take the sparse embedding";
  }
  const LossCoeffs k = make_coeffs(cfg, B, 9);
  // analytic
  auto grads = p->grads();
  std::fill(grads.begin(), grads.end(), 0.0f);
  eval_loss(*p, b, cs.masked, k);
  p->backward(k.cl.data(), k.ce.data(), k.cv.data());
  const std::vector<float> an(grads.begin(), grads.end());
  // numeric: 5-point central differences (error O(eps^4)), so eps can be large enough that the
  // float rounding of the forward stays far below the signal
  auto params = p->params();
  const float eps = 1e-2f;
  for (const ParamTensor& t : p->tensors()) {
    double num2 = 0, an2 = 0, diff2 = 0;
    for (size_t i = t.offset; i < t.offset + t.size; ++i) {
      const float keep = params[i];
      double l[4];
      const float steps[4] = {-2 * eps, -eps, eps, 2 * eps};
      for (int s = 0; s < 4; ++s) {
        params[i] = keep + steps[s];
        l[s] = eval_loss(*p, b, cs.masked, k);
      }
      params[i] = keep;
      const double h = (double(keep + eps) - double(keep - eps)) / 2.0;  // the step actually taken
      const double fd = (l[0] - 8.0 * l[1] + 8.0 * l[2] - l[3]) / (12.0 * h);
      num2 += fd * fd;
      an2 += double(an[i]) * an[i];
      diff2 += (fd - an[i]) * (fd - an[i]);
    }
    const double floor = 1e-4 * std::sqrt(double(t.size));  // float rounding of the forward
    if (t.name.ends_with(".k.b")) {
      // q.(k_j + b) shifts every score of a row by q.b: softmax ignores it, so the key bias
      // gradient is exactly zero (in PyTorch too). Check both sides say so.
      EXPECT_LE(std::sqrt(an2), 1e-5) << t.name;
      EXPECT_LE(std::sqrt(num2), 1e-2) << t.name;
      continue;
    }
    EXPECT_GT(std::sqrt(an2), 10 * floor) << t.name << ": gradient is (nearly) zero";
    EXPECT_LE(std::sqrt(diff2), 1e-2 * std::sqrt(an2) + floor)
        << t.name << ": |fd - analytic| = " << std::sqrt(diff2) << ", |analytic| = " << std::sqrt(an2)
        << ", |fd| = " << std::sqrt(num2);
  }
}

INSTANTIATE_TEST_SUITE_P(
    Models, GradCheck,
    ::testing::Values(Case{"mat", true, false, 1, "concat"}, Case{"mat", true, true, 1, "concat"},
                      Case{"mat", false, false, 1, "concat"}, Case{"mat", true, true, 2, "concat"},
                      Case{"mat-gat", true, false, 1, "concat"}, Case{"mat-gat", true, true, 1, "concat"},
                      Case{"mat-gat", false, false, 1, "concat"}, Case{"mat-gat", true, true, 2, "concat"},
                      Case{"mat-gat", true, true, 1, "mean"}, Case{"mat", true, true, 1, "concat", 0.15},
                      Case{"mat-gat", false, false, 1, "concat", 0.15}),
    [](const ::testing::TestParamInfo<Case>& i) {
      std::string n = std::string(i.param.kind == std::string("mat") ? "mat" : "matgat") +
                      (i.param.discrete ? "_discrete" : "_continuous") + (i.param.masked ? "_masked" : "_unmasked") +
                      "_blocks" + std::to_string(i.param.n_block) + "_" + i.param.heads +
                      (i.param.obs_density < 1.0 ? "_sparseobs" : "");
      return n;
    });

}  // namespace
}  // namespace matgat::test
