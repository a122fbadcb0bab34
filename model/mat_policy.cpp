// MAT and MAT-GAT behind the Policy interface: the encoder, the decoder, the two heads, the
// teacher-forced evaluate() with its backward, and the cached autoregressive act().
//
// Work split: the batch is cut into kShards fixed contiguous sample ranges (never dependent on
// the thread count); a shard runs the whole network on its samples and writes its parameter
// gradients into its own buffer; shard buffers are summed in shard order. Every op in a shard
// touches only its samples' rows (the agent graph is block-diagonal per sample), so no barrier is
// needed between kernel phases and results are bit-identical at 1 and 2 threads.
#include <algorithm>
#include <vector>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>

#include "core/buffer.h"
#include "core/error.h"
#include "core/rng.h"
#include "core/thread_pool.h"
#include "kernels/attention.h"
#include "kernels/csr.h"
#include "kernels/dense.h"
#include "kernels/distributions.h"
#include "kernels/gat.h"
#include "kernels/sparse_rows.h"
#include "model/acts.h"
#include "model/flops.h"
#include "model/params.h"
#include "model/policy.h"

namespace matgat::model {
namespace {

constexpr int kShards = 2;         // fixed partition of every batch (the machine has 2 cores)
constexpr int32_t kObsChunk = 256;  // rows of the obs layernorm output kept at a time (O can be 1288)
constexpr int32_t kChunkRows = 256;  // rows a shard pushes through all layers at once, so each layer's
                                     // output is still in L2 when the next layer reads it

// fn(c0, c1) over consecutive sample chunks of [s0, s1) of about kChunkRows rows each (a function
// of A only, so the work split never depends on the thread count).
template <typename F>
void for_chunks(int32_t A, int32_t s0, int32_t s1, F&& fn) {
  const int32_t per = std::max<int32_t>(1, kChunkRows / A);
  for (int32_t c0 = s0; c0 < s1; c0 += per) fn(c0, std::min(s1, c0 + per));
}

using I64 = int64_t;

// A chunk of obs rows takes the sparse embedding (kernels/sparse_rows.h) when at most a quarter
// of its entries are nonzero and no row over three quarters (model::obs_rows_sparse): a nonzero
// costs stats, forward and weight gradient ~4.3 ns, an entry of LN + the dense layer ~1.9 ns
// (`bench kernels --filter obs_embed`, 27m_vs_30m's shape), so the sparse form pays below ~40%
// and the quarter leaves a margin. The folded form rstd·((x ⊙ gamma)·W − mean·g) cancels between its two
// terms as much as a row is a constant offset; with <= 3/4 of a row nonzero its rounding stays
// within ~4x that of LN then linear (dense rows, e.g. the cheetah's, stay dense).

// A growable array without the zero fill (its contents are always written before being read).
template <typename T>
struct Grow {
  std::unique_ptr<T[]> p;
  size_t cap = 0;
  T* need(size_t n, size_t keep) {  // room for n, the first `keep` kept
    if (n > cap) {
      auto q = std::make_unique_for_overwrite<T[]>(std::max(n, 2 * cap));
      if (keep) std::memcpy(q.get(), p.get(), keep * sizeof(T));
      p = std::move(q), cap = std::max(n, 2 * cap);
    }
    return p.get();
  }
};

// One shard's obs rows as the forward met them, chunk by chunk (obs_embed_forward's chunks, in
// order): a sparse chunk's nonzeros (chunk-local row_ptr), or a mark that it took the dense path.
// Backward reads it instead of the obs, and so does the forward of the next PPO epoch over the
// same minibatch (EvalIn::obs_tag): at 27m_vs_30m its ~100 nonzeros a row are 0.8 KB against the
// row's 5.2 KB.
struct ObsNonzeros {
  struct Chunk {
    I64 rp, nz;  // offsets of its row_ptr in rp, of its nonzeros in col / val
    int32_t n;
    bool sparse;
  };
  std::vector<Chunk> chunks;
  Grow<int32_t> rp, col;
  Grow<float> val;
  I64 rp_size = 0, nz_size = 0;
  // the next chunk a forward that reuses them reads, and the next chunk a backward reads (a fused
  // evaluate_backward runs both, a chunk apart)
  size_t fwd_cursor = 0, bwd_cursor = 0;

  void clear() { chunks.clear(), rp_size = nz_size = 0, fwd_cursor = bwd_cursor = 0; }
  // room for a batch of `rows` rows of O in chunks of >= min(A, kObsChunk) rows, so that no pass
  // allocates (the sparse chunks hold <= a quarter of their entries, and the chunk being
  // compressed may write up to kObsChunk x O before the caps stop it; pages are touched only as used)
  void reserve(I64 rows, int32_t O, int32_t A) {
    const I64 max_chunks = rows / std::min<I64>(A, kObsChunk) + 2;
    chunks.reserve(static_cast<size_t>(max_chunks));
    rp.need(static_cast<size_t>(rows + max_chunks), 0);
    col.need(static_cast<size_t>(rows * O / 4 + I64{kObsChunk} * O), 0);
    val.need(static_cast<size_t>(rows * O / 4 + I64{kObsChunk} * O), 0);
  }
  // the next chunk's storage at the arrays' ends, for compress_rows to write in place
  struct Slot {
    int32_t* row_ptr;  // (n + 1)
    int32_t* col;      // (n x O)
    float* val;        // (n x O)
  };
  Slot open(int32_t n, int32_t O) {
    const size_t nz = static_cast<size_t>(nz_size), room = nz + static_cast<size_t>(n) * O;
    return {rp.need(static_cast<size_t>(rp_size + n + 1), static_cast<size_t>(rp_size)) + rp_size,
            col.need(room, nz) + nz, val.need(room, nz) + nz};
  }
  // records the chunk of n rows open() gave: its nonzeros kept when sparse, a dense mark otherwise
  void commit(int32_t n, bool sparse) {
    chunks.push_back({rp_size, nz_size, n, sparse});
    if (sparse) nz_size += rp.p[static_cast<size_t>(rp_size + n)], rp_size += n + 1;
  }
  // the next chunk of a pass over n rows (cursor: fwd_cursor or bwd_cursor)
  SparseRows next(size_t& cursor, int32_t n, int32_t O, bool* sparse) {
    MATGAT_CHECK(cursor < chunks.size() && chunks[cursor].n == n, "policy: obs chunks out of step with the forward");
    const Chunk& c = chunks[cursor++];
    *sparse = c.sparse;
    return SparseRows{rp.p.get() + c.rp, col.p.get() + c.nz, val.p.get() + c.nz, n, O};
  }
};

// The obs of a pass: dense rows (N, O), or (rows.row_ptr set) their nonzeros, row_ptr (N + 1)
// offsets into rows.col / rows.val (EvalIn::obs_rows).
struct ObsIn {
  const float* dense = nullptr;  // (N, O)
  SparseRows rows;
  bool nonzeros() const { return rows.row_ptr != nullptr; }
};
ObsIn obs_of(const EvalIn& in) { return {in.obs, in.obs_rows}; }

// A chunk of n obs rows as the embedding reads it: its nonzeros (chunk-local row_ptr) when it
// takes the sparse path, else its dense rows.
struct ObsChunk {
  SparseRows x;
  const float* dense = nullptr;  // (n, O)
  bool sparse = false;
};

void zero_rows(float* p, int32_t width, int32_t r0, int32_t r1) {
  std::memset(p + static_cast<I64>(r0) * width, 0, sizeof(float) * static_cast<size_t>(r1 - r0) * width);
}
void copy_rows(float* dst, const float* src, int32_t width, int32_t r0, int32_t r1) {
  std::memcpy(dst + static_cast<I64>(r0) * width, src + static_cast<I64>(r0) * width,
              sizeof(float) * static_cast<size_t>(r1 - r0) * width);
}

// The layers the update may run in bf16 (ModelConfig::update_precision): both widths in
// [17, kLinearBf16MaxDim]. The narrower ones (the N = 1 value head, a small action head or
// act_emb) gain little from pairs of bf16; the obs layer (K = O, sparse rows) stays fp32 too.
bool bf16_eligible(int32_t in, int32_t out) {
  return in >= 17 && out >= 17 && in <= kLinearBf16MaxDim && out <= kLinearBf16MaxDim;
}

void ln(float* y, const LnCache& c, const float* x, const LayerNormW& w, int32_t M, int32_t r0, int32_t r1) {
  layernorm_forward(y, c.mean, c.rstd, x, w.g, w.b, M, w.n, r0, r1);
}
void ln_back(float* dx, const LayerNormW& g, const float* dy, const float* x, const LnCache& c, const LayerNormW& w,
             int32_t M, int32_t r0, int32_t r1, Dx mode = Dx::Add) {
  layernorm_backward(dx, g.g, g.b, dy, x, c.mean, c.rstd, w.g, M, w.n, r0, r1, mode);
}
void gelu(float* y, const float* x, int32_t width, int32_t r0, int32_t r1) {
  gelu_forward(y, x, static_cast<I64>(r0) * width, static_cast<I64>(r1) * width);
}
// The training forward: y = GELU(x) and x ← gelu'(x), the slope gelu_back reads.
void gelu_train(float* y, float* x_slope, int32_t width, int32_t r0, int32_t r1) {
  gelu_forward_train(y, x_slope, static_cast<I64>(r0) * width, static_cast<I64>(r1) * width);
}
void gelu_back(float* dx, const float* dy, const float* slope, int32_t width, int32_t r0, int32_t r1,
               Dx mode = Dx::Add) {
  gelu_backward_slope(dx, dy, slope, static_cast<I64>(r0) * width, static_cast<I64>(r1) * width, mode);
}
void add_rows(float* y, const float* x, int32_t width, int32_t r0, int32_t r1) {
  add_inplace(y, x, static_cast<I64>(r0) * width, static_cast<I64>(r1) * width);
}

// ---- H = 4 heads of D = 16 in the head-interleaved column order --------------------------------
// attention_forward_il and its twins (kernels/attention.h) read and write q, k, v and the output
// in the order column 4d + h = feature d of head h, where the natural kernels permute every row in
// and out. A q/k/v projection with its output columns (and bias) permuted gives its rows in that
// order, and the output projection with its input rows permuted takes them: the same function.
// The natural parameters stay as they are; the policy keeps permuted copies (refreshed before each
// evaluate pass: ~40 us against the update pass's tens of ms) and folds their gradients back.
// act() keeps the natural order: its calls take ~0.3 ms, where the refresh would cost more than
// the interleaved decode saves. Setting MATGAT_ATTENTION=natural keeps the natural kernels.

// dst (rows, C) with column attention_il_column(c) = src's column c
void il_permute_cols(float* dst, const float* src, int32_t rows, int32_t C) {
  for (int32_t r = 0; r < rows; ++r)
    for (int32_t c = 0; c < C; ++c) dst[r * C + attention_il_column(c)] = src[r * C + c];
}
// dst (C, cols) with row attention_il_column(c) = src's row c
void il_permute_rows(float* dst, const float* src, int32_t C, int32_t cols) {
  for (int32_t c = 0; c < C; ++c)
    std::memcpy(dst + static_cast<I64>(attention_il_column(c)) * cols, src + static_cast<I64>(c) * cols,
                sizeof(float) * static_cast<size_t>(cols));
}
// the inverses, added: dst (natural) += src (interleaved)
void il_unpermute_cols_add(float* dst, const float* src, int32_t rows, int32_t C) {
  for (int32_t r = 0; r < rows; ++r)
    for (int32_t c = 0; c < C; ++c) dst[r * C + c] += src[r * C + attention_il_column(c)];
}
void il_unpermute_rows_add(float* dst, const float* src, int32_t C, int32_t cols) {
  for (int32_t c = 0; c < C; ++c) {
    const float* s = src + static_cast<I64>(attention_il_column(c)) * cols;
    float* d = dst + static_cast<I64>(c) * cols;
    for (int32_t n = 0; n < cols; ++n) d[n] += s[n];
  }
}

// Whether H = 4, D = 16 attention runs in the interleaved order: MATGAT_ATTENTION unset or
// "interleaved" (the default), "natural" for the natural kernels (tests compare the two).
bool use_interleaved_attention(int32_t H, int32_t C) {
  const char* v = std::getenv("MATGAT_ATTENTION");
  const std::string mode = v ? v : "";
  if (!mode.empty() && mode != "natural" && mode != "interleaved")
    throw Error(cat("MATGAT_ATTENTION='", mode, "': expected 'natural' or 'interleaved'"));
  return H == 4 && C == 64 && mode != "natural";
}

float sigmoid(float x) { return 1.0f / (1.0f + std::exp(-x)); }

class MatPolicy final : public Policy {
 public:
  MatPolicy(const ModelConfig& cfg, int32_t max_batch, ThreadPool* pool);

