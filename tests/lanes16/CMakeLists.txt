# The kernel templates at the AVX-512 width on any CPU (a plain 16-lane vocabulary); label kernels.
matgat_test(test_lanes16
  SOURCES test_lanes16.cpp
  DEPS matgat_kernels
  LABELS kernels)
