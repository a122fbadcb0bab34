// CSR builders, validation and transposition: direct vs CXSparse, bad input named by row.
#include "kernels/csr.h"

#include <gmock/gmock.h>

#include <random>

#include "core/error.h"
#include "graph_util.h"
#include "kernel_test_util.h"

namespace matgat::test {
namespace {

using ::testing::HasSubstr;

std::string validation_error(const std::vector<int32_t>& rp, const std::vector<int32_t>& col, int32_t n_cols) {
  const CsrView g{int32_t(rp.size()) - 1, int32_t(col.size()), rp.data(), col.data()};
  try {
    csr_validate(g, n_cols, "test graph");
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

TEST(Csr, ValidationAcceptsGoodGraphs) {
  EXPECT_EQ(validation_error({0, 2, 2, 3}, {0, 1, 2}, 3), "");  // empty row, self-loop
  const TestGraph g = block_graph(4, 27, 0.5, 1);
  EXPECT_NO_THROW(csr_validate(g.view(), g.n));
  EXPECT_NO_THROW(csr_validate(g.tview().view, g.n));
}

TEST(Csr, ValidationNamesTheBadRow) {
  EXPECT_THAT(validation_error({0, 2, 4}, {0, 1, 2, 1}, 3), HasSubstr("row 1: columns not sorted"));
  EXPECT_THAT(validation_error({0, 2, 4}, {0, 1, 1, 1}, 3), HasSubstr("row 1: columns not sorted and unique"));
  EXPECT_THAT(validation_error({0, 1, 2}, {0, 5}, 3), HasSubstr("row 1: column 5 out of range [0, 3)"));
  EXPECT_THAT(validation_error({0, 1, 2}, {-1, 0}, 3), HasSubstr("row 0: column -1 out of range"));
  EXPECT_THAT(validation_error({0, 2, 1, 3}, {0, 1, 2}, 3), HasSubstr("row 1: row_ptr decreases"));
  EXPECT_THAT(validation_error({1, 2, 3}, {0, 1, 2}, 3), HasSubstr("row_ptr[0] = 1"));
  EXPECT_THAT(validation_error({0, 1, 4}, {0, 1, 2}, 3), HasSubstr("row 1: row_ptr[2] = 4 exceeds nnz = 3"));
  EXPECT_THAT(validation_error({0, 1, 2}, {0, 1, 2}, 3), HasSubstr("row_ptr[n_rows] = 2 but nnz = 3"));
}

TEST(Csr, EdgeBuilderSortsAndMergesAndMatchesCXSparse) {
  const std::vector<int32_t> rows = {2, 0, 2, 1, 2, 0, 0}, cols = {1, 3, 0, 1, 1, 0, 3};
  std::vector<int32_t> rp(4), col(8), rp2(4), col2(8);
  CsrOut a{3, 8, rp.data(), col.data()}, b{3, 8, rp2.data(), col2.data()};
  EXPECT_EQ(csr_from_edges(a, rows.data(), cols.data(), 7, 3, 4), 5);
  EXPECT_EQ(csr_from_edges_suitesparse(b, rows.data(), cols.data(), 7, 3, 4), 5);
  EXPECT_EQ(rp, (std::vector<int32_t>{0, 2, 3, 5}));
  EXPECT_EQ(std::vector<int32_t>(col.begin(), col.begin() + 5), (std::vector<int32_t>{0, 3, 1, 0, 1}));
  EXPECT_EQ(rp, rp2);
  EXPECT_EQ(std::vector<int32_t>(col.begin(), col.begin() + 5), std::vector<int32_t>(col2.begin(), col2.begin() + 5));
  EXPECT_THROW(csr_from_edges(a, rows.data(), cols.data(), 7, 3, 2), Error);  // column 3 >= 2
  CsrOut small{3, 2, rp.data(), col.data()};
  EXPECT_THROW(csr_from_edges(small, rows.data(), cols.data(), 7, 3, 4), Error);
}

TEST(Csr, TransposeMatchesCXSparseAndInverts) {
  const TestGraph g = random_graph(50, {0, 1, 2, 27, 9}, 3);
  const int32_t nnz = g.row_ptr[g.n];
  std::vector<int32_t> rp(g.n + 1), col(nnz), perm(nnz);
  CsrOut t{g.n, nnz, rp.data(), col.data()};
  csr_transpose_suitesparse(t, perm.data(), g.view(), g.n);
  EXPECT_EQ(rp, g.t_row_ptr);
  EXPECT_EQ(col, std::vector<int32_t>(g.t_col.begin(), g.t_col.begin() + nnz));
  EXPECT_EQ(perm, std::vector<int32_t>(g.perm.begin(), g.perm.begin() + nnz));
  // every transposed edge (j <- i) points back at the original edge (i -> j)
  for (int32_t j = 0; j < g.n; ++j)
    for (int32_t t2 = g.t_row_ptr[j]; t2 < g.t_row_ptr[j + 1]; ++t2) {
      const int32_t i = g.t_col[t2], p = g.perm[t2];
      ASSERT_TRUE(g.row_ptr[i] <= p && p < g.row_ptr[i + 1]);
      ASSERT_EQ(g.col[p], j);
    }
  csr_validate(g.tview().view, g.n, "transpose");
}

TEST(Csr, AdjacencyBuilderIsBlockDiagonalWithSelfLoops) {
  const int E = 2, A = 3;
  std::vector<uint8_t> adj(E * A * A, 0);
  adj[0 * 9 + 0 * 3 + 2] = 1;  // env 0: 0 -> 2
  adj[1 * 9 + 2 * 3 + 1] = 1;  // env 1: 2 -> 1
  std::vector<int32_t> rp(E * A + 1), col(E * A * A);
  CsrOut out{E * A, int32_t(col.size()), rp.data(), col.data()};
  csr_from_adjacency(out, adj.data(), E, A, true);
  EXPECT_EQ(rp, (std::vector<int32_t>{0, 2, 3, 4, 5, 6, 8}));
  EXPECT_EQ(std::vector<int32_t>(col.begin(), col.begin() + 8), (std::vector<int32_t>{0, 2, 1, 2, 3, 4, 4, 5}));
  csr_validate(out.view(), E * A);
}

// The test's own plain builder: every (e, i, j) in order, kept when the byte is non-zero.
std::vector<int32_t> plain_adjacency_csr(const std::vector<uint8_t>& adj, int E, int A, bool self,
                                         std::vector<int32_t>& rp) {
  std::vector<int32_t> col;
  rp.assign(size_t(E) * A + 1, 0);
  for (int e = 0; e < E; ++e)
    for (int i = 0; i < A; ++i) {
      for (int j = 0; j < A; ++j)
        if (adj[(size_t(e) * A + i) * A + j] != 0 || (self && i == j)) col.push_back(e * A + j);
      rp[size_t(e) * A + i + 1] = int32_t(col.size());
    }
  return col;
}

TEST(Csr, AdjacencyBuilderMatchesPlainLoopAtAllWidths) {
  // byte values beyond 0/1 (0x80, 0xff) count as edges; widths around the 8-byte words and the
  // 64-column masks; self-loops on and off
  std::mt19937 rng(5);
  for (int A : {1, 2, 7, 8, 9, 27, 63, 64, 65, 130})
    for (bool self : {false, true}) {
      const int E = 3;
      std::vector<uint8_t> adj(size_t(E) * A * A);
      for (auto& b : adj) b = rng() % 2 ? uint8_t(1 + rng() % 255) : 0;
      std::vector<int32_t> want_rp;
      const std::vector<int32_t> want = plain_adjacency_csr(adj, E, A, self, want_rp);
      std::vector<int32_t> rp(E * A + 1), col(size_t(E) * A * A + 1, -7);
      CsrOut out{E * A, int32_t(col.size()), rp.data(), col.data()};
      csr_from_adjacency(out, adj.data(), E, A, self);
      ASSERT_EQ(rp, want_rp) << "A " << A << " self " << self;
      ASSERT_EQ(std::vector<int32_t>(col.begin(), col.begin() + rp.back()), want) << "A " << A;
    }
}

TEST(Csr, AdjacencyBuilderAtExactCapacityAndOverflowNamed) {
  // capacity == nnz takes the checked path near the end and succeeds, writing nothing past it;
  // one slot less is an error naming the builder
  const int E = 2, A = 27;
  std::mt19937 rng(9);
  std::vector<uint8_t> adj(size_t(E) * A * A);
  for (auto& b : adj) b = uint8_t(rng() % 2);
  std::vector<int32_t> want_rp;
  const std::vector<int32_t> want = plain_adjacency_csr(adj, E, A, true, want_rp);
  const int32_t nnz = want_rp.back();
  std::vector<int32_t> rp(E * A + 1), col(nnz + 1, -7);
  CsrOut exact{E * A, nnz, rp.data(), col.data()};
  csr_from_adjacency(exact, adj.data(), E, A, true);
  EXPECT_EQ(std::vector<int32_t>(col.begin(), col.begin() + nnz), want);
  EXPECT_EQ(col[nnz], -7);
  CsrOut small{E * A, nnz - 1, rp.data(), col.data()};
  try {
    csr_from_adjacency(small, adj.data(), E, A, true);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("csr_from_adjacency"));
  }
}

}  // namespace
}  // namespace matgat::test
