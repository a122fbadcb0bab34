// The activation arena of MAT / MAT-GAT: every cache evaluate() keeps for backward, the
// gradient scratch backward rotates through, and the per-agent step buffers of act(), carved
// once from one float block and one int block sized from max_batch. N = max_batch * A tokens.
#pragma once

#include <cstdint>
#include <vector>

#include "model/policy.h"

namespace matgat::model {

struct LnCache {
  float* mean = nullptr;  // (N)
  float* rstd = nullptr;  // (N)
};

struct EncoderBlockActs {
  float *q = nullptr, *k = nullptr, *v = nullptr, *y = nullptr;  // (N, C) MAT
  float* att = nullptr;                                          // (B, H, A, A) MAT
  float *wh = nullptr, *s_l = nullptr, *s_r = nullptr;            // (N, H*F), (N, H), (N, H) MAT-GAT
  float* alpha = nullptr;                                        // (nnz_max, H) MAT-GAT
  float* r1 = nullptr;                                           // (N, C) x + Mix(x)
  LnCache ln1;
  float* x1 = nullptr;                                           // (N, C)
  float *f1 = nullptr, *g1 = nullptr, *r2 = nullptr;             // (N, C) MLP pre-GELU (gelu' after evaluate), GELU, x1 + MLP
  LnCache ln2;
  float* x2 = nullptr;                                           // (N, C) block output
};

struct DecoderBlockActs {
  float *sq = nullptr, *sk = nullptr, *sv = nullptr, *sy = nullptr;  // (N, C) self-attention; sk/sv are act()'s cache
  float* satt = nullptr;                                             // (B, H, A, A)
  float* r1 = nullptr;                                               // (N, C)
  LnCache ln1;
  float* x1 = nullptr;                                               // (N, C)
  float *cq = nullptr, *ck = nullptr, *cv = nullptr, *cy = nullptr;  // (N, C) cross: q from rep, k/v from x1
  float* catt = nullptr;                                             // (B, H, A, A)
  float* r2 = nullptr;                                               // (N, C) rep + CrossAttn
  LnCache ln2;
  float* x2 = nullptr;                                               // (N, C)
  float *f1 = nullptr, *g1 = nullptr, *r3 = nullptr;                 // (N, C) MLP pre-GELU (then gelu'), GELU, x2 + MLP
  LnCache ln3;
  float* x3 = nullptr;                                               // (N, C) block output
};

// act()'s per-agent step buffers: one row per sample.
struct StepActs {
  float *ae = nullptr, *ag = nullptr, *x = nullptr, *q = nullptr, *k = nullptr, *v = nullptr;  // (B, C)
  float *y = nullptr, *r = nullptr, *x1 = nullptr, *x2 = nullptr, *f = nullptr, *g = nullptr;  // (B, C)
  float* rep = nullptr;                                                                         // (B, C)
  float *mean = nullptr, *rstd = nullptr;                                                       // (B)
  float *logits = nullptr, *logp = nullptr, *ent = nullptr, *act = nullptr;                     // (B, K)
  uint8_t* mask = nullptr;                                                                      // (B, K)
  int32_t* prev = nullptr;                                                                      // (B) previous agent's action
};

// Backward's rotating gradient buffers (each (N, G), G = max(C, H*F)); the GAT backward keeps its
// edge gradients in per-env stack tiles (gat_aggregate_backward).
struct GradActs {
  float *stream = nullptr, *res = nullptr, *y = nullptr, *q = nullptr, *k = nullptr, *v = nullptr;
  float* rep = nullptr;     // (N, G) d(rep), accumulated from the value head and every decoder block
  float* logits = nullptr;  // (N, K)
};

// evaluate()'s buffers, read by backward(). Each pre-GELU buffer holds the linear's output until its
// GELU runs, then gelu'(x) (gelu_forward_train): the backward needs the slope, never x itself.
struct Acts {
  LnCache obs_ln;                                     // (N) obs LN statistics (its output is recomputed in chunks)
  float *obs_fc = nullptr, *emb = nullptr;            // (N, C) pre-GELU (then gelu'), GELU
  LnCache enc_ln;
  float* x0 = nullptr;                                // (N, C) encoder stream input
  std::vector<EncoderBlockActs> enc;
  float *vh1 = nullptr, *vg = nullptr, *vln = nullptr;  // (N, C) value head
  LnCache vhead_ln;
  float* value = nullptr;                             // (N)
  int32_t* tokens = nullptr;                          // (N) discrete shifted-action token ids
  float* shifted = nullptr;                           // (N, K) continuous shifted actions
  float *ae = nullptr, *ag = nullptr;                 // (N, C) action embedding pre-GELU (then gelu'), GELU
  LnCache dec_ln;
  float* d0 = nullptr;                                // (N, C)
  std::vector<DecoderBlockActs> dec;
  float *ph1 = nullptr, *pg = nullptr, *pln = nullptr;  // (N, C) policy head
  LnCache phead_ln;
  float* logits = nullptr;                            // (N, K)
  float* lse = nullptr;                               // (N) log Σ exp over available logits (discrete)
  float *logp = nullptr, *entropy = nullptr;          // (N) discrete, (N, K) continuous
  float* std = nullptr;                               // (K) 0.5 * sigmoid(log_std)
  int32_t *gt_row_ptr = nullptr, *gt_col = nullptr, *gt_perm = nullptr;  // (N+1), (nnz_max), (nnz_max) transposed graph
  StepActs step;
  GradActs grad;
};

// Carves `acts` out of the two blocks (null = only count); returns the floats / ints needed.
struct ActsSize {
  size_t floats = 0, ints = 0, bytes_u8 = 0;
};
ActsSize carve_acts(const ModelConfig& cfg, int32_t max_batch, float* fbase, int32_t* ibase, uint8_t* ubase,
                    Acts* acts);

}  // namespace matgat::model
