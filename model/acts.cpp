#include "model/acts.h"

#include <algorithm>

#include "core/buffer.h"
#include "model/params.h"

namespace matgat::model {
namespace {

// Hands out consecutive 64-byte aligned slices of a block (or only counts when base is null).
template <typename T>
class Carver {
 public:
  explicit Carver(T* base) : base_(base) {}
  T* take(size_t n) {
    T* p = base_ ? base_ + used_ : nullptr;
    used_ += round_up(std::max<size_t>(n, 1), kAlign / sizeof(T));
    return p;
  }
  size_t used() const { return used_; }

 private:
  T* base_;
  size_t used_ = 0;
};

}  // namespace

ActsSize carve_acts(const ModelConfig& cfg, int32_t max_batch, float* fbase, int32_t* ibase, uint8_t* ubase,
                    Acts* acts) {
  const size_t B = static_cast<size_t>(max_batch), A = static_cast<size_t>(cfg.n_agents);
  const size_t N = B * A, C = static_cast<size_t>(cfg.n_embd), K = static_cast<size_t>(cfg.action_dim);
  const size_t H = static_cast<size_t>(cfg.n_head);
  const bool gat = cfg.kind == "mat-gat";
  const size_t HF = H * static_cast<size_t>(gat_head_dim(cfg));
  const size_t G = std::max(C, gat ? HF : C);
  const size_t nnz_max = N * A;  // block-diagonal: at most A neighbours per node
  const size_t att = B * H * A * A;
  Carver<float> f(fbase);
  Carver<int32_t> in(ibase);
  Carver<uint8_t> u(ubase);
  Acts a;
  auto nc = [&] { return f.take(N * C); };
  auto ln = [&] { return LnCache{f.take(N), f.take(N)}; };
  a.obs_ln = ln();
  a.obs_fc = nc();
  a.emb = nc();
  a.enc_ln = ln();
  a.x0 = nc();
  for (int32_t l = 0; l < cfg.n_block; ++l) {
    EncoderBlockActs b;
    if (gat) {
      b.wh = f.take(N * HF);
      b.s_l = f.take(N * H);
      b.s_r = f.take(N * H);
      b.alpha = f.take(nnz_max * H);
    } else {
      b.q = nc(), b.k = nc(), b.v = nc(), b.y = nc();
      b.att = f.take(att);
    }
    b.r1 = nc();
    b.ln1 = ln();
    b.x1 = nc(), b.f1 = nc(), b.g1 = nc(), b.r2 = nc();
    b.ln2 = ln();
    b.x2 = nc();
    a.enc.push_back(b);
  }
  a.vh1 = nc(), a.vg = nc(), a.vln = nc();
  a.vhead_ln = ln();
  a.value = f.take(N);
  if (cfg.discrete) a.tokens = in.take(N);
  else a.shifted = f.take(N * K);
  a.ae = nc(), a.ag = nc();
  a.dec_ln = ln();
  a.d0 = nc();
  for (int32_t l = 0; l < cfg.n_block; ++l) {
    DecoderBlockActs b;
    b.sq = nc(), b.sk = nc(), b.sv = nc(), b.sy = nc();
    b.satt = f.take(att);
    b.r1 = nc();
    b.ln1 = ln();
    b.x1 = nc();
    b.cq = nc(), b.ck = nc(), b.cv = nc(), b.cy = nc();
    b.catt = f.take(att);
    b.r2 = nc();
    b.ln2 = ln();
    b.x2 = nc(), b.f1 = nc(), b.g1 = nc(), b.r3 = nc();
    b.ln3 = ln();
    b.x3 = nc();
    a.dec.push_back(b);
  }
  a.ph1 = nc(), a.pg = nc(), a.pln = nc();
  a.phead_ln = ln();
  a.logits = f.take(N * K);
  a.lse = f.take(N);
  a.logp = f.take(cfg.discrete ? N : N * K);
  a.entropy = f.take(cfg.discrete ? N : N * K);
  a.std = f.take(K);
  if (gat) {
    a.gt_row_ptr = in.take(N + 1);
    a.gt_col = in.take(nnz_max);
    a.gt_perm = in.take(nnz_max);
  }
  // act()'s step buffers
  StepActs& s = a.step;
  auto bc = [&] { return f.take(B * C); };
  s.ae = bc(), s.ag = bc(), s.x = bc(), s.q = bc(), s.k = bc(), s.v = bc();
  s.y = bc(), s.r = bc(), s.x1 = bc(), s.x2 = bc(), s.f = bc(), s.g = bc(), s.rep = bc();
  s.mean = f.take(B), s.rstd = f.take(B);
  s.logits = f.take(B * K), s.logp = f.take(B * K), s.ent = f.take(B * K), s.act = f.take(B * K);
  s.mask = u.take(B * K);
  s.prev = in.take(B);
  // backward's gradient buffers
  GradActs& g = a.grad;
  auto ng = [&] { return f.take(N * G); };
  g.stream = ng(), g.res = ng(), g.y = ng(), g.q = ng(), g.k = ng(), g.v = ng(), g.rep = ng();
  g.logits = f.take(N * K);
  if (acts) *acts = a;
  return {f.used(), in.used(), u.used()};
}

}  // namespace matgat::model
