// Test graphs: block-diagonal random agent graphs with chosen row lengths, and their transpose.
#pragma once

#include <algorithm>
#include <random>
#include <vector>

#include "kernels/csr.h"

namespace matgat::test {

struct TestGraph {
  int32_t n = 0;
  std::vector<int32_t> row_ptr, col, t_row_ptr, t_col, perm;
  CsrView view() const { return {n, row_ptr[n], row_ptr.data(), col.data()}; }
  CsrTransposeView tview() const { return {{n, t_row_ptr[n], t_row_ptr.data(), t_col.data()}, perm.data()}; }
};

// Row i gets degree[i % degree.size()] distinct random neighbours (capped at n).
inline TestGraph random_graph(int32_t n, const std::vector<int32_t>& degree, uint32_t seed) {
  std::mt19937 gen(seed);
  std::vector<int32_t> rows, cols;
  for (int32_t i = 0; i < n; ++i) {
    const int32_t d = std::min<int32_t>(degree[i % degree.size()], n);
    std::vector<int32_t> all(n);
    for (int32_t j = 0; j < n; ++j) all[j] = j;
    std::shuffle(all.begin(), all.end(), gen);
    for (int32_t k = 0; k < d; ++k) rows.push_back(i), cols.push_back(all[k]);
  }
  TestGraph g;
  g.n = n;
  g.row_ptr.resize(n + 1);
  g.col.resize(std::max<size_t>(rows.size(), 1));
  CsrOut out{n, int32_t(g.col.size()), g.row_ptr.data(), g.col.data()};
  csr_from_edges(out, rows.data(), cols.data(), int32_t(rows.size()), n, n);
  g.t_row_ptr.resize(n + 1);
  g.t_col.resize(g.col.size());
  g.perm.resize(g.col.size());
  CsrOut t{n, int32_t(g.t_col.size()), g.t_row_ptr.data(), g.t_col.data()};
  csr_transpose(t, g.perm.data(), g.view(), n);
  return g;
}

// E blocks of A agents; within a block, pair (i, j) is an edge with probability `density`,
// self-loops always (the env's sight graph shape).
inline TestGraph block_graph(int32_t E, int32_t A, double density, uint32_t seed) {
  std::mt19937 gen(seed);
  std::bernoulli_distribution coin(density);
  std::vector<uint8_t> adj(size_t(E) * A * A);
  for (auto& a : adj) a = coin(gen) ? 1 : 0;
  TestGraph g;
  g.n = E * A;
  g.row_ptr.resize(g.n + 1);
  g.col.resize(size_t(E) * A * A);
  CsrOut out{g.n, int32_t(g.col.size()), g.row_ptr.data(), g.col.data()};
  csr_from_adjacency(out, adj.data(), E, A, true);
  g.t_row_ptr.resize(g.n + 1);
  g.t_col.resize(g.col.size());
  g.perm.resize(g.col.size());
  CsrOut t{g.n, int32_t(g.t_col.size()), g.t_row_ptr.data(), g.t_col.data()};
  csr_transpose(t, g.perm.data(), g.view(), g.n);
  return g;
}

}  // namespace matgat::test
