// CSR construction and transposition through SuiteSparse CXSparse (cs_di_compress, cs_di_dupl,
// cs_di_transpose). Our CSR of G is CXSparse's CSC of Gᵀ: a compressed column per node.
#include <cs.h>

#include <memory>

#include "core/error.h"
#include "kernels/csr.h"

namespace matgat {
namespace {

struct CsFree {
  void operator()(cs_di* a) const { cs_di_spfree(a); }
};
using CsPtr = std::unique_ptr<cs_di, CsFree>;

CsPtr checked(cs_di* a, const char* what) {
  if (!a) throw Error(cat(what, ": CXSparse ran out of memory"));
  return CsPtr(a);
}

// CSC (columns = our rows) into out; values (if perm) are edge ids.
void export_csc(CsrOut& out, int32_t* perm, const cs_di* a, const char* what) {
  if (a->p[a->n] > out.capacity)
    throw Error(cat(what, ": CSR needs ", a->p[a->n], " column slots, capacity is ", out.capacity));
  out.n_rows = a->n;
  for (int32_t i = 0; i <= a->n; ++i) out.row_ptr[i] = a->p[i];
  for (int32_t p = 0; p < a->p[a->n]; ++p) {
    out.col_idx[p] = a->i[p];
    if (perm) perm[p] = static_cast<int32_t>(a->x[p]);
  }
}

}  // namespace

int32_t csr_from_edges_suitesparse(CsrOut& out, const int32_t* rows, const int32_t* cols, int32_t n_edges,
                                   int32_t n_rows, int32_t n_cols) {
  const char* what = "csr_from_edges_suitesparse";
  CsPtr t = checked(cs_di_spalloc(n_cols, n_rows, n_edges > 0 ? n_edges : 1, 1, 1), what);
  for (int32_t k = 0; k < n_edges; ++k) {
    if (rows[k] < 0 || rows[k] >= n_rows || cols[k] < 0 || cols[k] >= n_cols)
      throw Error(cat(what, ": edge ", k, ": (", rows[k], ", ", cols[k], ") out of range (", n_rows, ", ", n_cols, ")"));
    if (!cs_di_entry(t.get(), cols[k], rows[k], 1.0)) throw Error(cat(what, ": cs_entry failed"));
  }
  CsPtr a = checked(cs_di_compress(t.get()), what);
  if (!cs_di_dupl(a.get())) throw Error(cat(what, ": cs_dupl failed"));
  // two transposes sort every column's row indices
  CsPtr at = checked(cs_di_transpose(a.get(), 1), what);
  CsPtr s = checked(cs_di_transpose(at.get(), 1), what);
  export_csc(out, nullptr, s.get(), what);
  return out.row_ptr[n_rows];
}

void csr_transpose_suitesparse(CsrOut& out, int32_t* perm, const CsrView& in, int32_t n_cols) {
  const char* what = "csr_transpose_suitesparse";
  CsPtr a = checked(cs_di_spalloc(n_cols, in.n_rows, in.nnz > 0 ? in.nnz : 1, 1, 0), what);
  for (int32_t i = 0; i <= in.n_rows; ++i) a->p[i] = in.row_ptr[i];
  for (int32_t p = 0; p < in.nnz; ++p) {
    a->i[p] = in.col_idx[p];
    a->x[p] = double(p);
  }
  CsPtr at = checked(cs_di_transpose(a.get(), 1), what);
  export_csc(out, perm, at.get(), what);
}

}  // namespace matgat
