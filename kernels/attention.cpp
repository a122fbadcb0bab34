// Multi-head attention: on AVX-512 machines the register-tile path of attention_avx512.cpp (L, D <=
// 64); on AVX2 the register tiles of attention_avx2.cpp when heads are whole 8-lane vectors (D % 8
// == 0, H <= 4, C <= 64: the model's shapes); otherwise Eigen products on strided per-head views
// (q/k/v rows of width C, head h = columns [h·D, (h+1)·D)), the row softmax with AVX2 exp. Sequences up to kMaxFastL
// (agents per env) use a stack tile for the L x L score gradient; longer ones, and
// MATGAT_SIMD=scalar, take the reference loops. The decode step (O(i·C) per call, the cost
// bound) is attention_decode_avx512.cpp's two-pass kernel on AVX-512 for L, D <= 64; on AVX2
// attention_avx2.cpp's (sample, head) units in lockstep when D is whole 8-lane vectors, else
// (D = 7, 17) it scores its query against the cached keys 8 lanes at a time, takes softmax_row
// over them and accumulates the weighted values; beyond kMaxFastL positions, the reference's
// online softmax. attention_forward_il / attention_backward_il (H4 D16 rows in the head-interleaved
// column order) take the AVX-512 kernel's interleaved form without its row permutes; elsewhere
// they permute each sample through stack copies and call the natural-order entry points.
#include "kernels/attention.h"

#include <Eigen/Core>
#include <cmath>
#include <cstring>
#include <initializer_list>

#include "core/cpu.h"
#include "core/error.h"
#include "kernels/attention_simd.h"
#include "kernels/ref/attention_ref.h"
#include "kernels/simd_math_avx2.h"

namespace matgat {
namespace {

using MatR = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Stride = Eigen::OuterStride<>;
using HeadView = Eigen::Map<MatR, 0, Stride>;        // (L, D) with row stride C
using CHeadView = Eigen::Map<const MatR, 0, Stride>;  // (L, D) with row stride C
using Tile = Eigen::Map<MatR>;                        // (L, L)
using CTile = Eigen::Map<const MatR>;

constexpr int32_t kMaxFastL = 64;

// the sum of 8 lanes in a fixed pairwise order
float hsum8(__m256 v) {
  alignas(32) float lane[8];
  _mm256_store_ps(lane, v);
  return ((lane[0] + lane[1]) + (lane[2] + lane[3])) + ((lane[4] + lane[5]) + (lane[6] + lane[7]));
}

// a[0..n) = softmax(a[0..n)), a[n..L) = 0
void softmax_row(float* a, int32_t n, int32_t L) {
  float m = a[0];
  for (int32_t j = 1; j < n; ++j) m = a[j] > m ? a[j] : m;
  const __m256 vm = _mm256_set1_ps(m);
  __m256 vs = _mm256_setzero_ps();
  int32_t j = 0;
  for (; j + 8 <= n; j += 8) {
    const __m256 e = simd_avx2::exp_ps(_mm256_sub_ps(_mm256_loadu_ps(a + j), vm));
    _mm256_storeu_ps(a + j, e);
    vs = _mm256_add_ps(vs, e);
  }
  float sum = hsum8(vs);
  for (; j < n; ++j) sum += (a[j] = std::exp(a[j] - m));
  const float inv = 1.f / sum;
  for (j = 0; j < n; ++j) a[j] *= inv;
  for (j = n; j < L; ++j) a[j] = 0.f;
}

// Σ_d a[d]·b[d] over the first D floats, D a multiple of 8, before the final hsum8: two FMA
// chains over 16 floats at a time, then one more vector into the first
inline __m256 dot_d_vec(const float* a, const float* b, int32_t D) {
  __m256 acc0 = _mm256_setzero_ps(), acc1 = _mm256_setzero_ps();
  int32_t d = 0;
  for (; d + 16 <= D; d += 16) {
    acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + d), _mm256_loadu_ps(b + d), acc0);
    acc1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + d + 8), _mm256_loadu_ps(b + d + 8), acc1);
  }
  if (d + 8 <= D) acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + d), _mm256_loadu_ps(b + d), acc0);
  return _mm256_add_ps(acc0, acc1);
}

// Σ_d a[d]·b[d] over D floats: the whole vectors by dot_d_vec, the rest one by one
float dot_d(const float* a, const float* b, int32_t D) {
  const int32_t D8 = D / 8 * 8;
  float s = hsum8(dot_d_vec(a, b, D8));
  for (int32_t d = D8; d < D; ++d) s += a[d] * b[d];
  return s;
}

