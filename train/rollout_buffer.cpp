#include "train/rollout_buffer.h"

#include <atomic>
#include <cstring>

#include "core/error.h"
#include "core/rng.h"
#include "core/thread_pool.h"
#include "kernels/sparse_rows.h"
#include "vecenv/obs_rows.h"

namespace matgat {

RolloutBuffer::RolloutBuffer(const RolloutShape& s) : s_(s) {
  MATGAT_CHECK(s.T > 0 && s.E > 0 && s.A > 0 && s.O > 0 && s.K > 0, "bad rollout shape");
  const size_t S = static_cast<size_t>(s.T) + 1, EA = static_cast<size_t>(s.E) * s.A;
  if (s.obs_rows()) {
    obs_rp_.resize(S * (EA + s.E));
    obs_col_.resize(S * s.E * static_cast<size_t>(s.obs_cap));
    obs_val_.resize(S * s.E * static_cast<size_t>(s.obs_cap));
    obs_dense_.resize(EA * s.O);
  } else {
    obs_.resize(S * EA * s.O);
  }
  if (s.discrete) avail_.resize(S * EA * s.K), actions_.resize(S * EA);
  else actions_cont_.resize(S * EA * s.K);
  active_.resize(S * EA);
  if (s.graph) row_ptr_.resize(S * (EA + 1)), col_idx_.resize(S * EA * s.A);
  logp_.resize(S * EA * s.kd());
  value_.resize(S * EA);
  value_denorm_.resize(S * EA);
  reward_.resize(S * s.E);
  terminated_.resize(S * s.E);
  truncated_.resize(S * s.E);
  info_.resize(S * s.E);
  returns_.resize(static_cast<size_t>(s.T) * EA);
  adv_.resize(static_cast<size_t>(s.T) * EA);
}

namespace {

StepOut state_and_outcome(RolloutBuffer& b, int32_t state_slot, int32_t outcome) {
  const RolloutShape& s = b.shape();
  const size_t EA = static_cast<size_t>(s.E) * s.A;
  StepOut o;
  if (s.obs_rows()) {
    const size_t slot = static_cast<size_t>(state_slot), E = static_cast<size_t>(s.E), cap = static_cast<size_t>(s.obs_cap);
    o.obs_rows = {b.obs_rp_.data() + slot * (EA + E), b.obs_col_.data() + slot * E * cap, b.obs_val_.data() + slot * E * cap};
  } else {
    o.obs = b.obs_.data() + b.slot(state_slot) * s.O;
  }
  o.avail = s.discrete ? b.avail_.data() + b.slot(state_slot) * s.K : nullptr;
  o.active = b.active_.data() + b.slot(state_slot);
  o.reward = b.reward_.data() + b.trans(outcome);
  o.terminated = b.terminated_.data() + b.trans(outcome);
  o.truncated = b.truncated_.data() + b.trans(outcome);
  o.info = b.info_.data() + b.trans(outcome);
  if (s.graph) {
    o.graph.n_rows = static_cast<int32_t>(EA);
    o.graph.capacity = static_cast<int32_t>(EA * s.A);
    o.graph.row_ptr = b.row_ptr_.data() + static_cast<size_t>(state_slot) * (EA + 1);
    o.graph.col_idx = b.col_idx_.data() + static_cast<size_t>(state_slot) * EA * s.A;
  }
  return o;
}

}  // namespace

const float* RolloutBuffer::obs(int32_t t) const {
  MATGAT_CHECK(!s_.obs_rows(), "RolloutBuffer::obs: the slots hold the nonzeros form (dense_obs expands it)");
  return obs_.data() + slot(t) * s_.O;
}

const float* RolloutBuffer::dense_obs(int32_t t) {
  if (!s_.obs_rows()) return obs(t);
  const size_t E = static_cast<size_t>(s_.E), A = static_cast<size_t>(s_.A), cap = static_cast<size_t>(s_.obs_cap);
  const size_t slot = static_cast<size_t>(t);
  for (size_t e = 0; e < E; ++e)
    expand_rows(obs_dense_.data() + e * A * s_.O, SparseRows{obs_rp_.data() + (slot * E + e) * (A + 1),
                                                             obs_col_.data() + (slot * E + e) * cap,
                                                             obs_val_.data() + (slot * E + e) * cap, s_.A, s_.O});
  return obs_dense_.data();
}

StepOut RolloutBuffer::step_out(int32_t t) {
  MATGAT_DCHECK(t >= 0 && t < s_.T);
  return state_and_outcome(*this, t + 1, t);
}

StepOut RolloutBuffer::reset_out() { return state_and_outcome(*this, 0, s_.T); }

ActOut RolloutBuffer::act_out(int32_t t) {
  MATGAT_DCHECK(t >= 0 && t <= s_.T);
  ActOut o;
  if (s_.discrete) o.actions = actions_.data() + slot(t);
  else o.actions_cont = actions_cont_.data() + slot(t) * s_.K;
  o.logp = logp_.data() + slot(t) * s_.kd();
  o.value = value_.data() + slot(t);
  return o;
}

ActionsIn RolloutBuffer::actions_in(int32_t t) const {
  ActionsIn a;
  if (s_.discrete) a.discrete = actions_.data() + slot(t);
  else a.continuous = actions_cont_.data() + slot(t) * s_.K;
  return a;
}

CsrView RolloutBuffer::graph(int32_t t) const {
  if (!s_.graph) return {};
  const size_t EA = static_cast<size_t>(s_.E) * s_.A;
  const int32_t* rp = row_ptr_.data() + static_cast<size_t>(t) * (EA + 1);
  return {static_cast<int32_t>(EA), rp[EA], rp, col_idx_.data() + static_cast<size_t>(t) * EA * s_.A};
}

void RolloutBuffer::carry_slot(int32_t t) {
  MATGAT_CHECK(t >= 1 && t <= s_.T, "carry_slot(", t, ") of a buffer with ", s_.T, " steps");
  const size_t EA = static_cast<size_t>(s_.E) * s_.A, T = static_cast<size_t>(t);
  if (s_.obs_rows()) {
    const size_t E = static_cast<size_t>(s_.E), EC = E * static_cast<size_t>(s_.obs_cap);
    std::memcpy(obs_rp_.data(), obs_rp_.data() + T * (EA + E), (EA + E) * sizeof(int32_t));
    std::memcpy(obs_col_.data(), obs_col_.data() + T * EC, EC * sizeof(int32_t));
    std::memcpy(obs_val_.data(), obs_val_.data() + T * EC, EC * sizeof(float));
  } else {
    std::memcpy(obs_.data(), obs_.data() + T * EA * s_.O, EA * s_.O * sizeof(float));
  }
  if (s_.discrete) std::memcpy(avail_.data(), avail_.data() + T * EA * s_.K, EA * s_.K);
  std::memcpy(active_.data(), active_.data() + T * EA, EA);
  if (s_.graph) {
    std::memcpy(row_ptr_.data(), row_ptr_.data() + T * (EA + 1), (EA + 1) * sizeof(int32_t));
    std::memcpy(col_idx_.data(), col_idx_.data() + T * EA * s_.A, EA * s_.A * sizeof(int32_t));
  }
}

Minibatch::Minibatch(const RolloutShape& s, int32_t max_batch) : s_(s), max_(max_batch) {
  const size_t BA = static_cast<size_t>(max_batch) * s.A, kd = static_cast<size_t>(s.kd());
  if (s.obs_rows()) {
    // the nonzeros' pages are touched only as far as a gather fills them
    obs_rp.resize(BA + 1);
    obs_col.resize(static_cast<size_t>(max_batch) * static_cast<size_t>(s.obs_cap));
    obs_val.resize(static_cast<size_t>(max_batch) * static_cast<size_t>(s.obs_cap));
  } else {
    obs.resize(BA * s.O);
  }
  if (s.discrete) avail.resize(BA * s.K), actions.resize(BA);
  else actions_cont.resize(BA * s.K);
  if (s.graph) row_ptr.resize(BA + 1), col_idx.resize(BA * s.A);
  for (Buffer<float>* b : {&old_logp, &logp, &entropy, &dlogp, &dentropy}) b->resize(BA * kd);
  for (Buffer<float>* b : {&old_value, &returns, &adv, &value, &dvalue}) b->resize(BA);
  active.resize(BA);
}

void Minibatch::gather(const RolloutBuffer& buf, const int32_t* idx, int32_t B, ThreadPool* pool) {
  MATGAT_CHECK(B > 0 && B <= max_, "minibatch of ", B, " samples, sized for ", max_);
  B_ = B;
  static std::atomic<uint64_t> next_tag{1};
  tag_ = next_tag.fetch_add(1);
  const size_t A = static_cast<size_t>(s_.A), E = static_cast<size_t>(s_.E);
  // each sample's first graph entry: a prefix sum over the samples' edge counts
  if (s_.graph) {
    row_ptr[0] = 0;
    for (int32_t b = 0; b < B; ++b) {
      const size_t t = static_cast<size_t>(idx[b]) / E, e = static_cast<size_t>(idx[b]) % E;
      const CsrView g = buf.graph(static_cast<int32_t>(t));
      row_ptr[static_cast<size_t>(b + 1) * A] = row_ptr[static_cast<size_t>(b) * A] + g.row_ptr[(e + 1) * A] - g.row_ptr[e * A];
    }
  }
  if (s_.obs_rows()) obs_row_offsets(buf, idx, B);
  // then the samples' copies, which write disjoint rows, split over the workers
  auto copy = [&](int, int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) copy_sample(buf, idx[b], static_cast<int32_t>(b));
  };
  if (pool) pool->parallel_for(B, copy);
  else copy(0, 0, B);
}

