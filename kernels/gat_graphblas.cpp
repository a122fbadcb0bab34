// GraphBLAS formulation of GAT (see gat_graphblas.h). Every GrB call is checked.
#include "kernels/gat_graphblas.h"

extern "C" {
#include <GraphBLAS.h>
}

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <vector>

#include "core/error.h"

namespace matgat {
namespace {

void grb_check(GrB_Info info, const char* what) {
  if (info != GrB_SUCCESS && info != GrB_NO_VALUE)
    throw Error(cat("GraphBLAS: ", what, " failed with GrB_Info ", int(info)));
}
#define GRB_OK(call) grb_check((call), #call)

void grb_init_once() {
  static std::once_flag once;
  std::call_once(once, [] {
    GRB_OK(GrB_init(GrB_NONBLOCKING));
    GRB_OK(GxB_Global_Option_set(GxB_GLOBAL_NTHREADS, 1));
  });
}

// Owning handles
struct Mat {
  GrB_Matrix m = nullptr;
  Mat(GrB_Index r, GrB_Index c) { GRB_OK(GrB_Matrix_new(&m, GrB_FP32, r, c)); }
  ~Mat() { GrB_Matrix_free(&m); }
  Mat(const Mat&) = delete;
  Mat& operator=(const Mat&) = delete;
};
struct Vec {
  GrB_Vector v = nullptr;
  explicit Vec(GrB_Index n) { GRB_OK(GrB_Vector_new(&v, GrB_FP32, n)); }
  ~Vec() { GrB_Vector_free(&v); }
  Vec(const Vec&) = delete;
  Vec& operator=(const Vec&) = delete;
};

// dense (rows, cols) row-major into a (re)created GrB matrix, copying
void load_dense(GrB_Matrix* m, const float* x, GrB_Index rows, GrB_Index cols) {
  // GraphBLAS takes ownership of a malloc'd copy (pack: O(1), no second copy)
  void* copy = std::malloc(rows * cols * sizeof(float));
  if (!copy) throw Error("GraphBLAS oracle: out of memory");
  std::memcpy(copy, x, rows * cols * sizeof(float));
  GRB_OK(GxB_Matrix_pack_FullR(*m, &copy, rows * cols * sizeof(float), false, nullptr));
}

// diagonal matrix of v
void diag(GrB_Matrix* d, GrB_Vector v) { GRB_OK(GrB_Matrix_diag(d, v, 0)); }

}  // namespace

struct GatGraphBlas::State {
  CsrView g;
  GrB_Matrix pattern = nullptr;  // (N, N) ones on the edges of g
  std::vector<GrB_Index> I, J;   // scratch tuples
  std::vector<float> X;
  ~State() { GrB_Matrix_free(&pattern); }

  // values of a matrix with g's pattern, into per-edge storage x[p*H + h]
  void extract_edges(float* x, GrB_Matrix a, int32_t H, int32_t h) {
    GrB_Index n = 0;
    GRB_OK(GrB_Matrix_nvals(&n, a));
    I.resize(n), J.resize(n), X.resize(n);
    GRB_OK(GrB_Matrix_extractTuples_FP32(I.data(), J.data(), X.data(), &n, a));
    for (GrB_Index k = 0; k < n; ++k) {
      const int32_t* c0 = g.col_idx + g.row_ptr[I[k]];
      const int32_t* c1 = g.col_idx + g.row_ptr[I[k] + 1];
      const int64_t p = std::lower_bound(c0, c1, int32_t(J[k])) - g.col_idx;
      x[p * H + h] = X[k];
    }
  }
  // dense-shaped result (N, F) into y[i*ld + f] (+= scaled), missing entries are zero
  void extract_dense_add(float* y, int64_t ld, GrB_Matrix a, float scale) {
    GrB_Index n = 0;
    GRB_OK(GrB_Matrix_nvals(&n, a));
    I.resize(n), J.resize(n), X.resize(n);
    GRB_OK(GrB_Matrix_extractTuples_FP32(I.data(), J.data(), X.data(), &n, a));
    for (GrB_Index k = 0; k < n; ++k) y[int64_t(I[k]) * ld + int64_t(J[k])] += scale * X[k];
  }
  void extract_vec(std::vector<float>& y, GrB_Vector v) {
    GrB_Index n = 0;
    GRB_OK(GrB_Vector_nvals(&n, v));
    I.resize(n), X.resize(n);
    GRB_OK(GrB_Vector_extractTuples_FP32(I.data(), X.data(), &n, v));
    std::fill(y.begin(), y.end(), 0.f);
    for (GrB_Index k = 0; k < n; ++k) y[I[k]] = X[k];
  }

