#include "model/params.h"

#include <cmath>
#include <vector>

#include "core/cpu.h"
#include "core/error.h"
#include "core/rng.h"

namespace matgat::model {
namespace {

constexpr double kGainGelu = 1.4142135623730951;  // calculate_gain('relu') = sqrt(2), MAT util.py init_
constexpr double kGainLinear = 0.01;              // MAT's default gain for layers not followed by GELU

// Walks the layout: hands out consecutive offsets, records names, shapes and inits.
class LayoutWalker {
 public:
  LayoutWalker(float* base, std::vector<ParamTensor>* tensors, std::vector<InitSpec>* inits)
      : base_(base), tensors_(tensors), inits_(inits) {}

  float* take(const std::string& name, std::vector<int32_t> shape, InitSpec init) {
    size_t n = 1;
    for (int32_t d : shape) n *= static_cast<size_t>(d);
    float* p = base_ ? base_ + offset_ : nullptr;
    if (tensors_) tensors_->push_back({name, offset_, n, std::move(shape), true});
    if (inits_) inits_->push_back(init);
    offset_ += n;
    return p;
  }

  LinearW linear(const std::string& name, int32_t in, int32_t out, double gain, bool bias = true) {
    LinearW l;
    l.in = in;
    l.out = out;
    l.W = take(name + ".W", {in, out}, {InitKind::Orthogonal, gain});
    if (bias) l.b = take(name + ".b", {out}, {InitKind::Zero, 0});
    return l;
  }

  LayerNormW layernorm(const std::string& name, int32_t n) {
    LayerNormW l;
    l.n = n;
    l.g = take(name + ".g", {n}, {InitKind::One, 0});
    l.b = take(name + ".b", {n}, {InitKind::Zero, 0});
    return l;
  }

  AttentionW attention(const std::string& name, int32_t c) {
    AttentionW a;
    a.q = linear(name + ".q", c, c, kGainLinear);
    a.k = linear(name + ".k", c, c, kGainLinear);
    a.v = linear(name + ".v", c, c, kGainLinear);
    a.proj = linear(name + ".proj", c, c, kGainLinear);
    return a;
  }

  // W gets MAT's 0.01 (a layer not followed by GELU, like MAT's value/proj); the attention
  // vectors get gain 1 (unit-norm per head, the scale of GAT's Glorot init; Velickovic et al. 2018).
  GatW gat(const std::string& name, int32_t c, int32_t heads, int32_t head_dim) {
    GatW g;
    g.W = take(name + ".W", {c, heads * head_dim}, {InitKind::Orthogonal, kGainLinear});
    g.a_l = take(name + ".a_l", {heads, head_dim}, {InitKind::Orthogonal, 1.0});
    g.a_r = take(name + ".a_r", {heads, head_dim}, {InitKind::Orthogonal, 1.0});
    return g;
  }

  size_t offset() const { return offset_; }