  const ModelConfig& config() const override { return cfg_; }
  void act(int32_t batch, const float* obs, const uint8_t* avail, CsrView graph, const ActRng& rng,
           bool deterministic, const ActOut& out) override;
  void evaluate(const EvalIn& in, const EvalOut& out) override;
  void backward(const float* dlogp, const float* dentropy, const float* dvalue) override;
  void evaluate_backward(const EvalIn& in, const EvalOut& out, const LossGrads& d, ChunkLoss loss) override;
  std::span<float> params() override { return params_.span(); }
  std::span<float> grads() override { return grads_.span(); }
  const std::vector<ParamTensor>& tensors() const override { return tensors_; }
  size_t trained_param_count() const override { return params_.size(); }
  const char* attention_order() const override { return il_ ? "interleaved" : "natural"; }  // of the update

 private:
  // Runs fn(shard, s0, s1) over the fixed sample partition of B, on the pool when there is one.
  template <typename F>
  void for_shards(int32_t B, F&& fn);

  void check_inputs(int32_t B, bool has_obs, const CsrView& graph) const;
  void check_obs_rows(const EvalIn& in) const;  // exactly one obs form, the nonzeros' shape
  void build_transpose(const CsrView& g, int32_t N);

  // the update's passes: evaluate() = forward_chunk over every chunk; backward() = backward_chunk
  // over every chunk; evaluate_backward() = both, a chunk at a time
  void begin_evaluate(const EvalIn& in);  // checks, per-pass caches, last_ = in
  void forward_chunk(int shard, int32_t c0, int32_t c1);
  void copy_outputs(const EvalOut& out, int32_t c0, int32_t c1) const;  // rows of samples [c0, c1)
  void begin_backward(int shard);  // zeroes the shard's gradient and obs-embedding sums
  // pass_[shard] = the view that puts real samples [c0, c1) at samples [shard P, shard P + c1 - c0)
  void shift_pass(int shard, int32_t c0, int32_t c1);
  void backward_chunk(int shard, const float* dlogp, const float* dentropy, const float* dvalue, int32_t c0, int32_t c1);
  void sum_shard_grads();

  // forward pieces over the samples [s0, s1) of a batch of B
  // train: the GELUs keep their slopes for backward() (evaluate); act() needs only the outputs.
  void encoder_forward(int32_t B, const ObsIn& obs, const CsrView& g, int shard, int32_t s0, int32_t s1, bool train);
  void obs_embed_forward(const ObsIn& obs, int shard, int32_t r0, int32_t r1);
  void mix_forward(int l, int32_t B, const float* x, const CsrView& g, int32_t s0, int32_t s1);
  void shift_actions(const int32_t* actions, const float* actions_cont, int32_t s0, int32_t s1);
  void decoder_forward(int32_t B, int32_t s0, int32_t s1);
  void distribution_forward(int32_t B, const uint8_t* avail, const int32_t* actions, const float* actions_cont,
                            int32_t s0, int32_t s1);
  // backward pieces (grads of shard `shard`)
  void decoder_backward(int shard, int32_t B, const float* dlogp, const float* dentropy, int32_t s0, int32_t s1);
  void value_head_backward(int shard, int32_t B, const float* dvalue, int32_t s0, int32_t s1);
  void encoder_backward(int shard, int32_t B, int32_t s0, int32_t s1);
  void mix_backward(int shard, int l, int32_t B, const float* x, const float* dout, float* dx, int32_t s0, int32_t s1);
  void obs_embed_backward(int shard, const float* dobs_fc, int32_t r0, int32_t r1);
  void obs_embed_fold(int shard);
  void fold_obs_weights();
  // before a forward pass over obs: reuse the cached nonzeros (same nonzero tag, pointer and
  // batch as the last pass), or clear them for the pass to compress afresh
  void begin_obs(uint64_t tag, const float* obs, int32_t B);
  // obs rows [c0, c0 + n) for a forward or a backward: a slice of the caller's nonzeros (rows_chunk),
  // or from dense rows their nonzeros (compressed, or the cached ones when reuse_obs_ or backward)
  ObsChunk obs_chunk(int shard, const ObsIn& obs, int32_t c0, int32_t n, bool backward);
  ObsChunk rows_chunk(int shard, const SparseRows& rows, int32_t c0, int32_t n);
  // act() pieces: agent i of samples [s0, s1)
  void decode_agent(int32_t B, int32_t i, const uint8_t* avail, const ActRng& rng, bool deterministic,
                    const ActOut& out, int32_t s0, int32_t s1);
  void sample_agent(int32_t B, int32_t i, const uint8_t* avail, const ActRng& rng, bool deterministic,
                    const ActOut& out, int32_t s0, int32_t s1);

  // the interleaved attention (H = 4, D = 16; il_, in the update's passes: il_on_): module m's
  // permuted projections, their gradients per shard, and the update's attention calls in the
  // pass's order (act() runs the natural weights and kernels directly)
  int attention_modules() const { return (gat_ ? 0 : cfg_.n_block) + 2 * cfg_.n_block; }
  int enc_attn(int l) const { return l; }
  int dec_attn(int l, bool cross) const { return (gat_ ? 0 : cfg_.n_block) + 2 * l + (cross ? 1 : 0); }
  AttentionW& attention_module(Weights& w, int m) const;  // module m's natural views in w
  const AttentionW& attn_w(const AttentionW& natural, int m) const { return il_on_ ? il_w_[m] : natural; }
  const AttentionW& attn_g(int shard, const AttentionW& natural, int m) const {
    return il_on_ ? il_g_[shard][m] : natural;
  }
  void bind_interleaved();
  void refresh_interleaved();
  void fold_interleaved_grads(int shard);
  void attn_forward(float* out, float* att, const float* q, const float* k, const float* v, int32_t B, bool causal,
                    int32_t s0, int32_t s1) const;
  void attn_backward(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                     const float* k, const float* v, int32_t B, bool causal, int32_t s0, int32_t s1) const;

  // y (M, out) = x (M, in) W + b over rows [r0, r1): in the update's passes in bf16 (bf16_on_)
  // from the packed W of an eligible layer (w.Wp set; every layer the passes run, natural or
  // interleaved copies, packed into one arena per pass)
  void lin(float* y, const float* x, const LinearW& w, int32_t M, int32_t r0, int32_t r1) const {
    if (bf16_on_ && w.Wp) linear_forward_bf16(y, x, w.Wp, w.b, M, w.in, w.out, r0, r1);
    else linear_forward(y, x, w.W, w.b, M, w.in, w.out, r0, r1);
  }
  // dx += dy W^T; dW, db += over rows [r0, r1) (g = the gradient views of the same layer). The
  // backward wrappers take Dx::Set where they are the first writer of dx (no zero-fill before).
  void lin_back(float* dx, const LinearW& g, const float* dy, const float* x, const LinearW& w, int32_t M, int32_t r0,
                int32_t r1, Dx mode = Dx::Add) const {
    if (bf16_on_ && w.Wtp) linear_backward_bf16(dx, g.W, g.b, dy, x, w.Wtp, M, w.in, w.out, r0, r1, mode);
    else linear_backward(dx, g.W, g.b, dy, x, w.W, M, w.in, w.out, r0, r1, mode);
  }
  // GAT's W (C, H·F) as a linear layer without bias, with its packed copies
  LinearW gat_linear(const GatW& w) const { return {w.W, nullptr, C_, H_ * F_, w.Wp, w.Wtp}; }
  void bind_bf16();
  void pack_bf16();