// o[0..D) += w·v[0..D)
void axpy_d(float* o, float w, const float* v, int32_t D) {
  const __m256 vw = _mm256_set1_ps(w);
  int32_t d = 0;
  for (; d + 8 <= D; d += 8) _mm256_storeu_ps(o + d, _mm256_fmadd_ps(vw, _mm256_loadu_ps(v + d), _mm256_loadu_ps(o + d)));
  for (; d < D; ++d) o[d] += w * v[d];
}

// rows of samples [b0, b1) of each non-null g (B, L, C), per = L·C floats per sample, set to 0
void zero_range_rows(std::initializer_list<float*> gs, int64_t per, int32_t b0, int32_t b1) {
  for (float* g : gs)
    if (g) std::memset(g + per * b0, 0, sizeof(float) * size_t(per * (b1 - b0)));
}

bool use_fast(int32_t L) { return L <= kMaxFastL && active_simd() != SimdLevel::Scalar; }
// the AVX2 register-tile path (kernels/attention_avx2.cpp)
bool use_avx2_tile(int32_t L, int32_t H, int32_t D) {
  return active_simd() == SimdLevel::Avx2 && detail::attention_avx2_tile_shape(L, H, D);
}
// the AVX-512 register-tile path (kernels/attention_avx512.cpp)
bool use_avx512(int32_t L, int32_t D) {
  return L <= detail::kAttnMaxL && D <= detail::kAttnMaxD && active_simd() == SimdLevel::Avx512;
}

}  // namespace

void attention_forward(float* out, float* att, const float* q, const float* k, const float* v, int32_t B, int32_t L,
                       int32_t H, int32_t D, bool causal, int32_t b0, int32_t b1) {
  if (use_avx512(L, D)) return detail::attention_forward_avx512(out, att, q, k, v, B, L, H, D, causal, b0, b1);
  if (use_avx2_tile(L, H, D)) return detail::attention_forward_avx2(out, att, q, k, v, L, H, D, causal, b0, b1);
  if (!use_fast(L)) return ref::attention_forward(out, att, q, k, v, B, L, H, D, causal, b0, b1);
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  for (int32_t b = b0; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h) {
      const int64_t o = int64_t(b) * L * C + h * D;
      const CHeadView Q(q + o, L, D, Stride(C)), K(k + o, L, D, Stride(C)), V(v + o, L, D, Stride(C));
      float* a = att + (int64_t(b) * H + h) * L * L;  // (L, L)
      Tile A(a, L, L);
      // scores, masked row softmax, weighted values (the scale as its own pass: Eigen evaluates a
      // scaled small product into a heap temporary)
      A.noalias() = Q * K.transpose();
      A *= scale;
      for (int32_t i = 0; i < L; ++i) softmax_row(a + int64_t(i) * L, causal ? i + 1 : L, L);
      HeadView(out + o, L, D, Stride(C)).noalias() = A * V;
    }
}

void attention_backward(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                        const float* k, const float* v, int32_t B, int32_t L, int32_t H, int32_t D, bool causal,
                        int32_t b0, int32_t b1, Dx dx_mode) {
  if (use_avx512(L, D))
    return detail::attention_backward_avx512(dq, dk, dv, dout, att, q, k, v, B, L, H, D, causal, b0, b1,
                                             dx_mode == Dx::Set);
  // Set elsewhere: the range's rows zeroed, then accumulated into (the bits of Add onto zeros)
  if (dx_mode == Dx::Set) zero_range_rows({dq, dk, dv}, int64_t(L) * H * D, b0, b1);
  if (use_avx2_tile(L, H, D))
    return detail::attention_backward_avx2(dq, dk, dv, dout, att, q, k, v, L, H, D, causal, b0, b1);
  if (!use_fast(L)) return ref::attention_backward(dq, dk, dv, dout, att, q, k, v, B, L, H, D, causal, b0, b1);
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  alignas(64) float ds[kMaxFastL * kMaxFastL];  // (L, L) score gradient tile
  for (int32_t b = b0; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h) {
      const int64_t o = int64_t(b) * L * C + h * D;
      const CHeadView Q(q + o, L, D, Stride(C)), K(k + o, L, D, Stride(C)), V(v + o, L, D, Stride(C));
      const CHeadView dO(dout + o, L, D, Stride(C));
      const float* a = att + (int64_t(b) * H + h) * L * L;  // (L, L)
      const CTile A(a, L, L);
      Tile dS(ds, L, L);
      // dP = dO V^T, then through the softmax: dS = A .* (dP - rowsum(A .* dP)) * scale
      dS.noalias() = dO * V.transpose();
      for (int32_t i = 0; i < L; ++i) {
        float* r = ds + int64_t(i) * L;
        const float* ar = a + int64_t(i) * L;
        const int32_t n = causal ? i + 1 : L;
        float dot = 0.f;
        for (int32_t j = 0; j < n; ++j) dot += ar[j] * r[j];
        for (int32_t j = 0; j < n; ++j) r[j] = ar[j] * (r[j] - dot) * scale;
        for (int32_t j = n; j < L; ++j) r[j] = 0.f;
      }
      if (dv) HeadView(dv + o, L, D, Stride(C)).noalias() += A.transpose() * dO;
      if (dq) HeadView(dq + o, L, D, Stride(C)).noalias() += dS * K;
      if (dk) HeadView(dk + o, L, D, Stride(C)).noalias() += dS.transpose() * Q;
    }
}