  // Pre<G> = s_l[i] + s_r[j] (masked SDDMM), Alpha = row softmax of LeakyReLU(Pre)
  void scores(GrB_Matrix pre, GrB_Matrix alpha, const float* s_l, const float* s_r, int32_t H, int32_t h) {
    const GrB_Index N = GrB_Index(g.n_rows);
    std::vector<float> x(2 * N), y(2 * N);
    for (GrB_Index i = 0; i < N; ++i) x[2 * i] = s_l[i * H + h], x[2 * i + 1] = 1.f, y[2 * i] = 1.f, y[2 * i + 1] = s_r[i * H + h];
    Mat X(N, 2), Y(N, 2), L(N, N), E2(N, N);
    load_dense(&X.m, x.data(), N, 2);
    load_dense(&Y.m, y.data(), N, 2);
    GRB_OK(GrB_mxm(pre, pattern, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, X.m, Y.m, GrB_DESC_RST1));
    // LeakyReLU(x) = max(x, 0.2 x)
    GRB_OK(GrB_Matrix_apply_BinaryOp2nd_FP32(E2.m, nullptr, nullptr, GrB_TIMES_FP32, pre, 0.2f, nullptr));
    GRB_OK(GrB_Matrix_eWiseAdd_BinaryOp(L.m, nullptr, nullptr, GrB_MAX_FP32, pre, E2.m, nullptr));
    // row softmax: subtract the row max, exp, scale by 1 / row sum
    Vec m(N), s(N);
    GRB_OK(GrB_Matrix_reduce_Monoid(m.v, nullptr, nullptr, GrB_MAX_MONOID_FP32, L.m, nullptr));
    GrB_Matrix dm = nullptr, ds = nullptr;
    diag(&dm, m.v);
    Mat Z(N, N);
    GRB_OK(GrB_mxm(Z.m, nullptr, nullptr, GxB_PLUS_RMINUS_FP32, dm, L.m, nullptr));  // L_ij - m_i
    GRB_OK(GrB_Matrix_apply(Z.m, nullptr, nullptr, GxB_EXP_FP32, Z.m, nullptr));
    GRB_OK(GrB_Matrix_reduce_Monoid(s.v, nullptr, nullptr, GrB_PLUS_MONOID_FP32, Z.m, nullptr));
    GRB_OK(GrB_Vector_apply(s.v, nullptr, nullptr, GrB_MINV_FP32, s.v, nullptr));
    diag(&ds, s.v);
    GRB_OK(GrB_mxm(alpha, nullptr, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, ds, Z.m, nullptr));
    GrB_Matrix_free(&dm);
    GrB_Matrix_free(&ds);
  }
};

GatGraphBlas::GatGraphBlas(const CsrView& g) : s_(std::make_unique<State>()) {
  grb_init_once();
  s_->g = g;
  const GrB_Index N = GrB_Index(g.n_rows);
  std::vector<GrB_Index> I(g.nnz), J(g.nnz);
  std::vector<float> X(g.nnz, 1.f);
  for (int32_t i = 0; i < g.n_rows; ++i)
    for (int32_t p = g.row_ptr[i]; p < g.row_ptr[i + 1]; ++p) I[p] = GrB_Index(i), J[p] = GrB_Index(g.col_idx[p]);
  GRB_OK(GrB_Matrix_new(&s_->pattern, GrB_FP32, N, N));
  GRB_OK(GrB_Matrix_build_FP32(s_->pattern, I.data(), J.data(), X.data(), GrB_Index(g.nnz), GrB_PLUS_FP32));
}

GatGraphBlas::~GatGraphBlas() = default;

void GatGraphBlas::forward(float* out, float* alpha, const float* wh, const float* s_l, const float* s_r, int32_t H,
                           int32_t F, GatHeads heads) {
  const GrB_Index N = GrB_Index(s_->g.n_rows);
  const bool mean = heads == GatHeads::Mean;
  const int32_t out_w = mean ? F : H * F;
  std::fill(out, out + int64_t(N) * out_w, 0.f);
  std::vector<float> whh(N * F);
  for (int32_t h = 0; h < H; ++h) {
    Mat pre(N, N), A(N, N), W(N, F), O(N, F);
    s_->scores(pre.m, A.m, s_l, s_r, H, h);
    s_->extract_edges(alpha, A.m, H, h);
    // SpMM: O = Alpha * Wh_h
    for (GrB_Index i = 0; i < N; ++i) std::copy(wh + (i * H + h) * F, wh + (i * H + h + 1) * F, whh.data() + i * F);
    load_dense(&W.m, whh.data(), N, F);
    GRB_OK(GrB_mxm(O.m, nullptr, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, A.m, W.m, nullptr));
    s_->extract_dense_add(out + (mean ? 0 : h * F), out_w, O.m, mean ? 1.f / float(H) : 1.f);
  }
}

void GatGraphBlas::backward(float* dwh, float* da_l, float* da_r, const float* dout, const float* wh, const float* s_l,
                            const float* s_r, const float* a_l, const float* a_r, int32_t H, int32_t F,
                            GatHeads heads) {
  const GrB_Index N = GrB_Index(s_->g.n_rows);
  const bool mean = heads == GatHeads::Mean;
  const int32_t out_w = mean ? F : H * F;
  const float w = mean ? 1.f / float(H) : 1.f;
  std::vector<float> whh(N * F), gh(N * F), dsl(N), dsr(N), dwhh(N * F);
  for (int32_t h = 0; h < H; ++h) {
    Mat pre(N, N), A(N, N), W(N, F), G(N, F), dA(N, N), T(N, N), Ac(N, N), dE(N, N), Pos(N, N), dP(N, N), dPos(N, N),
        dWh(N, F);
    s_->scores(pre.m, A.m, s_l, s_r, H, h);
    for (GrB_Index i = 0; i < N; ++i) {
      std::copy(wh + (i * H + h) * F, wh + (i * H + h + 1) * F, whh.data() + i * F);
      const float* gi = dout + int64_t(i) * out_w + (mean ? 0 : h * F);
      for (int32_t f = 0; f < F; ++f) gh[i * F + f] = w * gi[f];
    }
    load_dense(&W.m, whh.data(), N, F);
    load_dense(&G.m, gh.data(), N, F);
    // dAlpha<G> = dOut * Wh^T (masked SDDMM)
    GRB_OK(GrB_mxm(dA.m, s_->pattern, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, G.m, W.m, GrB_DESC_RST1));
    // softmax backward: dE = Alpha .* dA - diag(rowsum(Alpha .* dA)) * Alpha
    GRB_OK(GrB_Matrix_eWiseMult_BinaryOp(T.m, nullptr, nullptr, GrB_TIMES_FP32, A.m, dA.m, nullptr));
    Vec c(N), vl(N), vr(N);
    GRB_OK(GrB_Matrix_reduce_Monoid(c.v, nullptr, nullptr, GrB_PLUS_MONOID_FP32, T.m, nullptr));
    GrB_Matrix dc = nullptr;
    diag(&dc, c.v);
    GRB_OK(GrB_mxm(Ac.m, nullptr, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, dc, A.m, nullptr));
    GrB_Matrix_free(&dc);
    GRB_OK(GrB_Matrix_eWiseAdd_BinaryOp(dE.m, nullptr, nullptr, GrB_MINUS_FP32, T.m, Ac.m, nullptr));
    // LeakyReLU backward: 0.2 * dE everywhere plus 0.8 * dE where Pre > 0
    GRB_OK(GrB_Matrix_select_FP32(Pos.m, nullptr, nullptr, GrB_VALUEGT_FP32, pre.m, 0.f, nullptr));
    GRB_OK(GrB_Matrix_apply_BinaryOp2nd_FP32(dP.m, nullptr, nullptr, GrB_TIMES_FP32, dE.m, 0.2f, nullptr));
    GRB_OK(GrB_Matrix_eWiseMult_BinaryOp(dPos.m, nullptr, nullptr, GrB_FIRST_FP32, dE.m, Pos.m, nullptr));
    GRB_OK(GrB_Matrix_apply_BinaryOp2nd_FP32(dPos.m, nullptr, nullptr, GrB_TIMES_FP32, dPos.m, 0.8f, nullptr));
    GRB_OK(GrB_Matrix_eWiseAdd_BinaryOp(dP.m, nullptr, nullptr, GrB_PLUS_FP32, dP.m, dPos.m, nullptr));
    // score gradients: row sums (s_l) and column sums (s_r)
    GRB_OK(GrB_Matrix_reduce_Monoid(vl.v, nullptr, nullptr, GrB_PLUS_MONOID_FP32, dP.m, nullptr));
    GRB_OK(GrB_Matrix_reduce_Monoid(vr.v, nullptr, nullptr, GrB_PLUS_MONOID_FP32, dP.m, GrB_DESC_T0));
    s_->extract_vec(dsl, vl.v);
    s_->extract_vec(dsr, vr.v);
    // aggregation gradient: dWh = Alpha^T * dOut
    GRB_OK(GrB_mxm(dWh.m, nullptr, nullptr, GrB_PLUS_TIMES_SEMIRING_FP32, A.m, G.m, GrB_DESC_T0));
    std::fill(dwhh.begin(), dwhh.end(), 0.f);
    s_->extract_dense_add(dwhh.data(), F, dWh.m, 1.f);
    // dense tail: score part of dWh and the attention-vector gradients
    for (GrB_Index j = 0; j < N; ++j)
      for (int32_t f = 0; f < F; ++f) {
        dwh[(j * H + h) * F + f] += dwhh[j * F + f] + dsl[j] * a_l[h * F + f] + dsr[j] * a_r[h * F + f];
        da_l[h * F + f] += dsl[j] * whh[j * F + f];
        da_r[h * F + f] += dsr[j] * whh[j * F + f];
      }
  }
}

}  // namespace matgat