  const float* rep() const { return acts_.enc.back().x2; }
  size_t obs_chunk_floats() const { return static_cast<size_t>(kObsChunk) * O_; }
  // where in the shard's scratch a dense chunk of the nonzeros input is expanded (after G, S, q)
  float* expanded_rows(int shard) {
    return shard_scratch_[shard].data() + obs_chunk_floats() + static_cast<size_t>(O_) * C_ + 2 * static_cast<size_t>(C_);
  }

  ModelConfig cfg_;
  int32_t max_batch_;
  ThreadPool* pool_;
  int32_t A_, O_, K_, C_, H_, F_;
  bool gat_;
  GatHeads gat_heads_;
  Buffer<float> params_, grads_;
  std::vector<ParamTensor> tensors_;
  Weights w_;   // views into params_
  Buffer<float> shard_grads_[kShards];
  Weights sw_[kShards];
  Buffer<float> shard_dstd_[kShards];   // (K) continuous
  // per shard: the obs LN output chunk (kObsChunk, O), then G = sum xhat^T dz
  // (O, C), S = sum dz (C) and q = sum rstd mean dz (C) of the sparse chunks (obs_embed_backward),
  // then a dense chunk of the nonzeros input expanded (kObsChunk, O)
  Buffer<float> shard_scratch_[kShards];
  Buffer<int32_t> chunk_rp_[kShards];   // (kObsChunk + 1) a chunk of the nonzeros input, row_ptr rebased
  ObsNonzeros obs_nz_[kShards];
  Buffer<float> obs_fold_;  // g = gamma^T W (C), c = beta^T W + b (C)
  // the obs the cached nonzeros are of (EvalIn::obs_tag; 0 = none), and whether this pass reuses them
  uint64_t obs_tag_ = 0;
  const float* obs_ptr_ = nullptr;
  int32_t obs_batch_ = 0;
  bool reuse_obs_ = false;
  Buffer<float> act_f_;
  Buffer<int32_t> act_i_;
  Buffer<uint8_t> act_u_;
  Acts acts_;
  // what the last evaluate() saw, for backward()
  EvalIn last_;
  bool have_eval_ = false;
  CsrTransposeView gt_;
  // What a shard's chunk passes read: last_ and gt_ (evaluate, backward), or in evaluate_backward a
  // view of them shifted so that each chunk of the shard lands on the same rows of the activations
  // (kept in cache from chunk to chunk) - shard s's chunks at samples [s P, s P + n), P = the most a
  // chunk holds - with its graph and transpose renumbered into per-shard arrays.
  struct PassIn {
    EvalIn in;
    CsrTransposeView gt;
  };
  PassIn pass_[kShards];
  int32_t chunk_samples_ = 0;           // P
  struct ShiftedGraph {
    Buffer<int32_t> rp, col, trp, tcol, perm;  // (2 P A + 1), (2 P A A) each
  };
  ShiftedGraph shifted_[kShards];
  bool can_shift_ = false;              // max_batch >= 2 P: room for both shards' chunk rows
  bool il_ = false;                     // H = 4, D = 16: the update's attention in the interleaved order
  bool il_on_ = false;                  // this pass runs it (evaluate and backward; act() does not)
  Buffer<float> il_params_;             // (modules, 4 C C + 3 C) permuted q, k, v (W, b) and proj W
  Buffer<float> il_grads_[kShards];     // the same per shard
  std::vector<AttentionW> il_w_, il_g_[kShards];  // views; proj.b is the natural one's
  bool bf16_ = false;                   // update_precision == "bf16"
  bool bf16_on_ = false;                // this pass runs the eligible layers in bf16 (act() does not)
  struct Bf16Layer {
    const float* W;  // (in, out) the fp32 weights it is packed from
    int32_t in, out;
    uint32_t *Wp, *Wtp;  // into bf16_arena_
  };
  std::vector<Bf16Layer> bf16_layers_;
  Buffer<uint32_t> bf16_arena_;         // every layer's Wp then Wtp, sized at construction
};

MatPolicy::MatPolicy(const ModelConfig& cfg, int32_t max_batch, ThreadPool* pool)
    : cfg_(cfg), max_batch_(max_batch), pool_(pool) {
  validate_config(cfg_);
  if (max_batch < 1 || max_batch > (1 << 24))
    throw_config_error("max_batch", std::to_string(max_batch), "an integer in [1, 16777216]");
  A_ = cfg.n_agents, O_ = cfg.obs_dim, K_ = cfg.action_dim, C_ = cfg.n_embd, H_ = cfg.n_head;
  gat_ = cfg.kind == "mat-gat";
  F_ = gat_head_dim(cfg);
  gat_heads_ = cfg.gat_heads == "mean" ? GatHeads::Mean : GatHeads::Concat;
  const size_t P = param_count(cfg_);
  params_.resize(P);
  grads_.resize(P);
  w_ = bind_weights(cfg_, params_.data(), &tensors_);
  init_params(cfg_, params_.data());
  obs_fold_.resize(2 * static_cast<size_t>(C_));
  for (int s = 0; s < kShards; ++s) {
    shard_grads_[s].resize(P);
    sw_[s] = bind_weights(cfg_, shard_grads_[s].data());
    shard_dstd_[s].resize(static_cast<size_t>(K_));
    shard_scratch_[s].resize(2 * obs_chunk_floats() + static_cast<size_t>(O_) * C_ + 2 * static_cast<size_t>(C_));
    chunk_rp_[s].resize(static_cast<size_t>(kObsChunk) + 1);
    obs_nz_[s].reserve(static_cast<I64>(max_batch_) * A_, O_, A_);
  }
  const ActsSize sz = carve_acts(cfg_, max_batch_, nullptr, nullptr, nullptr, nullptr);
  act_f_.resize(sz.floats);
  act_i_.resize(sz.ints);
  act_u_.resize(sz.bytes_u8);
  carve_acts(cfg_, max_batch_, act_f_.data(), act_i_.data(), act_u_.data(), &acts_);
  chunk_samples_ = std::max<int32_t>(1, kChunkRows / A_);
  can_shift_ = max_batch_ >= kShards * chunk_samples_;
  if (can_shift_ && gat_)
    for (ShiftedGraph& sg : shifted_) {
      const size_t rows = static_cast<size_t>(kShards) * chunk_samples_ * A_, edges = rows * A_;
      sg.rp.resize(rows + 1), sg.trp.resize(rows + 1), sg.col.resize(edges), sg.tcol.resize(edges);
      sg.perm.resize(edges);
    }
  il_ = use_interleaved_attention(H_, C_);
  if (il_) bind_interleaved();
  bf16_ = cfg.update_precision == "bf16";
  if (bf16_) bind_bf16();
}

// Points the Wp / Wtp of every eligible layer the update's passes run (the interleaved copies of
// the attention projections when il_) into one arena; pack_bf16 fills it per pass.
void MatPolicy::bind_bf16() {
  // every layer the passes run: its fp32 W, its shape and the view's packed pointers to set
  struct Bind {
    const float* W;
    int32_t in, out;
    const uint32_t **Wp, **Wtp;
  };
  std::vector<Bind> binds;
  const auto layer = [&](LinearW& l) { binds.push_back({l.W, l.in, l.out, &l.Wp, &l.Wtp}); };
  const auto attention = [&](AttentionW& natural, int m) {
    AttentionW& a = il_ ? il_w_[m] : natural;
    for (LinearW* l : {&a.q, &a.k, &a.v, &a.proj}) layer(*l);
  };
  for (int l = 0; l < cfg_.n_block; ++l) {
    if (!gat_) attention(w_.enc[l].attn, enc_attn(l));
    layer(w_.enc[l].fc1), layer(w_.enc[l].fc2);
  }
  layer(w_.vhead_fc1), layer(w_.vhead_fc2);
  if (!cfg_.discrete) layer(w_.act_emb);  // discrete: a row lookup, no product
  for (int l = 0; l < cfg_.n_block; ++l) {
    attention(w_.dec[l].self_attn, dec_attn(l, false));
    attention(w_.dec[l].cross_attn, dec_attn(l, true));
    layer(w_.dec[l].fc1), layer(w_.dec[l].fc2);
  }
  layer(w_.phead_fc1), layer(w_.phead_fc2);
  if (gat_)
    for (int l = 0; l < cfg_.n_block; ++l) {
      GatW& g = w_.enc[l].gat;
      binds.push_back({g.W, C_, H_ * F_, &g.Wp, &g.Wtp});
    }
  std::erase_if(binds, [](const Bind& b) { return !bf16_eligible(b.in, b.out); });
  size_t words = 0;
  for (const Bind& b : binds)
    words += static_cast<size_t>(linear_bf16_packed_words(b.in, b.out) + linear_bf16_packed_t_words(b.in, b.out));
  bf16_arena_.resize(words);
  uint32_t* p = bf16_arena_.data();
  for (const Bind& b : binds) {
    uint32_t* wp = p;
    p += linear_bf16_packed_words(b.in, b.out);
    uint32_t* wtp = p;
    p += linear_bf16_packed_t_words(b.in, b.out);
    *b.Wp = wp, *b.Wtp = wtp;
    bf16_layers_.push_back({b.W, b.in, b.out, wp, wtp});
  }
}

// Packs every bf16 layer from the current weights (they change every minibatch): once per
// evaluate pass, layers split over the pool (~1.4 us a 64 x 64 layer).
void MatPolicy::pack_bf16() {
  const auto run = [&](int, int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      const Bf16Layer& l = bf16_layers_[static_cast<size_t>(i)];
      linear_bf16_pack(l.Wp, l.W, l.in, l.out);
      linear_bf16_pack_t(l.Wtp, l.W, l.in, l.out);
    }
  };
  const auto n = static_cast<int64_t>(bf16_layers_.size());
  if (pool_) pool_->parallel_for(n, run);
  else run(0, 0, n);
}

AttentionW& MatPolicy::attention_module(Weights& w, int m) const {
  const int enc = gat_ ? 0 : cfg_.n_block;
  if (m < enc) return w.enc[m].attn;
  return (m - enc) % 2 ? w.dec[(m - enc) / 2].cross_attn : w.dec[(m - enc) / 2].self_attn;
}

// views of each module's permuted copy: q, k, v (W (C, C), b (C)) then proj's W (C, C)
void MatPolicy::bind_interleaved() {
  const int M = attention_modules();
  const size_t per = 4 * static_cast<size_t>(C_) * C_ + 3 * static_cast<size_t>(C_);
  const auto bind = [&](float* base, Weights& natural, std::vector<AttentionW>& views) {
    views.resize(M);
    for (int m = 0; m < M; ++m) {
      float* p = base + m * per;
      const AttentionW& nat = attention_module(natural, m);
      AttentionW& v = views[m];
      for (LinearW* l : {&v.q, &v.k, &v.v}) {
        l->in = C_, l->out = C_, l->W = p, l->b = p + static_cast<size_t>(C_) * C_;
        p += static_cast<size_t>(C_) * C_ + C_;
      }
      v.proj = nat.proj;  // its bias is not permuted
      v.proj.W = p;
    }
  };
  il_params_.resize(M * per);
  bind(il_params_.data(), w_, il_w_);
  for (int s = 0; s < kShards; ++s) {
    il_grads_[s].resize(M * per);
    bind(il_grads_[s].data(), sw_[s], il_g_[s]);
  }
}

void MatPolicy::refresh_interleaved() {
  for (int m = 0; m < attention_modules(); ++m) {
    const AttentionW& nat = attention_module(w_, m);
    AttentionW& il = il_w_[m];
    for (auto [d, s] : {std::pair{&il.q, &nat.q}, std::pair{&il.k, &nat.k}, std::pair{&il.v, &nat.v}}) {
      il_permute_cols(d->W, s->W, C_, C_);
      il_permute_cols(d->b, s->b, 1, C_);
    }
    il_permute_rows(il.proj.W, nat.proj.W, C_, C_);
  }
}

void MatPolicy::fold_interleaved_grads(int shard) {
  for (int m = 0; m < attention_modules(); ++m) {
    AttentionW& nat = attention_module(sw_[shard], m);
    const AttentionW& il = il_g_[shard][m];
    for (auto [d, s] : {std::pair{&nat.q, &il.q}, std::pair{&nat.k, &il.k}, std::pair{&nat.v, &il.v}}) {
      il_unpermute_cols_add(d->W, s->W, C_, C_);
      il_unpermute_cols_add(d->b, s->b, 1, C_);
    }
    il_unpermute_rows_add(nat.proj.W, il.proj.W, C_, C_);
  }
}

void MatPolicy::attn_forward(float* out, float* att, const float* q, const float* k, const float* v, int32_t B,
                             bool causal, int32_t s0, int32_t s1) const {
  if (il_on_) attention_forward_il(out, att, q, k, v, B, A_, causal, s0, s1);
  else attention_forward(out, att, q, k, v, B, A_, H_, C_ / H_, causal, s0, s1);
}
void MatPolicy::attn_backward(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                              const float* k, const float* v, int32_t B, bool causal, int32_t s0, int32_t s1) const {
  if (il_on_) attention_backward_il(dq, dk, dv, dout, att, q, k, v, B, A_, causal, s0, s1, Dx::Set);
  else attention_backward(dq, dk, dv, dout, att, q, k, v, B, A_, H_, C_ / H_, causal, s0, s1, Dx::Set);
}

template <typename F>
void MatPolicy::for_shards(int32_t B, F&& fn) {
  auto run = [&](int, int64_t b, int64_t e) {
    for (int64_t s = b; s < e; ++s) {
      const auto [s0, s1] = static_chunk(B, kShards, static_cast<int>(s));
      if (s0 < s1) fn(static_cast<int>(s), static_cast<int32_t>(s0), static_cast<int32_t>(s1));
    }
  };
  if (pool_) pool_->parallel_for(kShards, run);
  else run(0, 0, kShards);
}

void MatPolicy::check_inputs(int32_t B, bool has_obs, const CsrView& g) const {
  if (B < 1 || B > max_batch_)
    throw Error(cat("policy: batch ", B, " outside [1, max_batch = ", max_batch_, "]"));
  if (!has_obs) throw Error("policy: obs is null");
  if (!gat_) return;
  const int32_t N = B * A_;
  if (g.n_rows != N || !g.row_ptr || !g.col_idx)
    throw Error(cat("policy: mat-gat needs the agent graph over B*A = ", N, " nodes, got ", g.n_rows, " rows"));
  // The shards rely on the graph being block-diagonal per sample (DESIGN.md "Graph").
  for (int32_t r = 0; r < N; ++r) {
    const int32_t lo = r / A_ * A_, hi = lo + A_;
    for (int32_t e = g.row_ptr[r]; e < g.row_ptr[r + 1]; ++e)
      if (g.col_idx[e] < lo || g.col_idx[e] >= hi)
        throw Error(cat("policy: graph row ", r, " has neighbour ", g.col_idx[e], " outside its sample's nodes [", lo,
                        ", ", hi, ")"));
  }
}

void MatPolicy::check_obs_rows(const EvalIn& in) const {
  const SparseRows& r = in.obs_rows;
  if (!r.row_ptr) return;
  if (in.obs) throw Error("policy: EvalIn holds both obs and obs_rows (exactly one)");
  if (r.n != in.batch * A_ || r.K != O_ || !r.col || !r.val)
    throw Error(cat("policy: obs_rows of ", r.n, " rows of ", r.K, ", expected B*A = ", in.batch * A_, " of O = ", O_));
}

// ---- encoder --------------------------------------------------------------------------------

// The folded obs vectors of kernels/sparse_rows.h from the current parameters: g = gamma W and
// c = beta W + b, each a one-row linear layer. Once per evaluate() / act().
void MatPolicy::fold_obs_weights() {
  float* gc = obs_fold_.data();  // (2, C)
  linear_forward(gc, w_.obs_ln.g, w_.obs_fc.W, nullptr, 1, O_, C_, 0, 1);
  linear_forward(gc + C_, w_.obs_ln.b, w_.obs_fc.W, w_.obs_fc.b, 1, O_, C_, 0, 1);
}

void MatPolicy::begin_obs(uint64_t tag, const float* obs, int32_t B) {
  reuse_obs_ = tag != 0 && tag == obs_tag_ && obs == obs_ptr_ && B == obs_batch_;
  for (ObsNonzeros& nz : obs_nz_) {
    if (!reuse_obs_) nz.clear();
    nz.fwd_cursor = 0;
  }
  obs_tag_ = tag, obs_ptr_ = obs, obs_batch_ = B;
}

ObsChunk MatPolicy::obs_chunk(int shard, const ObsIn& obs, int32_t c0, int32_t n, bool backward) {
  if (obs.nonzeros()) return rows_chunk(shard, obs.rows, c0, n);
  ObsChunk out;
  out.dense = obs.dense + static_cast<I64>(c0) * O_;  // (n, O)
  ObsNonzeros& nz = obs_nz_[shard];
  if (backward || reuse_obs_) {
    out.x = nz.next(backward ? nz.bwd_cursor : nz.fwd_cursor, n, O_, &out.sparse);
    return out;
  }
  const ObsNonzeros::Slot x = nz.open(n, O_);  // compressed in place into the shard's cache
  // The decision is obs_rows_sparse's either way; a count of the first rows picks the cheaper
  // order: compress at once, stopping at the first row past the caps (sparse-looking obs), or
  // count the whole chunk first (dense-looking obs, which then cost one read)
  const float* x0 = out.dense;
  const ObsSparseCaps caps = obs_sparse_caps(n, O_);
  const int32_t probe = std::min<int32_t>(n, 8);
  int32_t widest = 0;
  const int64_t head = count_nonzeros(x0, probe, O_, &widest);
  if (widest > caps.max_row) {
    out.sparse = false;
  } else if (4 * head <= static_cast<I64>(probe) * O_) {
    out.sparse = compress_rows(x.row_ptr, x.col, x.val, x0, n, O_, caps.max_nnz, caps.max_row) >= 0;
  } else {
    const int64_t nnz = count_nonzeros(x0, n, O_, &widest);
    out.sparse = obs_rows_sparse(nnz, n, widest, O_);
    if (out.sparse) compress_rows(x.row_ptr, x.col, x.val, x0, n, O_);
  }
  nz.commit(n, out.sparse);
  out.x = SparseRows{x.row_ptr, x.col, x.val, n, O_};
  return out;
}

// Rows [c0, c0 + n) of the caller's nonzeros, read in place: row_ptr rebased into the shard's
// chunk_rp_, and the rule obs_rows_sparse's on the counts the dense form's compression finds (the
// same entries), so each chunk takes the path it takes from dense rows. A dense chunk is expanded
// into the shard's scratch (the forward's and the backward's calls each expand it).
ObsChunk MatPolicy::rows_chunk(int shard, const SparseRows& rows, int32_t c0, int32_t n) {
  const int32_t* rp = rows.row_ptr + c0;  // (n + 1)
  int32_t* local = chunk_rp_[shard].data();
  int32_t widest = 0;
  local[0] = 0;
  for (int32_t r = 0; r < n; ++r) {
    local[r + 1] = rp[r + 1] - rp[0];
    widest = std::max(widest, rp[r + 1] - rp[r]);
  }
  ObsChunk out;
  out.x = SparseRows{local, rows.col + rp[0], rows.val + rp[0], n, O_};
  out.sparse = obs_rows_sparse(local[n], n, widest, O_);
  if (out.sparse) return out;
  float* d = expanded_rows(shard);  // (n, O)
  expand_rows(d, out.x);
  out.dense = d;
  return out;
}

// z = LN(obs) W + b per chunk of rows: from the nonzeros through the folded weights when the
// chunk is sparse enough (obs_chunk), else LN into the scratch then the dense linear layer.
void MatPolicy::obs_embed_forward(const ObsIn& obs, int shard, int32_t r0, int32_t r1) {
  float* ln_out = shard_scratch_[shard].data();  // (kObsChunk, O)
  const float* gc = obs_fold_.data();  // g (C), c (C)
  for (int32_t c0 = r0; c0 < r1; c0 += kObsChunk) {
    const int32_t n = std::min(kObsChunk, r1 - c0);
    float* mean = acts_.obs_ln.mean + c0;
    float* rstd = acts_.obs_ln.rstd + c0;
    float* z = acts_.obs_fc + static_cast<I64>(c0) * C_;  // (n, C)
    const ObsChunk x = obs_chunk(shard, obs, c0, n, /*backward=*/false);
    if (x.sparse) {
      sparse_rows_ln_stats(mean, rstd, x.x);
      sparse_rows_ln_linear_forward(z, x.x, mean, rstd, w_.obs_ln.g, w_.obs_fc.W, gc, gc + C_, C_);
      continue;
    }
    layernorm_forward(ln_out, mean, rstd, x.dense, w_.obs_ln.g, w_.obs_ln.b, n, O_, 0, n);
    linear_forward(z, ln_out, w_.obs_fc.W, w_.obs_fc.b, n, O_, C_, 0, n);
  }
}

void MatPolicy::mix_forward(int l, int32_t B, const float* x, const CsrView& g, int32_t s0, int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  EncoderBlockActs& a = acts_.enc[l];
  const EncoderBlockW& w = w_.enc[l];
  if (gat_) {
    // gat_project_forward's two halves, the projection by lin (bf16 in a bf16 update pass)
    lin(a.wh, x, gat_linear(w.gat), N, r0, r1);
    gat_project_scores(a.s_l, a.s_r, a.wh, w.gat.a_l, w.gat.a_r, H_, F_, r0, r1);
    gat_aggregate_forward(a.r1, a.alpha, a.wh, a.s_l, a.s_r, g, H_, F_, gat_heads_, r0, r1);
    return;
  }
  const AttentionW& aw = attn_w(w.attn, enc_attn(l));
  lin(a.q, x, aw.q, N, r0, r1);
  lin(a.k, x, aw.k, N, r0, r1);
  lin(a.v, x, aw.v, N, r0, r1);
  attn_forward(a.y, a.att, a.q, a.k, a.v, B, /*causal=*/false, s0, s1);
  lin(a.r1, a.y, aw.proj, N, r0, r1);
}

void MatPolicy::encoder_forward(int32_t B, const ObsIn& obs, const CsrView& g, int shard, int32_t s0, int32_t s1,
                                bool train) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  Acts& a = acts_;
  const auto act_gelu = [&](float* y, float* x) { train ? gelu_train(y, x, C_, r0, r1) : gelu(y, x, C_, r0, r1); };
  // obs embedding: LN -> Linear -> GELU, then the encoder's LN
  obs_embed_forward(obs, shard, r0, r1);
  act_gelu(a.emb, a.obs_fc);
  ln(a.x0, a.enc_ln, a.emb, w_.enc_ln, N, r0, r1);
  // encoder blocks: x = LN(x + Mix(x)); x = LN(x + MLP(x))
  const float* x = a.x0;
  for (int l = 0; l < cfg_.n_block; ++l) {
    EncoderBlockActs& b = a.enc[l];
    const EncoderBlockW& w = w_.enc[l];
    mix_forward(l, B, x, g, s0, s1);
    add_rows(b.r1, x, C_, r0, r1);
    ln(b.x1, b.ln1, b.r1, w.ln1, N, r0, r1);
    lin(b.f1, b.x1, w.fc1, N, r0, r1);
    act_gelu(b.g1, b.f1);
    lin(b.r2, b.g1, w.fc2, N, r0, r1);
    add_rows(b.r2, b.x1, C_, r0, r1);
    ln(b.x2, b.ln2, b.r2, w.ln2, N, r0, r1);
    x = b.x2;
  }
  // value head: Linear -> GELU -> LN -> Linear(C -> 1)
  lin(a.vh1, x, w_.vhead_fc1, N, r0, r1);
  act_gelu(a.vg, a.vh1);
  ln(a.vln, a.vhead_ln, a.vg, w_.vhead_ln, N, r0, r1);
  lin(a.value, a.vln, w_.vhead_fc2, N, r0, r1);
}