void Minibatch::copy_sample(const RolloutBuffer& buf, int32_t sample, int32_t b) {
  const size_t A = static_cast<size_t>(s_.A), K = static_cast<size_t>(s_.K);
  const size_t kd = static_cast<size_t>(s_.kd()), E = static_cast<size_t>(s_.E);
  const size_t t = static_cast<size_t>(sample) / E, e = static_cast<size_t>(sample) % E;
  const size_t src = t * E * A + e * A, dst = static_cast<size_t>(b) * A;  // agent-entry offsets
  copy_obs(buf, t, e, dst);
  if (s_.discrete) {
    std::memcpy(avail.data() + dst * K, buf.avail_.data() + src * K, A * K);
    std::memcpy(actions.data() + dst, buf.actions_.data() + src, A * sizeof(int32_t));
  } else {
    std::memcpy(actions_cont.data() + dst * K, buf.actions_cont_.data() + src * K, A * K * sizeof(float));
  }
  std::memcpy(old_logp.data() + dst * kd, buf.logp_.data() + src * kd, A * kd * sizeof(float));
  std::memcpy(old_value.data() + dst, buf.value_.data() + src, A * sizeof(float));
  std::memcpy(returns.data() + dst, buf.returns_.data() + src, A * sizeof(float));
  std::memcpy(adv.data() + dst, buf.adv_.data() + src, A * sizeof(float));
  std::memcpy(active.data() + dst, buf.active_.data() + src, A);
  if (!s_.graph) return;
  // this sample's rows of slot t, with node ids moved from e*A+i to b*A+i; row_ptr[dst] and
  // row_ptr[dst + A] came from the prefix sum (the next sample reads the latter: not rewritten)
  const CsrView g = buf.graph(static_cast<int32_t>(t));
  const int32_t shift = static_cast<int32_t>(dst) - static_cast<int32_t>(e * A);
  int32_t out = row_ptr[dst];
  for (size_t i = 0; i < A; ++i) {
    const int32_t r0 = g.row_ptr[e * A + i], r1 = g.row_ptr[e * A + i + 1];
    for (int32_t k = r0; k < r1; ++k) col_idx[static_cast<size_t>(out++)] = g.col_idx[k] + shift;
    if (i + 1 < A) row_ptr[dst + i + 1] = out;
  }
  MATGAT_DCHECK(out == row_ptr[dst + A]);
}

