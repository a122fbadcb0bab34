// The CSR triplet every part shares: the agent graph of one step, block-diagonal over the
// E*A agent nodes of a batch. Row i lists, sorted, the nodes whose features node i attends to
// (self-loops included). Builders, validation and transposition live in kernels/csr.h.
#pragma once

#include <cstdint>

namespace matgat {

struct CsrView {
  int32_t n_rows = 0;               // N = E * A
  int32_t nnz = 0;                  // row_ptr[n_rows]
  const int32_t* row_ptr = nullptr; // (N + 1)
  const int32_t* col_idx = nullptr; // (nnz), global node ids, sorted within each row
};

// Caller-owned storage an env writes a step's graph into.
struct CsrOut {
  int32_t n_rows = 0;          // N = E * A
  int32_t capacity = 0;        // room in col_idx (E * A * A always suffices)
  int32_t* row_ptr = nullptr;  // (N + 1)
  int32_t* col_idx = nullptr;  // (capacity)
  CsrView view() const { return {n_rows, row_ptr ? row_ptr[n_rows] : 0, row_ptr, col_idx}; }
};

}  // namespace matgat