namespace {

constexpr int32_t kIlC = 64;  // C of the interleaved entry points (H = 4, D = 16)

// rows [0, L) of x (L, 64) from the interleaved column order to the natural one (to_il: back)
void permute_cols(float* dst, const float* src, int32_t L, bool to_il) {
  for (int32_t i = 0; i < L; ++i)
    for (int32_t c = 0; c < kIlC; ++c) {
      const int32_t ci = attention_il_column(c);
      if (to_il) dst[i * kIlC + ci] = src[i * kIlC + c];
      else dst[i * kIlC + c] = src[i * kIlC + ci];
    }
}

// one sample's att between the (4, L, L) order and attention_forward_il's (L, L, 4) (to_il: into it)
void permute_att(float* dst, const float* src, int32_t L, bool to_il) {
  for (int32_t h = 0; h < 4; ++h)
    for (int32_t i = 0; i < L; ++i)
      for (int32_t j = 0; j < L; ++j) {
        const int64_t nat = (int64_t(h) * L + i) * L + j, il = (int64_t(i) * L + j) * 4 + h;
        if (to_il) dst[il] = src[nat];
        else dst[nat] = src[il];
      }
}

}  // namespace

void attention_forward_il(float* out, float* att, const float* q, const float* k, const float* v, int32_t B,
                          int32_t L, bool causal, int32_t b0, int32_t b1) {
  MATGAT_CHECK(L <= detail::kAttnMaxL, "attention_forward_il: L ", L, " > ", detail::kAttnMaxL);
  if (use_avx512(L, 16)) return detail::attention_forward_avx512(out, att, q, k, v, B, L, 4, 16, causal, b0, b1, true);
  // per sample: the rows permuted to the natural order, attention_forward, out permuted back
  constexpr int64_t n = int64_t(detail::kAttnMaxL) * kIlC;
  alignas(64) float qn[n], kn[n], vn[n], on[n];  // (L, 64) q, k, v, out
  alignas(64) float an[4 * detail::kAttnMaxL * detail::kAttnMaxL];  // (4, L, L) att
  const int64_t per = int64_t(L) * kIlC;
  for (int32_t b = b0; b < b1; ++b) {
    permute_cols(qn, q + b * per, L, false);
    permute_cols(kn, k + b * per, L, false);
    permute_cols(vn, v + b * per, L, false);
    attention_forward(on, an, qn, kn, vn, 1, L, 4, 16, causal, 0, 1);
    permute_cols(out + b * per, on, L, true);
    permute_att(att + int64_t(b) * 4 * L * L, an, L, true);
  }
}

