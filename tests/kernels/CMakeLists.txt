matgat_test(test_kernels
  SOURCES test_dense.cpp test_distributions.cpp test_attention.cpp test_gat.cpp test_csr.cpp
  DEPS matgat_kernels
  LABELS kernels)
