# The kernel templates at the AVX-512 width on any CPU (a plain 16-lane vocabulary); label kernels.
matgat_test(test_lanes16
  SOURCES test_lanes16.cpp
  DEPS matgat_kernels
  LABELS kernels)
# The vocabulary's lanes are plain float expressions: without this, GCC fuses a*b + c across the
# inlined lane lambdas (x86-64-v3 has FMA), differently in each instantiation of one formula, and
# SetDxIsAddOntoZero compares two instantiations' bits.
target_compile_options(test_lanes16 PRIVATE -ffp-contract=off)