void attention_backward_il(float* dq, float* dk, float* dv, const float* dout, const float* att, const float* q,
                           const float* k, const float* v, int32_t B, int32_t L, bool causal, int32_t b0, int32_t b1,
                           Dx dx_mode) {
  MATGAT_CHECK(L <= detail::kAttnMaxL, "attention_backward_il: L ", L, " > ", detail::kAttnMaxL);
  if (use_avx512(L, 16))
    return detail::attention_backward_avx512(dq, dk, dv, dout, att, q, k, v, B, L, 4, 16, causal, b0, b1,
                                             dx_mode == Dx::Set, true);
  // per sample: inputs (and, for Add, the gradients) permuted to the natural order, then back
  constexpr int64_t n = int64_t(detail::kAttnMaxL) * kIlC;
  alignas(64) float xn[4][n];  // (L, 64) dout, q, k, v
  alignas(64) float gn[3][n];  // (L, 64) dq, dk, dv
  alignas(64) float an[4 * detail::kAttnMaxL * detail::kAttnMaxL];  // (4, L, L) att
  const int64_t per = int64_t(L) * kIlC;
  float* gs[3] = {dq, dk, dv};
  for (int32_t b = b0; b < b1; ++b) {
    const float* xs[4] = {dout, q, k, v};
    for (int x = 0; x < 4; ++x) permute_cols(xn[x], xs[x] + b * per, L, false);
    permute_att(an, att + int64_t(b) * 4 * L * L, L, false);
    if (dx_mode == Dx::Add)
      for (int g = 0; g < 3; ++g)
        if (gs[g]) permute_cols(gn[g], gs[g] + b * per, L, false);
    attention_backward(dq ? gn[0] : nullptr, dk ? gn[1] : nullptr, dv ? gn[2] : nullptr, xn[0], an, xn[1], xn[2],
                       xn[3], 1, L, 4, 16, causal, 0, 1, dx_mode);
    for (int g = 0; g < 3; ++g)
      if (gs[g]) permute_cols(gs[g] + b * per, gn[g], L, true);
  }
}

void attention_decode_step_il(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t B,
                              int32_t L, int32_t i, int32_t b0, int32_t b1) {
  (void)B;
  MATGAT_CHECK(L <= detail::kAttnMaxL, "attention_decode_step_il: L ", L, " > ", detail::kAttnMaxL);
  if (use_avx512(L, 16)) return detail::attention_decode_step_il_avx512(out_i, q_i, k_cache, v_cache, L, i, b0, b1);
  // per sample: the query and cached rows 0..i permuted to the natural order, out_i back
  constexpr int64_t n = int64_t(detail::kAttnMaxL) * kIlC;
  alignas(64) float kn[n], vn[n], qn[kIlC], on[kIlC];  // (L, 64) caches, (64) query, output
  const int64_t cs = int64_t(L) * kIlC;
  for (int32_t b = b0; b < b1; ++b) {
    permute_cols(qn, q_i + int64_t(b) * kIlC, 1, false);
    permute_cols(kn, k_cache + b * cs, i + 1, false);
    permute_cols(vn, v_cache + b * cs, i + 1, false);
    attention_decode_step(on, qn, kn, vn, 1, L, 4, 16, i, 0, 1);
    permute_cols(out_i + int64_t(b) * kIlC, on, 1, true);
  }
}

void attention_decode_step(float* out_i, const float* q_i, const float* k_cache, const float* v_cache, int32_t B,
                           int32_t L, int32_t H, int32_t D, int32_t i, int32_t b0, int32_t b1) {
  const bool avx2_units = detail::attention_decode_avx2_shape(i, D) && active_simd() == SimdLevel::Avx2;
  if (use_avx512(L, D) && !avx2_units)
    return detail::attention_decode_step_avx512(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
  const int32_t n = i + 1;  // keys 0..i
  if (!use_fast(n)) return ref::attention_decode_step(out_i, q_i, k_cache, v_cache, B, L, H, D, i, b0, b1);
  if (avx2_units) return detail::attention_decode_step_avx2(out_i, q_i, k_cache, v_cache, L, H, D, i, b0, b1);
  const int32_t C = H * D;
  const float scale = 1.f / std::sqrt(float(D));
  alignas(32) float p[kMaxFastL];  // (n) attention weights of query i
  for (int32_t b = b0; b < b1; ++b)
    for (int32_t h = 0; h < H; ++h) {
      const float* qh = q_i + int64_t(b) * C + h * D;               // (D)
      const float* kh = k_cache + int64_t(b) * L * C + h * D;       // (L, D) row stride C
      const float* vh = v_cache + int64_t(b) * L * C + h * D;       // (L, D) row stride C
      float* o = out_i + int64_t(b) * C + h * D;                     // (D)
      // scores, softmax, weighted values
      for (int32_t j = 0; j < n; ++j) p[j] = dot_d(qh, kh + int64_t(j) * C, D) * scale;
      softmax_row(p, n, n);
      for (int32_t d = 0; d < D; ++d) o[d] = 0.f;
      for (int32_t j = 0; j < n; ++j) axpy_d(o, p[j], vh + int64_t(j) * C, D);
    }
}

}  // namespace matgat
