#include "model/flops.h"

#include <algorithm>

#include "kernels/sparse_rows.h"
#include "model/params.h"

namespace matgat::model {

ObsSparseCaps obs_sparse_caps(int64_t n, int32_t O) { return {n * O / 4, static_cast<int32_t>(3 * int64_t(O) / 4)}; }

bool obs_rows_sparse(int64_t nnz, int64_t n, int64_t widest, int32_t O) {
  const ObsSparseCaps c = obs_sparse_caps(n, O);
  return nnz <= c.max_nnz && widest <= c.max_row;
}

double obs_embed_inputs(const float* obs, int64_t rows, int32_t O) {
  int64_t nnz = 0, widest = 0;
  constexpr int64_t kPart = 1 << 20;  // count_nonzeros takes an int32 row count
  for (int64_t r = 0; r < rows; r += kPart) {
    int32_t w = 0;
    nnz += count_nonzeros(obs + r * O, static_cast<int32_t>(std::min(kPart, rows - r)), O, &w);
    widest = std::max<int64_t>(widest, w);
  }
  if (rows == 0 || !obs_rows_sparse(nnz, rows, widest, O)) return O;
  return static_cast<double>(nnz) / static_cast<double>(rows);
}

FlopCount flops_per_sample(const ModelConfig& cfg, double avg_degree, double obs_inputs) {
  const double A = cfg.n_agents, O = obs_inputs > 0 ? obs_inputs : cfg.obs_dim, K = cfg.action_dim, C = cfg.n_embd;
  const double HF = static_cast<double>(cfg.n_head) * gat_head_dim(cfg);
  const double L = cfg.n_block;
  const double causal_keys = (A + 1) / 2;  // mean keys a causal query sees
  // per token, forward
  const double obs_fc = 2 * O * C;
  const double mix = cfg.kind == "mat-gat" ? 2 * C * HF + 2 * 2 * HF + 2 * avg_degree * HF + 2 * avg_degree * cfg.n_head
                                           : 4 * 2 * C * C + 2 * 2 * A * C;
  const double mlp = 2 * 2 * C * C;
  const double vhead = 2 * C * C + 2 * C;
  const double act_emb = cfg.discrete ? 0 : 2 * K * C;  // discrete: a row gather
  const double attn_causal = 4 * 2 * C * C + 2 * 2 * causal_keys * C;
  const double dec_block = 2 * attn_causal + mlp;
  const double phead = 2 * C * C + 2 * C * K;
  const double enc = obs_fc + L * (mix + mlp) + vhead;
  const double dec = act_emb + L * dec_block + phead;
  FlopCount f;
  f.forward = A * (enc + dec);
  f.backward = 2 * f.forward - A * obs_fc;  // obs needs no input gradient
  f.act = f.forward;                        // the cached decoder does the teacher-forced work, once
  return f;
}

}  // namespace matgat::model