 private:
  float* base_;
  std::vector<ParamTensor>* tensors_;
  std::vector<InitSpec>* inits_;
  size_t offset_ = 0;
};

// The stream of a tensor: a hash of its name, so a tensor shared by MAT and MAT-GAT gets the
// same initial values in both (FNV-1a, 56 bits to fit under the domain byte).
uint64_t name_stream(const std::string& name) {
  uint64_t h = 1469598103934665603ull;
  for (unsigned char ch : name) h = (h ^ ch) * 1099511628211ull;
  return rng_stream(RngDomain::Init, h & ((uint64_t{1} << 56) - 1));
}

// Weights are stored (in, out) but initialised as torch's (out, in) nn.Linear.weight and then
// transposed, so the distribution is exactly torch.nn.init.orthogonal_'s. Attention vectors
// (H, F) are initialised in their own shape.
void orthogonal_init(float* p, const ParamTensor& pt, double gain, uint64_t seed) {
  const int32_t rows = pt.shape[0], cols = pt.shape[1];
  if (pt.name.ends_with(".a_l") || pt.name.ends_with(".a_r")) {
    orthogonal_fill(p, rows, cols, gain, seed, name_stream(pt.name));
    return;
  }
  std::vector<float> torch_w(static_cast<size_t>(rows) * cols);  // (out, in) = (cols, rows)
  orthogonal_fill(torch_w.data(), cols, rows, gain, seed, name_stream(pt.name));
  for (int32_t o = 0; o < cols; ++o)
    for (int32_t i = 0; i < rows; ++i) p[static_cast<size_t>(i) * cols + o] = torch_w[static_cast<size_t>(o) * rows + i];
}

}  // namespace

int32_t gat_head_dim(const ModelConfig& cfg) {
  return cfg.gat_heads == "mean" ? cfg.n_embd : cfg.n_embd / cfg.n_head;
}

Weights bind_weights(const ModelConfig& cfg, float* base, std::vector<ParamTensor>* tensors,
                     std::vector<InitSpec>* inits) {
  const int32_t C = cfg.n_embd, O = cfg.obs_dim, K = cfg.action_dim;
  const bool gat = cfg.kind == "mat-gat";
  LayoutWalker w(base, tensors, inits);
  Weights m;
  m.obs_ln = w.layernorm("encoder.obs_ln", O);
  m.obs_fc = w.linear("encoder.obs_fc", O, C, kGainGelu);
  m.enc_ln = w.layernorm("encoder.ln", C);
  for (int32_t l = 0; l < cfg.n_block; ++l) {
    const std::string p = "encoder.block" + std::to_string(l);
    EncoderBlockW b;
    b.ln1 = w.layernorm(p + ".ln1", C);
    b.ln2 = w.layernorm(p + ".ln2", C);
    if (gat) b.gat = w.gat(p + ".gat", C, cfg.n_head, gat_head_dim(cfg));
    else b.attn = w.attention(p + ".attn", C);
    b.fc1 = w.linear(p + ".fc1", C, C, kGainGelu);
    b.fc2 = w.linear(p + ".fc2", C, C, kGainLinear);
    m.enc.push_back(b);
  }
  m.vhead_fc1 = w.linear("encoder.vhead.fc1", C, C, kGainGelu);
  m.vhead_ln = w.layernorm("encoder.vhead.ln", C);
  m.vhead_fc2 = w.linear("encoder.vhead.fc2", C, 1, kGainLinear);
  m.act_emb = cfg.discrete ? w.linear("decoder.act_emb", K + 1, C, kGainGelu, /*bias=*/false)
                           : w.linear("decoder.act_emb", K, C, kGainGelu);
  m.dec_ln = w.layernorm("decoder.ln", C);
  for (int32_t l = 0; l < cfg.n_block; ++l) {
    const std::string p = "decoder.block" + std::to_string(l);
    DecoderBlockW b;
    b.ln1 = w.layernorm(p + ".ln1", C);
    b.ln2 = w.layernorm(p + ".ln2", C);
    b.ln3 = w.layernorm(p + ".ln3", C);
    b.self_attn = w.attention(p + ".self_attn", C);
    b.cross_attn = w.attention(p + ".cross_attn", C);
    b.fc1 = w.linear(p + ".fc1", C, C, kGainGelu);
    b.fc2 = w.linear(p + ".fc2", C, C, kGainLinear);
    m.dec.push_back(b);
  }
  m.phead_fc1 = w.linear("decoder.phead.fc1", C, C, kGainGelu);
  m.phead_ln = w.layernorm("decoder.phead.ln", C);
  m.phead_fc2 = w.linear("decoder.phead.fc2", C, K, kGainLinear);
  if (!cfg.discrete) m.log_std = w.take("decoder.log_std", {K}, {InitKind::One, 0});
  return m;
}

size_t param_count(const ModelConfig& cfg) {
  std::vector<ParamTensor> t;
  bind_weights(cfg, nullptr, &t);
  return t.empty() ? 0 : t.back().offset + t.back().size;
}

void orthogonal_fill(float* w, int32_t rows, int32_t cols, double gain, uint64_t seed, uint64_t stream) {
  // Gram-Schmidt on the columns of a tall (m, n) Gaussian matrix = QR with diag(R) > 0.
  const bool wide = rows < cols;
  const int32_t m = wide ? cols : rows, n = wide ? rows : cols;
  Rng rng(seed, stream);
  std::vector<double> q(static_cast<size_t>(m) * n);  // (m, n) row-major
  for (double& x : q) x = rng.normal();
  for (int32_t j = 0; j < n; ++j) {
    for (int32_t k = 0; k < j; ++k) {
      double dot = 0;
      for (int32_t i = 0; i < m; ++i) dot += q[static_cast<size_t>(i) * n + k] * q[static_cast<size_t>(i) * n + j];
      for (int32_t i = 0; i < m; ++i) q[static_cast<size_t>(i) * n + j] -= dot * q[static_cast<size_t>(i) * n + k];
    }
    double norm = 0;
    for (int32_t i = 0; i < m; ++i) norm += q[static_cast<size_t>(i) * n + j] * q[static_cast<size_t>(i) * n + j];
    norm = std::sqrt(norm);
    MATGAT_CHECK(norm > 0, "orthogonal_fill: degenerate Gaussian draw");
    for (int32_t i = 0; i < m; ++i) q[static_cast<size_t>(i) * n + j] /= norm;
  }
  // w (rows, cols) = Q, or Q^T for a wide matrix, times gain.
  for (int32_t r = 0; r < rows; ++r)
    for (int32_t c = 0; c < cols; ++c) {
      const double v = wide ? q[static_cast<size_t>(c) * n + r] : q[static_cast<size_t>(r) * n + c];
      w[static_cast<size_t>(r) * cols + c] = static_cast<float>(gain * v);
    }
}

void init_params(const ModelConfig& cfg, float* params) {
  std::vector<ParamTensor> tensors;
  std::vector<InitSpec> inits;
  bind_weights(cfg, params, &tensors, &inits);
  for (size_t t = 0; t < tensors.size(); ++t) {
    float* p = params + tensors[t].offset;
    const ParamTensor& pt = tensors[t];
    switch (inits[t].kind) {
      case InitKind::Zero:
        for (size_t i = 0; i < pt.size; ++i) p[i] = 0.0f;
        break;
      case InitKind::One:
        for (size_t i = 0; i < pt.size; ++i) p[i] = 1.0f;
        break;
      case InitKind::Orthogonal:
        orthogonal_init(p, pt, inits[t].gain, cfg.init_seed);
        break;
    }
  }
}

void validate_config(const ModelConfig& cfg) {
  if (cfg.kind != "mat-gat" && cfg.kind != "mat") throw_unknown_name("model", cfg.kind, {"mat-gat", "mat"});
  auto range = [](const char* key, int64_t v, int64_t lo, int64_t hi) {
    if (v < lo || v > hi)
      throw_config_error(key, std::to_string(v), cat("an integer in [", lo, ", ", hi, "]"));
  };
  range("model.n_agents", cfg.n_agents, 1, 4096);
  range("model.obs_dim", cfg.obs_dim, 1, 1 << 20);
  range("model.action_dim", cfg.action_dim, 1, cfg.discrete ? (1 << 20) : 256);
  range("model.n_embd", cfg.n_embd, 1, 4096);
  range("model.n_block", cfg.n_block, 1, 64);
  range("model.n_head", cfg.n_head, 1, cfg.n_embd);
  if (cfg.n_embd % cfg.n_head != 0)
    throw_config_error("model.n_head", std::to_string(cfg.n_head),
                       cat("a divisor of n_embd = ", cfg.n_embd));
  if (cfg.gat_heads != "concat" && cfg.gat_heads != "mean")
    throw_unknown_name("model.gat_heads", cfg.gat_heads, {"concat", "mean"});
  check_update_precision(cfg.update_precision, "model.update_precision");
}

}  // namespace matgat::model