// ---- decoder (teacher-forced) -----------------------------------------------------------------

// MAT's shifted actions (mat-facts.md §1): token 0 = start, token i = action of agent i-1.
void MatPolicy::shift_actions(const int32_t* actions, const float* actions_cont, int32_t s0, int32_t s1) {
  for (int32_t b = s0; b < s1; ++b) {
    const I64 row0 = static_cast<I64>(b) * A_;
    if (cfg_.discrete) {
      acts_.tokens[row0] = 0;
      for (int32_t i = 1; i < A_; ++i) acts_.tokens[row0 + i] = 1 + actions[row0 + i - 1];
    } else {
      std::memset(acts_.shifted + row0 * K_, 0, sizeof(float) * K_);
      if (A_ > 1) std::memcpy(acts_.shifted + (row0 + 1) * K_, actions_cont + row0 * K_, sizeof(float) * (A_ - 1) * K_);
    }
  }
}

void MatPolicy::decoder_forward(int32_t B, int32_t s0, int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  Acts& a = acts_;
  // action embedding: one-hot (K+1) x W without bias = a row of W; continuous: Linear
  if (cfg_.discrete) {
    for (int32_t r = r0; r < r1; ++r)
      std::memcpy(a.ae + static_cast<I64>(r) * C_, w_.act_emb.W + static_cast<I64>(a.tokens[r]) * C_, sizeof(float) * C_);
  } else {
    lin(a.ae, a.shifted, w_.act_emb, N, r0, r1);
  }
  gelu_train(a.ag, a.ae, C_, r0, r1);
  ln(a.d0, a.dec_ln, a.ag, w_.dec_ln, N, r0, r1);
  // decoder blocks
  const float* x = a.d0;
  for (int l = 0; l < cfg_.n_block; ++l) {
    DecoderBlockActs& b = a.dec[l];
    const DecoderBlockW& w = w_.dec[l];
    // x1 = LN(x + CausalSelfAttn(x))
    const AttentionW& sa = attn_w(w.self_attn, dec_attn(l, false));
    lin(b.sq, x, sa.q, N, r0, r1);
    lin(b.sk, x, sa.k, N, r0, r1);
    lin(b.sv, x, sa.v, N, r0, r1);
    attn_forward(b.sy, b.satt, b.sq, b.sk, b.sv, B, /*causal=*/true, s0, s1);
    lin(b.r1, b.sy, sa.proj, N, r0, r1);
    add_rows(b.r1, x, C_, r0, r1);
    ln(b.x1, b.ln1, b.r1, w.ln1, N, r0, r1);
    // x2 = LN(rep + CausalAttn(q = rep, k = v = x1))
    const AttentionW& ca = attn_w(w.cross_attn, dec_attn(l, true));
    lin(b.cq, rep(), ca.q, N, r0, r1);
    lin(b.ck, b.x1, ca.k, N, r0, r1);
    lin(b.cv, b.x1, ca.v, N, r0, r1);
    attn_forward(b.cy, b.catt, b.cq, b.ck, b.cv, B, /*causal=*/true, s0, s1);
    lin(b.r2, b.cy, ca.proj, N, r0, r1);
    add_rows(b.r2, rep(), C_, r0, r1);
    ln(b.x2, b.ln2, b.r2, w.ln2, N, r0, r1);
    // x3 = LN(x2 + MLP(x2))
    lin(b.f1, b.x2, w.fc1, N, r0, r1);
    gelu_train(b.g1, b.f1, C_, r0, r1);
    lin(b.r3, b.g1, w.fc2, N, r0, r1);
    add_rows(b.r3, b.x2, C_, r0, r1);
    ln(b.x3, b.ln3, b.r3, w.ln3, N, r0, r1);
    x = b.x3;
  }
  // policy head: Linear -> GELU -> LN -> Linear(C -> K)
  lin(a.ph1, x, w_.phead_fc1, N, r0, r1);
  gelu_train(a.pg, a.ph1, C_, r0, r1);
  ln(a.pln, a.phead_ln, a.pg, w_.phead_ln, N, r0, r1);
  lin(a.logits, a.pln, w_.phead_fc2, N, r0, r1);
}