// Each sample's first nonzero: a prefix sum over the samples' nonzero counts (int32 offsets,
// checked: B*A rows of O entries could pass 2^31).
void Minibatch::obs_row_offsets(const RolloutBuffer& buf, const int32_t* idx, int32_t B) {
  const size_t A = static_cast<size_t>(s_.A);
  int64_t at = 0;
  obs_rp[0] = 0;
  for (int32_t b = 0; b < B; ++b) {
    at += buf.obs_rp_[static_cast<size_t>(idx[b]) * (A + 1) + A];  // block idx[b] = t*E + e
    MATGAT_CHECK(at <= INT32_MAX, "minibatch obs nonzeros past int32 offsets");
    obs_rp[static_cast<size_t>(b + 1) * A] = static_cast<int32_t>(at);
  }
}

void Minibatch::copy_obs(const RolloutBuffer& buf, size_t t, size_t e, size_t dst) {
  const size_t A = static_cast<size_t>(s_.A), O = static_cast<size_t>(s_.O), E = static_cast<size_t>(s_.E);
  if (!s_.obs_rows()) {
    std::memcpy(obs.data() + dst * O, buf.obs_.data() + (t * E + e) * A * O, A * O * sizeof(float));
    return;
  }
  // the block's rows at the sample's first nonzero: row offsets moved, entries copied as they are
  // (obs_rp[dst] and obs_rp[dst + A] came from obs_row_offsets)
  const size_t block = t * E + e, cap = static_cast<size_t>(s_.obs_cap);
  const int32_t* rp = buf.obs_rp_.data() + block * (A + 1);  // (A + 1)
  const int32_t at = obs_rp[dst];
  for (size_t i = 1; i < A; ++i) obs_rp[dst + i] = at + rp[i];
  const size_t nnz = static_cast<size_t>(rp[A]);
  std::memcpy(obs_col.data() + at, buf.obs_col_.data() + block * cap, nnz * sizeof(int32_t));
  std::memcpy(obs_val.data() + at, buf.obs_val_.data() + block * cap, nnz * sizeof(float));
}

