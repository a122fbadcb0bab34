// Golden check against the independent PyTorch reference (scripts/torch_ref/mat_ref.py): weights,
// a fixed batch, outputs, every parameter gradient and MAT's own (uncached) greedy rollout,
// computed in float64 and committed as tests/testdata/model_golden_v1.bin. No torch needed here.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "core/atomic_file.h"
#include "core/error.h"
#include "model/policy.h"
#include "tests/model/model_test_util.h"

#ifndef MATGAT_TESTDATA_DIR
#error "MATGAT_TESTDATA_DIR must point at tests/testdata"
#endif

namespace matgat::test {
namespace {

struct Record {
  uint32_t dtype = 0;  // 0 f32, 1 i32, 2 u8
  std::vector<uint32_t> dims;
  std::string data;
  size_t count() const {
    size_t n = 1;
    for (uint32_t d : dims) n *= d;
    return n;
  }
  template <typename T>
  std::vector<T> as() const {
    std::vector<T> v(count());
    std::memcpy(v.data(), data.data(), v.size() * sizeof(T));
    return v;
  }
};

std::map<std::string, Record> read_golden(const std::string& path) {
  const std::string bytes = read_file(path);
  size_t pos = 0;
  auto take = [&](size_t n) {
    if (pos + n > bytes.size()) throw Error(cat(path, ": truncated at byte ", pos));
    std::string s = bytes.substr(pos, n);
    pos += n;
    return s;
  };
  auto u32 = [&] {
    uint32_t v;
    std::memcpy(&v, take(4).data(), 4);
    return v;
  };
  if (take(8) != "MATGATGD") throw Error(cat(path, ": not a matgat golden file"));
  if (const uint32_t v = u32(); v != 1) throw Error(cat(path, ": version ", v, ", expected 1"));
  const uint32_t n = u32();
  std::map<std::string, Record> out;
  for (uint32_t r = 0; r < n; ++r) {
    const std::string name = take(u32());
    Record rec;
    rec.dtype = u32();
    rec.dims.resize(u32());
    for (uint32_t& d : rec.dims) d = u32();
    rec.data = take(rec.count() * (rec.dtype == 2 ? 1 : 4));
    out.emplace(name, std::move(rec));
  }
  return out;
}

const std::map<std::string, Record>& golden() {
  static const std::map<std::string, Record> g = read_golden(std::string(MATGAT_TESTDATA_DIR) + "/model_golden_v1.bin");
  return g;
}

const Record& rec(const std::string& name) {
  auto it = golden().find(name);
  if (it == golden().end()) throw Error(cat("golden file has no record '", name, "'"));
  return it->second;
}

void expect_close(const std::vector<float>& got, const std::vector<float>& want, const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  for (size_t i = 0; i < got.size(); ++i)
    ASSERT_NEAR(got[i], want[i], 1e-4 * std::max(1.0f, std::fabs(want[i]))) << what << "[" << i << "]";
}

class Golden : public ::testing::TestWithParam<const char*> {};

TEST_P(Golden, MatchesThePyTorchReference) {
  const std::string tag = GetParam();
  const std::vector<int32_t> c = rec(tag + "/config").as<int32_t>();
  ModelConfig cfg;
  cfg.kind = c[0] ? "mat-gat" : "mat";
  cfg.discrete = c[1] != 0;
  cfg.n_agents = c[2], cfg.obs_dim = c[3], cfg.action_dim = c[4], cfg.n_embd = c[5], cfg.n_head = c[6];
  cfg.n_block = c[7];
  cfg.gat_heads = c[9] ? "mean" : "concat";
  const int32_t B = c[8];
  auto p = make_policy(cfg, B, nullptr);
  // every tensor of ours is in the file, with the same size; load them
  for (const ParamTensor& t : p->tensors()) {
    const std::vector<float> v = rec(tag + "/param/" + t.name).as<float>();
    ASSERT_EQ(v.size(), t.size) << t.name;
    std::memcpy(p->params().data() + t.offset, v.data(), t.size * 4);
  }
  size_t in_file = 0;
  for (const auto& [name, r] : golden()) in_file += name.rfind(tag + "/param/", 0) == 0;
  EXPECT_EQ(in_file, p->tensors().size()) << "the reference has tensors we do not";
  // the batch
  const std::vector<float> obs = rec(tag + "/obs").as<float>();
  const std::vector<int32_t> row_ptr = rec(tag + "/row_ptr").as<int32_t>(), col_idx = rec(tag + "/col_idx").as<int32_t>();
  std::vector<uint8_t> avail;
  std::vector<int32_t> actions;
  std::vector<float> actions_cont;
  if (cfg.discrete) {
    avail = rec(tag + "/avail").as<uint8_t>();
    actions = rec(tag + "/actions").as<int32_t>();
  } else {
    actions_cont = rec(tag + "/actions_cont").as<float>();
  }
  EvalIn in;
  in.batch = B;
  in.obs = obs.data();
  in.avail = avail.empty() ? nullptr : avail.data();
  in.graph = CsrView{B * cfg.n_agents, row_ptr.back(), row_ptr.data(), col_idx.data()};
  in.actions = actions.empty() ? nullptr : actions.data();
  in.actions_cont = actions_cont.empty() ? nullptr : actions_cont.data();
  const size_t N = static_cast<size_t>(B) * cfg.n_agents, per = cfg.discrete ? 1 : cfg.action_dim;
  // teacher-forced outputs
  std::vector<float> logp(N * per), ent(N * per), value(N);
  p->evaluate(in, {logp.data(), ent.data(), value.data()});
  expect_close(logp, rec(tag + "/out/logp").as<float>(), "logp");
  expect_close(ent, rec(tag + "/out/entropy").as<float>(), "entropy");
  expect_close(value, rec(tag + "/out/value").as<float>(), "value");
  // every parameter gradient
  const std::vector<float> dl = rec(tag + "/dlogp").as<float>(), de = rec(tag + "/dentropy").as<float>(),
                           dv = rec(tag + "/dvalue").as<float>();
  std::fill(p->grads().begin(), p->grads().end(), 0.0f);
  p->backward(dl.data(), de.data(), dv.data());
  for (const ParamTensor& t : p->tensors()) {
    const std::vector<float> want = rec(tag + "/grad/" + t.name).as<float>();
    const std::vector<float> got(p->grads().begin() + t.offset, p->grads().begin() + t.offset + t.size);
    expect_close(got, want, "grad " + t.name);
  }
  // MAT's uncached greedy rollout vs our cached act()
  std::vector<int32_t> act(N);
  std::vector<float> act_c(N * per), alogp(N * per), avalue(N);
  p->act(B, obs.data(), in.avail, in.graph, ActRng{}, /*deterministic=*/true,
         {act.data(), act_c.data(), alogp.data(), avalue.data()});
  if (cfg.discrete) EXPECT_EQ(act, rec(tag + "/greedy/actions").as<int32_t>());
  else expect_close(act_c, rec(tag + "/greedy/actions").as<float>(), "greedy actions");
  expect_close(alogp, rec(tag + "/greedy/logp").as<float>(), "greedy logp");
  expect_close(avalue, rec(tag + "/greedy/value").as<float>(), "greedy value");
}

INSTANTIATE_TEST_SUITE_P(Reference, Golden,
                         ::testing::Values("mat_discrete", "matgat_discrete", "mat_continuous", "matgat_continuous"));

}  // namespace
}  // namespace matgat::test