void MatPolicy::distribution_forward(int32_t B, const uint8_t* avail, const int32_t* actions,
                                     const float* actions_cont, int32_t s0, int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  if (cfg_.discrete)
    categorical_forward(acts_.logp, acts_.entropy, acts_.lse, acts_.logits, avail, actions, N, K_, r0, r1);
  else
    gaussian_forward(acts_.logp, acts_.entropy, actions_cont, acts_.logits, acts_.std, N, K_, r0, r1);
}

void MatPolicy::build_transpose(const CsrView& g, int32_t N) {
  CsrOut out;
  out.n_rows = N;
  out.capacity = N * A_;
  out.row_ptr = acts_.gt_row_ptr;
  out.col_idx = acts_.gt_col;
  csr_transpose(out, acts_.gt_perm, g, N);
  gt_ = CsrTransposeView{out.view(), acts_.gt_perm};
}

void MatPolicy::begin_evaluate(const EvalIn& in) {
  const int32_t B = in.batch;
  check_inputs(B, in.obs || in.obs_rows.row_ptr, in.graph);
  check_obs_rows(in);
  if (cfg_.discrete ? !in.actions : !in.actions_cont) throw Error("policy: evaluate needs the actions taken");
  if (!cfg_.discrete)
    for (int32_t k = 0; k < K_; ++k) acts_.std[k] = 0.5f * sigmoid(w_.log_std[k]);
  if (gat_) build_transpose(in.graph, B * A_);
  fold_obs_weights();
  il_on_ = il_;
  if (il_on_) refresh_interleaved();
  bf16_on_ = bf16_;
  if (bf16_on_) pack_bf16();  // after the interleaved copies it packs from
  begin_obs(in.obs ? in.obs_tag : 0, in.obs, B);  // the nonzeros input needs no cache
  last_ = in;
  for (PassIn& p : pass_) p = {last_, gt_};
}

void MatPolicy::forward_chunk(int shard, int32_t c0, int32_t c1) {
  const EvalIn& in = pass_[shard].in;
  encoder_forward(in.batch, obs_of(in), in.graph, shard, c0, c1, /*train=*/true);
  shift_actions(in.actions, in.actions_cont, c0, c1);
  decoder_forward(in.batch, c0, c1);
  distribution_forward(in.batch, in.avail, in.actions, in.actions_cont, c0, c1);
}