EvalIn Minibatch::eval_in() const {
  EvalIn in;
  in.batch = B_;
  if (s_.obs_rows()) in.obs_rows = {obs_rp.data(), obs_col.data(), obs_val.data(), B_ * s_.A, s_.O};
  else in.obs = obs.data();
  in.avail = s_.discrete ? avail.data() : nullptr;
  if (s_.graph) {
    const int32_t n = B_ * s_.A;
    in.graph = {n, row_ptr[static_cast<size_t>(n)], row_ptr.data(), col_idx.data()};
  }
  in.actions = s_.discrete ? actions.data() : nullptr;
  in.actions_cont = s_.discrete ? nullptr : actions_cont.data();
  in.obs_tag = tag_;
  return in;
}

void minibatch_permutation(uint64_t seed, uint64_t stream_index, uint64_t block, int32_t* perm, int32_t n) {
  Rng rng(seed, rng_stream(RngDomain::Minibatch, stream_index), block);
  for (int32_t i = 0; i < n; ++i) perm[i] = i;
  for (int32_t i = n - 1; i > 0; --i) {
    const int32_t j = static_cast<int32_t>(rng.below(static_cast<uint32_t>(i) + 1));
    const int32_t tmp = perm[i];
    perm[i] = perm[j];
    perm[j] = tmp;
  }
}

}  // namespace matgat
