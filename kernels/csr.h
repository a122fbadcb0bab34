// CSR graph builders, validation and transposition over the shared CsrView / CsrOut triplet
// (kernels/csr_view.h). Rows list global node ids, sorted ascending, duplicates forbidden;
// self-loops allowed; empty rows allowed. These are boundary functions: bad input throws
// matgat::Error naming the first bad row. None allocate unless the name says "suitesparse".
#pragma once

#include <cstdint>

#include "kernels/csr_view.h"

namespace matgat {

// The transposed graph plus, for each transposed edge t, the index of the same edge (i, j) in the
// original CSR, so backward over columns can read per-edge caches (alpha, scores) in place.
struct CsrTransposeView {
  CsrView view;                   // row j lists the i with j in N(i), sorted
  const int32_t* perm = nullptr;  // (nnz) transposed edge t -> original edge index
};

// Throws matgat::Error if `g` is not a valid CSR over n_cols columns: row_ptr[0] != 0,
// row_ptr decreasing, row_ptr[n] != nnz, col out of [0, n_cols), unsorted or duplicate column.
// The message names `what`, the first bad row and the offending value.
void csr_validate(const CsrView& g, int32_t n_cols, const char* what = "graph");

// Block-diagonal CSR from per-env adjacency masks: adj (E, A, A) uint8, adj[e][i][j] != 0 means
// node e*A+i attends to e*A+j. Writes out.row_ptr (E*A+1) and out.col_idx; throws if
// out.capacity is too small. Rows come out sorted. add_self_loops forces j == i on.
void csr_from_adjacency(CsrOut& out, const uint8_t* adj, int32_t E, int32_t A, bool add_self_loops);

// CSR from an edge list (rows[k], cols[k]), k < n_edges, any order; duplicate edges are merged.
// Counting sort into out (no allocation): out.row_ptr (n_rows+1), out.col_idx (capacity >= n_edges);
// edges already in (row, column) order without duplicates are copied in one checked pass instead.
// Returns nnz. Throws on a node id outside [0, n_rows) or n_cols.
int32_t csr_from_edges(CsrOut& out, const int32_t* rows, const int32_t* cols, int32_t n_edges,
                       int32_t n_rows, int32_t n_cols);

// Transpose: out.row_ptr (n_cols+1), out.col_idx (nnz), perm (nnz). No allocation, one thread.
// Rows of the result are sorted (a stable counting sort over the sorted input; on AVX-512, graphs
// made of closed groups of <= 32 rows - block-diagonal agent graphs - by a block transpose with
// the same output).
void csr_transpose(CsrOut& out, int32_t* perm, const CsrView& in, int32_t n_cols);

// The same two operations through SuiteSparse CXSparse (cs_compress / cs_transpose), allocating
// inside CXSparse; kept as the library path and the oracle the direct builders are tested and
// benchmarked against. Results are identical to the direct versions (sorted, deduplicated).
int32_t csr_from_edges_suitesparse(CsrOut& out, const int32_t* rows, const int32_t* cols, int32_t n_edges,
                                   int32_t n_rows, int32_t n_cols);
void csr_transpose_suitesparse(CsrOut& out, int32_t* perm, const CsrView& in, int32_t n_cols);

}  // namespace matgat