void MatPolicy::copy_outputs(const EvalOut& out, int32_t c0, int32_t c1) const {
  const size_t per = cfg_.discrete ? 1 : static_cast<size_t>(K_);
  const size_t e0 = static_cast<size_t>(c0) * A_, n = static_cast<size_t>(c1 - c0) * A_;  // agent entries
  if (out.logp) std::memcpy(out.logp + e0 * per, acts_.logp + e0 * per, sizeof(float) * n * per);
  if (out.entropy) std::memcpy(out.entropy + e0 * per, acts_.entropy + e0 * per, sizeof(float) * n * per);
  if (out.value) std::memcpy(out.value + e0, acts_.value + e0, sizeof(float) * n);
}

void MatPolicy::evaluate(const EvalIn& in, const EvalOut& out) {
  begin_evaluate(in);
  for_shards(in.batch, [&](int shard, int32_t s0, int32_t s1) {
    for_chunks(A_, s0, s1, [&](int32_t c0, int32_t c1) { forward_chunk(shard, c0, c1); });
  });
  copy_outputs(out, 0, in.batch);
  have_eval_ = true;
}

// ---- backward ----------------------------------------------------------------------------------

void MatPolicy::decoder_backward(int shard, int32_t B, const float* dlogp, const float* dentropy, int32_t s0,
                                 int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  Acts& a = acts_;
  GradActs& g = a.grad;
  Weights& gw = sw_[shard];
  // distribution -> dlogits
  if (cfg_.discrete) {
    const EvalIn& in = pass_[shard].in;
    categorical_backward(g.logits, dlogp, dentropy, a.logits, a.lse, in.avail, a.entropy, in.actions, N, K_, r0,
                         r1, Dx::Set);
  } else {
    zero_rows(g.logits, K_, r0, r1);
    float* dstd = shard_dstd_[shard].data();
    std::fill(dstd, dstd + K_, 0.0f);
    gaussian_backward(g.logits, dstd, dlogp, dentropy, pass_[shard].in.actions_cont, a.logits, a.std, N, K_, r0, r1);
    // std = 0.5 sigmoid(theta): dtheta = dstd * 0.5 s (1 - s)
    for (int32_t k = 0; k < K_; ++k) {
      const float s = sigmoid(w_.log_std[k]);
      gw.log_std[k] += dstd[k] * 0.5f * s * (1.0f - s);
    }
  }
  // policy head
  lin_back(g.res, gw.phead_fc2, g.logits, a.pln, w_.phead_fc2, N, r0, r1, Dx::Set);
  ln_back(g.y, gw.phead_ln, g.res, a.pg, a.phead_ln, w_.phead_ln, N, r0, r1, Dx::Set);
  gelu_back(g.q, g.y, a.ph1, C_, r0, r1, Dx::Set);
  const float* xlast = a.dec.back().x3;
  lin_back(g.stream, gw.phead_fc1, g.q, xlast, w_.phead_fc1, N, r0, r1, Dx::Set);
  // decoder blocks in reverse; g.stream = d(block output)
  for (int l = cfg_.n_block - 1; l >= 0; --l) {
    DecoderBlockActs& b = a.dec[l];
    const DecoderBlockW& w = w_.dec[l];
    DecoderBlockW& gb = gw.dec[l];
    const float* x = l == 0 ? a.d0 : a.dec[l - 1].x3;
    // x3 = LN3(x2 + MLP(x2)); g.res = d(r3), then d(x2) = d(r3) + the MLP's dx added onto it
    // (the residual gradients take turns in g.res and g.stream instead of being copied)
    ln_back(g.res, gb.ln3, g.stream, b.r3, b.ln3, w.ln3, N, r0, r1, Dx::Set);
    lin_back(g.y, gb.fc2, g.res, b.g1, w.fc2, N, r0, r1, Dx::Set);
    gelu_back(g.q, g.y, b.f1, C_, r0, r1, Dx::Set);
    lin_back(g.res, gb.fc1, g.q, b.x2, w.fc1, N, r0, r1);
    // x2 = LN2(rep + CrossAttn(q = rep, k = v = x1)); g.stream = d(r2), g.res = d(x1)
    ln_back(g.stream, gb.ln2, g.res, b.r2, b.ln2, w.ln2, N, r0, r1, Dx::Set);
    add_rows(g.rep, g.stream, C_, r0, r1);
    const int cm = dec_attn(l, true);
    const AttentionW &ca = attn_w(w.cross_attn, cm), &cg = attn_g(shard, gb.cross_attn, cm);
    lin_back(g.y, cg.proj, g.stream, b.cy, ca.proj, N, r0, r1, Dx::Set);
    attn_backward(g.q, g.k, g.v, g.y, b.catt, b.cq, b.ck, b.cv, B, /*causal=*/true, s0, s1);
    lin_back(g.rep, cg.q, g.q, rep(), ca.q, N, r0, r1);
    lin_back(g.res, cg.k, g.k, b.x1, ca.k, N, r0, r1, Dx::Set);
    lin_back(g.res, cg.v, g.v, b.x1, ca.v, N, r0, r1);
    // x1 = LN1(x + CausalSelfAttn(x)); g.stream = d(r1), then d(x) with the attention's dx added
    ln_back(g.stream, gb.ln1, g.res, b.r1, b.ln1, w.ln1, N, r0, r1, Dx::Set);
    const int sm = dec_attn(l, false);
    const AttentionW &sa = attn_w(w.self_attn, sm), &sg = attn_g(shard, gb.self_attn, sm);
    lin_back(g.y, sg.proj, g.stream, b.sy, sa.proj, N, r0, r1, Dx::Set);
    attn_backward(g.q, g.k, g.v, g.y, b.satt, b.sq, b.sk, b.sv, B, /*causal=*/true, s0, s1);
    lin_back(g.stream, sg.q, g.q, x, sa.q, N, r0, r1);
    lin_back(g.stream, sg.k, g.k, x, sa.k, N, r0, r1);
    lin_back(g.stream, sg.v, g.v, x, sa.v, N, r0, r1);
  }
  // action embedding: d0 = LN(GELU(emb))
  ln_back(g.res, gw.dec_ln, g.stream, a.ag, a.dec_ln, w_.dec_ln, N, r0, r1, Dx::Set);
  gelu_back(g.y, g.res, a.ae, C_, r0, r1, Dx::Set);
  if (cfg_.discrete) {
    for (int32_t r = r0; r < r1; ++r) {
      float* dw = gw.act_emb.W + static_cast<I64>(a.tokens[r]) * C_;
      const float* dy = g.y + static_cast<I64>(r) * C_;
      for (int32_t c = 0; c < C_; ++c) dw[c] += dy[c];
    }
  } else {
    lin_back(nullptr, gw.act_emb, g.y, a.shifted, w_.act_emb, N, r0, r1);
  }
}

void MatPolicy::value_head_backward(int shard, int32_t B, const float* dvalue, int32_t s0, int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  Acts& a = acts_;
  GradActs& g = a.grad;
  Weights& gw = sw_[shard];
  lin_back(g.res, gw.vhead_fc2, dvalue, a.vln, w_.vhead_fc2, N, r0, r1, Dx::Set);
  ln_back(g.y, gw.vhead_ln, g.res, a.vg, a.vhead_ln, w_.vhead_ln, N, r0, r1, Dx::Set);
  gelu_back(g.q, g.y, a.vh1, C_, r0, r1, Dx::Set);
  lin_back(g.rep, gw.vhead_fc1, g.q, rep(), w_.vhead_fc1, N, r0, r1);
}

void MatPolicy::mix_backward(int shard, int l, int32_t B, const float* x, const float* dout, float* dx, int32_t s0,
                             int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  EncoderBlockActs& a = acts_.enc[l];
  const EncoderBlockW& w = w_.enc[l];
  EncoderBlockW& gb = sw_[shard].enc[l];
  GradActs& g = acts_.grad;
  if (gat_) {
    // one pass per env block (the rows [r0, r1) are whole samples of the block-diagonal graph)
    gat_aggregate_backward(g.y, gb.gat.a_l, gb.gat.a_r, dout, a.alpha, a.wh, a.s_l, a.s_r, w.gat.a_l, w.gat.a_r,
                           pass_[shard].in.graph, pass_[shard].gt, H_, F_, gat_heads_, r0, r1, Dx::Set);
    lin_back(dx, gat_linear(gb.gat), g.y, x, gat_linear(w.gat), N, r0, r1);
    return;
  }
  const AttentionW &aw = attn_w(w.attn, enc_attn(l)), &ag = attn_g(shard, gb.attn, enc_attn(l));
  lin_back(g.y, ag.proj, dout, a.y, aw.proj, N, r0, r1, Dx::Set);
  attn_backward(g.q, g.k, g.v, g.y, a.att, a.q, a.k, a.v, B, /*causal=*/false, s0, s1);
  lin_back(dx, ag.q, g.q, x, aw.q, N, r0, r1);
  lin_back(dx, ag.k, g.k, x, aw.k, N, r0, r1);
  lin_back(dx, ag.v, g.v, x, aw.v, N, r0, r1);
}

void MatPolicy::encoder_backward(int shard, int32_t B, int32_t s0, int32_t s1) {
  const int32_t N = B * A_, r0 = s0 * A_, r1 = s1 * A_;
  Acts& a = acts_;
  GradActs& g = a.grad;
  Weights& gw = sw_[shard];
  // g.rep = d(encoder block output), from the value head and every decoder block
  for (int l = cfg_.n_block - 1; l >= 0; --l) {
    EncoderBlockActs& b = a.enc[l];
    const EncoderBlockW& w = w_.enc[l];
    EncoderBlockW& gb = gw.enc[l];
    const float* x = l == 0 ? a.x0 : a.enc[l - 1].x2;
    // x2 = LN2(x1 + MLP(x1)); g.res = d(r2), then d(x1) with the MLP's dx added onto it
    ln_back(g.res, gb.ln2, g.rep, b.r2, b.ln2, w.ln2, N, r0, r1, Dx::Set);
    lin_back(g.y, gb.fc2, g.res, b.g1, w.fc2, N, r0, r1, Dx::Set);
    gelu_back(g.q, g.y, b.f1, C_, r0, r1, Dx::Set);
    lin_back(g.res, gb.fc1, g.q, b.x1, w.fc1, N, r0, r1);
    // x1 = LN1(x + Mix(x)); g.stream = d(r1), g.rep = d(x) = d(r1) + the mix's dx
    ln_back(g.stream, gb.ln1, g.res, b.r1, b.ln1, w.ln1, N, r0, r1, Dx::Set);
    copy_rows(g.rep, g.stream, C_, r0, r1);
    mix_backward(shard, l, B, x, g.stream, g.rep, s0, s1);
  }
  // x0 = LN(GELU(obs_fc)); g.rep = d(x0)
  ln_back(g.res, gw.enc_ln, g.rep, a.emb, a.enc_ln, w_.enc_ln, N, r0, r1, Dx::Set);
  gelu_back(g.y, g.res, a.obs_fc, C_, r0, r1, Dx::Set);
  obs_embed_backward(shard, g.y, r0, r1);
}

