// The parameter layout of MAT and MAT-GAT: one flat float buffer, named views into it.
//
// bind_weights() walks the layout in one fixed order, so the same call over the parameter
// buffer, the gradient buffer or a shard's gradient buffer yields views at identical offsets.
// Linear weights are stored as the kernels take them (kernels/dense.h), (in, out) row-major:
// y = x W + b, i.e. the transpose of PyTorch's nn.Linear.weight.
// MAT's dead tensors (encoder.state_encoder, decoder.obs_encoder; mat-facts.md §1) are not
// allocated, so every tensor here takes part in training.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "model/policy.h"

namespace matgat::model {

struct LinearW {
  float* W = nullptr;  // (in, out)
  float* b = nullptr;  // (out), null when the layer has no bias
  int32_t in = 0, out = 0;
  // W packed for the bf16 kernels (update passes in bf16 only; null: the layer runs fp32)
  const uint32_t* Wp = nullptr;   // linear_bf16_packed_words(in, out)
  const uint32_t* Wtp = nullptr;  // linear_bf16_packed_t_words(in, out)
};

struct LayerNormW {
  float* g = nullptr;  // (n) weight
  float* b = nullptr;  // (n) bias
  int32_t n = 0;
};

// MAT's SelfAttention: key, query, value, proj (mat-facts.md §1).
struct AttentionW {
  LinearW q, k, v, proj;
};

// GAT mixing (MAT-GAT encoder, kernels/gat.h): Wh = x W; e_ij = LeakyReLU(a_l.Wh_i + a_r.Wh_j) per head.
struct GatW {
  float* W = nullptr;    // (C, H*F), F = C/H (concat) or C (mean)
  float* a_l = nullptr;  // (H, F)
  float* a_r = nullptr;  // (H, F)
  const uint32_t* Wp = nullptr, *Wtp = nullptr;  // W packed as LinearW's (update passes in bf16)
};

struct EncoderBlockW {
  LayerNormW ln1, ln2;
  AttentionW attn;  // MAT only
  GatW gat;         // MAT-GAT only
  LinearW fc1, fc2;
};

struct DecoderBlockW {
  LayerNormW ln1, ln2, ln3;
  AttentionW self_attn, cross_attn;
  LinearW fc1, fc2;
};

struct Weights {
  // encoder
  LayerNormW obs_ln;   // (O)
  LinearW obs_fc;      // O -> C, then GELU
  LayerNormW enc_ln;   // (C)
  std::vector<EncoderBlockW> enc;
  LinearW vhead_fc1;   // C -> C, then GELU
  LayerNormW vhead_ln;
  LinearW vhead_fc2;   // C -> 1
  // decoder
  LinearW act_emb;     // discrete: (K+1) -> C no bias; continuous: K -> C with bias; then GELU
  LayerNormW dec_ln;
  std::vector<DecoderBlockW> dec;
  LinearW phead_fc1;   // C -> C, then GELU
  LayerNormW phead_ln;
  LinearW phead_fc2;   // C -> K
  float* log_std = nullptr;  // (K) continuous only; std = 0.5 * sigmoid(log_std)
};

// How a tensor is initialised (mat-facts.md §1 "Init").
enum class InitKind { Zero, One, Orthogonal };

struct InitSpec {
  InitKind kind = InitKind::Zero;
  double gain = 1.0;  // Orthogonal only
};

// Views of the layout over `base` (may be null to only compute the layout). When `tensors` /
// `inits` are given they receive one entry per tensor, in layout order.
Weights bind_weights(const ModelConfig& cfg, float* base, std::vector<ParamTensor>* tensors = nullptr,
                     std::vector<InitSpec>* inits = nullptr);

// Width of one GAT head: C/H when heads are concatenated, C when they are averaged.
int32_t gat_head_dim(const ModelConfig& cfg);

// Total floats of the layout.
size_t param_count(const ModelConfig& cfg);

// MAT's initialisation: orthogonal weights (gain sqrt(2) before GELU, 0.01 elsewhere), zero
// biases, layernorm weight 1, log_std 1. Each tensor draws from its own stream
// rng_stream(RngDomain::Init, tensor index) with key cfg.init_seed.
void init_params(const ModelConfig& cfg, float* params);

// Fills `w` (rows, cols) row-major with a (semi-)orthogonal matrix times `gain`, as
// torch.nn.init.orthogonal_: QR of a Gaussian matrix with the signs of R's diagonal folded in.
void orthogonal_fill(float* w, int32_t rows, int32_t cols, double gain, uint64_t seed, uint64_t stream);

// Validates a config (one-line matgat::Error naming the field and the expected range).
void validate_config(const ModelConfig& cfg);

}  // namespace matgat::model
