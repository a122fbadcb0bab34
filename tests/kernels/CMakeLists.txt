matgat_test(test_kernels
  SOURCES test_dense.cpp test_distributions.cpp test_attention.cpp test_gat.cpp test_csr.cpp test_gat_oracle.cpp test_sparse_rows.cpp
  DEPS matgat_kernels matgat_kernels_oracle
  LABELS kernels)