// The obs embedding z = LN(x) W + b with LN(x) = xhat * gamma + beta factors through
// G = sum_r xhat_r^T dz_r (O, C) and S = sum_r dz_r (C):
//   dW = diag(gamma) G + beta S^T,  db = S,  dgamma_o = sum_c W_oc G_oc,  dbeta_o = sum_c W_oc S_c.
// So backward needs no d(LN output) (an (N, O) GEMM) and no LN backward pass. A dense chunk adds
// xhat^T dz with xhat rebuilt from the cached statistics (storing it would cost N x O floats); a
// sparse chunk (obs_chunk) adds sum_r x_r^T (rstd_r dz_r) from the forward's nonzeros of x and
// keeps q = sum_r rstd_r mean_r dz_r, which obs_embed_fold subtracts from every row of G.
void MatPolicy::obs_embed_backward(int shard, const float* dobs_fc, int32_t r0, int32_t r1) {
  float* xhat = shard_scratch_[shard].data();                       // (kObsChunk, O)
  float* G = xhat + obs_chunk_floats();                             // (O, C)
  float* S = G + static_cast<size_t>(O_) * C_;                      // (C)
  float* q = S + C_;                                                // (C)
  for (int32_t c0 = r0; c0 < r1; c0 += kObsChunk) {
    const int32_t n = std::min(kObsChunk, r1 - c0);
    const float* mean = acts_.obs_ln.mean + c0;
    const float* rstd = acts_.obs_ln.rstd + c0;
    const float* dz = dobs_fc + static_cast<I64>(c0) * C_;         // (n, C)
    const ObsChunk xs = obs_chunk(shard, obs_of(pass_[shard].in), c0, n, /*backward=*/true);
    if (xs.sparse) {
      sparse_rows_tmatmul_acc(G, xs.x, rstd, dz, C_);
      for (int32_t r = 0; r < n; ++r) {
        const float* dzr = dz + static_cast<I64>(r) * C_;
        const float sm = rstd[r] * mean[r];
        for (int32_t c = 0; c < C_; ++c) S[c] += dzr[c], q[c] += sm * dzr[c];
      }
      continue;
    }
    const float* x = xs.dense;  // (n, O)
    for (int32_t r = 0; r < n; ++r) {
      const float m = mean[r], s = rstd[r];
      const float* xr = x + static_cast<I64>(r) * O_;
      float* yr = xhat + static_cast<I64>(r) * O_;
      for (int32_t o = 0; o < O_; ++o) yr[o] = (xr[o] - m) * s;
    }
    linear_backward(nullptr, G, S, dz, xhat, w_.obs_fc.W, n, O_, C_, 0, n);
  }
}

// Folds the shard's G, S and q into its obs LN and obs_fc gradients (formula above).
void MatPolicy::obs_embed_fold(int shard) {
  const float* G = shard_scratch_[shard].data() + obs_chunk_floats();  // (O, C)
  const float* S = G + static_cast<size_t>(O_) * C_;                   // (C)
  const float* q = S + C_;                                             // (C)
  Weights& gw = sw_[shard];
  for (int32_t o = 0; o < O_; ++o) {
    const float ga = w_.obs_ln.g[o], be = w_.obs_ln.b[o];
    const float* Wo = w_.obs_fc.W + static_cast<I64>(o) * C_;
    const float* Go = G + static_cast<I64>(o) * C_;
    float* dWo = gw.obs_fc.W + static_cast<I64>(o) * C_;
    float dg = 0.0f, db = 0.0f;
    for (int32_t c = 0; c < C_; ++c) {
      const float Gc = Go[c] - q[c];
      dWo[c] += ga * Gc + be * S[c];
      dg += Wo[c] * Gc;
      db += Wo[c] * S[c];
    }
    gw.obs_ln.g[o] += dg;
    gw.obs_ln.b[o] += db;
  }
  for (int32_t c = 0; c < C_; ++c) gw.obs_fc.b[c] += S[c];
}

void MatPolicy::begin_backward(int shard) {
  shard_grads_[shard].zero();
  if (il_on_) il_grads_[shard].zero();
  float* GS = shard_scratch_[shard].data() + obs_chunk_floats();
  std::fill(GS, GS + static_cast<size_t>(O_) * C_ + 2 * C_, 0.0f);  // G (O, C), S (C), q (C)
  obs_nz_[shard].bwd_cursor = 0;
}

void MatPolicy::backward_chunk(int shard, const float* dlogp, const float* dentropy, const float* dvalue, int32_t c0,
                               int32_t c1) {
  const int32_t B = pass_[shard].in.batch;
  zero_rows(acts_.grad.rep, C_, c0 * A_, c1 * A_);
  decoder_backward(shard, B, dlogp, dentropy, c0, c1);
  if (dvalue) value_head_backward(shard, B, dvalue, c0, c1);
  encoder_backward(shard, B, c0, c1);
}

void MatPolicy::backward(const float* dlogp, const float* dentropy, const float* dvalue) {
  MATGAT_CHECK(have_eval_, "Policy::backward without a preceding evaluate()");
  for_shards(last_.batch, [&](int shard, int32_t s0, int32_t s1) {
    begin_backward(shard);
    for_chunks(A_, s0, s1, [&](int32_t c0, int32_t c1) { backward_chunk(shard, dlogp, dentropy, dvalue, c0, c1); });
    obs_embed_fold(shard);
    if (il_on_) fold_interleaved_grads(shard);
  });
  sum_shard_grads();
}

void MatPolicy::evaluate_backward(const EvalIn& in, const EvalOut& out, const LossGrads& d, ChunkLoss loss) {
  if (!out.logp || !out.entropy || !out.value || !d.dlogp)
    throw Error("policy: evaluate_backward needs logp, entropy and value outputs and dlogp");
  begin_evaluate(in);
  // the activations it leaves are not evaluate()'s layout: no backward() from them (also if it throws)
  have_eval_ = false;
  const size_t per = cfg_.discrete ? 1 : static_cast<size_t>(K_);
  // shift when every chunk of shard s starts at or after sample s P (so the view's pointers stay
  // inside the caller's arrays)
  const bool shift = can_shift_ && in.batch >= kShards * chunk_samples_;
  for_shards(in.batch, [&](int shard, int32_t s0, int32_t s1) {
    begin_backward(shard);
    for_chunks(A_, s0, s1, [&](int32_t c0, int32_t c1) {
      const int32_t v0 = shift ? shard * chunk_samples_ : c0, v1 = v0 + (c1 - c0);  // the rows it runs on
      if (shift) shift_pass(shard, c0, c1);
      forward_chunk(shard, v0, v1);
      const size_t e = static_cast<size_t>(c0 - v0) * A_;  // agent entries from the view's rows to the real ones
      copy_outputs({out.logp + e * per, out.entropy + e * per, out.value + e}, v0, v1);
      loss(c0, c1);
      backward_chunk(shard, d.dlogp + e * per, d.dentropy ? d.dentropy + e * per : nullptr,
                     d.dvalue ? d.dvalue + e : nullptr, v0, v1);
    });
    obs_embed_fold(shard);
    if (il_on_) fold_interleaved_grads(shard);
  });
  sum_shard_grads();
}

void MatPolicy::shift_pass(int shard, int32_t c0, int32_t c1) {
  const int32_t v0 = shard * chunk_samples_, n = c1 - c0;
  const I64 by = static_cast<I64>(c0 - v0) * A_;  // rows (agent entries) the view is shifted by
  const size_t per = cfg_.discrete ? 1 : static_cast<size_t>(K_);
  PassIn& p = pass_[shard];
  p.in = last_;
  if (last_.obs) p.in.obs = last_.obs + by * O_;
  else p.in.obs_rows.row_ptr = last_.obs_rows.row_ptr + by, p.in.obs_rows.n -= static_cast<int32_t>(by);
  if (last_.avail) p.in.avail = last_.avail + by * K_;
  if (last_.actions) p.in.actions = last_.actions + by;
  if (last_.actions_cont) p.in.actions_cont = last_.actions_cont + by * static_cast<I64>(per);
  if (!gat_) return;
  // the chunk's rows of the graph and of its transpose, at rows [v0 A, (v0 + n) A) and edge ids from
  // v0 A A (block-diagonal: the chunk's edges and transposed entries are contiguous, from e0)
  ShiftedGraph& sg = shifted_[shard];
  const CsrView& g = last_.graph;
  const CsrView& t = gt_.view;
  const int32_t r0 = c0 * A_, r1 = c1 * A_, vr0 = v0 * A_, vr1 = vr0 + n * A_;
  const int32_t e0 = g.row_ptr[r0], ne = g.row_ptr[r1] - e0, ve0 = vr0 * A_;
  const int32_t rows_by = r0 - vr0, edges_by = e0 - ve0;
  for (int32_t vr = vr0; vr <= vr1; ++vr) {
    sg.rp[vr] = g.row_ptr[vr + rows_by] - edges_by;
    sg.trp[vr] = t.row_ptr[vr + rows_by] - edges_by;
  }
  for (int32_t ve = ve0; ve < ve0 + ne; ++ve) {
    sg.col[ve] = g.col_idx[ve + edges_by] - rows_by;
    sg.tcol[ve] = t.col_idx[ve + edges_by] - rows_by;
    sg.perm[ve] = gt_.perm[ve + edges_by] - edges_by;
  }
  p.in.graph = CsrView{vr1, ve0 + ne, sg.rp.data(), sg.col.data()};
  p.gt = CsrTransposeView{CsrView{vr1, ve0 + ne, sg.trp.data(), sg.tcol.data()}, sg.perm.data()};
}

// the shard gradients added into grads_, in shard order
void MatPolicy::sum_shard_grads() {
  const int32_t B = last_.batch;
  for (int s = 0; s < kShards; ++s) {
    const auto [s0, s1] = static_chunk(B, kShards, s);
    if (s0 >= s1) continue;
    float* g = grads_.data();
    const float* sg = shard_grads_[s].data();
    for (size_t p = 0; p < grads_.size(); ++p) g[p] += sg[p];
  }
}

// ---- act: the cached autoregressive decoder -----------------------------------------------------

void MatPolicy::decode_agent(int32_t B, int32_t i, const uint8_t* avail, const ActRng& rng, bool deterministic,
                             const ActOut& out, int32_t s0, int32_t s1) {
  const int32_t D = C_ / H_;
  StepActs& s = acts_.step;
  // the shifted token of agent i: start token, or agent i-1's action
  if (cfg_.discrete) {
    for (int32_t b = s0; b < s1; ++b) {
      const int32_t tok = i == 0 ? 0 : 1 + s.prev[b];
      std::memcpy(s.ae + static_cast<I64>(b) * C_, w_.act_emb.W + static_cast<I64>(tok) * C_, sizeof(float) * C_);
    }
  } else {
    if (i == 0) zero_rows(s.act, K_, s0, s1);
    lin(s.ae, s.act, w_.act_emb, B, s0, s1);
  }
  gelu(s.ag, s.ae, C_, s0, s1);
  layernorm_forward(s.x, s.mean, s.rstd, s.ag, w_.dec_ln.g, w_.dec_ln.b, B, C_, s0, s1);
  const LnCache st{s.mean, s.rstd};
  auto scatter = [&](float* cache, const float* rows) {  // rows (B, C) -> cache row (b, i)
    for (int32_t b = s0; b < s1; ++b)
      std::memcpy(cache + (static_cast<I64>(b) * A_ + i) * C_, rows + static_cast<I64>(b) * C_, sizeof(float) * C_);
  };
  auto gather = [&](float* rows, const float* all) {  // all (N, C) row (b, i) -> rows (B, C)
    for (int32_t b = s0; b < s1; ++b)
      std::memcpy(rows + static_cast<I64>(b) * C_, all + (static_cast<I64>(b) * A_ + i) * C_, sizeof(float) * C_);
  };
  gather(s.rep, rep());
  for (int l = 0; l < cfg_.n_block; ++l) {
    DecoderBlockActs& c = acts_.dec[l];
    const DecoderBlockW& w = w_.dec[l];
    // self-attention of token i against the cached tokens 0..i
    lin(s.q, s.x, w.self_attn.q, B, s0, s1);
    lin(s.k, s.x, w.self_attn.k, B, s0, s1);
    lin(s.v, s.x, w.self_attn.v, B, s0, s1);
    scatter(c.sk, s.k);
    scatter(c.sv, s.v);
    attention_decode_step(s.y, s.q, c.sk, c.sv, B, A_, H_, D, i, s0, s1);
    lin(s.r, s.y, w.self_attn.proj, B, s0, s1);
    add_rows(s.r, s.x, C_, s0, s1);
    ln(s.x1, st, s.r, w.ln1, B, s0, s1);
    // cross attention: query = rep_i (projected for all agents after the encoder)
    gather(s.q, c.cq);
    lin(s.k, s.x1, w.cross_attn.k, B, s0, s1);
    lin(s.v, s.x1, w.cross_attn.v, B, s0, s1);
    scatter(c.ck, s.k);
    scatter(c.cv, s.v);
    attention_decode_step(s.y, s.q, c.ck, c.cv, B, A_, H_, D, i, s0, s1);
    lin(s.r, s.y, w.cross_attn.proj, B, s0, s1);
    add_rows(s.r, s.rep, C_, s0, s1);
    ln(s.x2, st, s.r, w.ln2, B, s0, s1);
    // MLP
    lin(s.f, s.x2, w.fc1, B, s0, s1);
    gelu(s.g, s.f, C_, s0, s1);
    lin(s.r, s.g, w.fc2, B, s0, s1);
    add_rows(s.r, s.x2, C_, s0, s1);
    ln(s.x, st, s.r, w.ln3, B, s0, s1);
  }
  // policy head
  lin(s.f, s.x, w_.phead_fc1, B, s0, s1);
  gelu(s.g, s.f, C_, s0, s1);
  ln(s.x1, st, s.g, w_.phead_ln, B, s0, s1);
  lin(s.logits, s.x1, w_.phead_fc2, B, s0, s1);
  sample_agent(B, i, avail, rng, deterministic, out, s0, s1);
}

void MatPolicy::sample_agent(int32_t B, int32_t i, const uint8_t* avail, const ActRng& rng, bool deterministic,
                             const ActOut& out, int32_t s0, int32_t s1) {
  StepActs& s = acts_.step;
  // the draw of env e's agent i at this step: its own Philox stream, counter from (step, i)
  auto rng_of = [&](int32_t b) {
    return Rng(rng.seed, rng_stream(RngDomain::Policy, rng.env_offset + static_cast<uint64_t>(b)),
               (rng.step * static_cast<uint64_t>(A_) + static_cast<uint64_t>(i)) << 8);
  };
  if (cfg_.discrete) {
    const uint8_t* mask = nullptr;
    if (avail) {
      for (int32_t b = s0; b < s1; ++b)
        std::memcpy(s.mask + static_cast<I64>(b) * K_, avail + (static_cast<I64>(b) * A_ + i) * K_, K_);
      mask = s.mask;
    }
    log_softmax_forward(s.logp, s.logits, mask, B, K_, s0, s1);
    for (int32_t b = s0; b < s1; ++b) {
      const float* lp = s.logp + static_cast<I64>(b) * K_;
      const uint8_t* m = mask ? mask + static_cast<I64>(b) * K_ : nullptr;
      int32_t a = -1;
      if (deterministic) {
        for (int32_t k = 0; k < K_; ++k)
          if ((!m || m[k]) && (a < 0 || lp[k] > lp[a])) a = k;
      } else {
        Rng r = rng_of(b);
        const double u = r.uniform_double();
        double cum = 0;
        for (int32_t k = 0; k < K_; ++k) {
          if (m && !m[k]) continue;
          a = k;  // the last available action absorbs rounding at the top of the CDF
          cum += std::exp(static_cast<double>(lp[k]));
          if (u < cum) break;
        }
      }
      MATGAT_CHECK(a >= 0, "agent with no available action (sample ", b, ", agent ", i, ")");
      s.prev[b] = a;
      const I64 row = static_cast<I64>(b) * A_ + i;
      if (out.actions) out.actions[row] = a;
      if (out.logp) out.logp[row] = lp[a];
    }
    return;
  }
  // continuous: a = mean + std * N(0, 1), raw (unclipped) as MAT feeds it to agent i+1
  for (int32_t b = s0; b < s1; ++b) {
    Rng r = rng_of(b);
    const float* mu = s.logits + static_cast<I64>(b) * K_;
    float* a = s.act + static_cast<I64>(b) * K_;
    for (int32_t k = 0; k < K_; ++k)
      a[k] = deterministic ? mu[k] : mu[k] + acts_.std[k] * static_cast<float>(r.normal());
  }
  gaussian_forward(s.logp, s.ent, s.act, s.logits, acts_.std, B, K_, s0, s1);
  for (int32_t b = s0; b < s1; ++b) {
    const I64 row = static_cast<I64>(b) * A_ + i;
    if (out.actions_cont) std::memcpy(out.actions_cont + row * K_, s.act + static_cast<I64>(b) * K_, sizeof(float) * K_);
    if (out.logp) std::memcpy(out.logp + row * K_, s.logp + static_cast<I64>(b) * K_, sizeof(float) * K_);
  }
}

void MatPolicy::act(int32_t B, const float* obs, const uint8_t* avail, CsrView graph, const ActRng& rng,
                    bool deterministic, const ActOut& out) {
  check_inputs(B, obs != nullptr, graph);
  if (cfg_.discrete ? !out.actions : !out.actions_cont) throw Error("policy: act needs an actions output");
  if (!cfg_.discrete)
    for (int32_t k = 0; k < K_; ++k) acts_.std[k] = 0.5f * sigmoid(w_.log_std[k]);
  have_eval_ = false;  // act() reuses evaluate()'s caches
  fold_obs_weights();
  il_on_ = false;  // its calls are short: re-permuting the projections would cost more than it saves
  bf16_on_ = false;  // fp32 always: it gives PPO's old log-probs
  begin_obs(0, obs, B);
  for_shards(B, [&](int shard, int32_t s0, int32_t s1) {
    const int32_t N = B * A_;
    for_chunks(A_, s0, s1, [&](int32_t c0, int32_t c1) {
      encoder_forward(B, ObsIn{obs, {}}, graph, shard, c0, c1, /*train=*/false);
      for (int l = 0; l < cfg_.n_block; ++l)
        lin(acts_.dec[l].cq, rep(), w_.dec[l].cross_attn.q, N, c0 * A_, c1 * A_);
    });
    for (int32_t i = 0; i < A_; ++i) decode_agent(B, i, avail, rng, deterministic, out, s0, s1);
  });
  if (out.value) std::memcpy(out.value, acts_.value, sizeof(float) * static_cast<size_t>(B) * A_);
}

}  // namespace

std::unique_ptr<Policy> make_policy_impl(const ModelConfig& cfg, int32_t max_batch, ThreadPool* pool) {
  return std::make_unique<MatPolicy>(cfg, max_batch, pool);
}

}  // namespace matgat::model

namespace matgat {

std::unique_ptr<Policy> make_policy(const ModelConfig& cfg, int32_t max_batch, ThreadPool* pool) {
  return model::make_policy_impl(cfg, max_batch, pool);
}

}  // namespace matgat
