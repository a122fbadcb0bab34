# kernels/: pure compute over raw buffers (owned by the kernels issue).
# The hot library: Eigen (baseline AVX2+FMA TUs only), CXSparse for the library CSR path.
matgat_library(matgat_kernels
  SOURCES dense.cpp dense_avx2.cpp dense_avx512.cpp linear_avx2.cpp linear_avx512.cpp linear_bf16_avx512.cpp distributions.cpp distributions_avx2.cpp distributions_avx512.cpp attention.cpp attention_avx2.cpp attention_avx512.cpp attention_decode_avx512.cpp gat.cpp gat_avx2.cpp gat_avx512.cpp csr.cpp csr_avx512.cpp csr_suitesparse.cpp sparse_rows.cpp sparse_rows_avx2.cpp sparse_rows_avx512.cpp
  DEPS matgat_core Eigen3::Eigen SuiteSparse::CXSparse)
# The GraphBLAS formulation of GAT: test oracle and benchmark baseline, kept off the hot library.
matgat_library(matgat_kernels_oracle
  SOURCES gat_graphblas.cpp
  DEPS matgat_kernels SuiteSparse::GraphBLAS)
# GCC 12.2 has no Zen 4/5 tuning; its generic tuning spills the GAT one pass's pointers to vector
# registers (~1,000 vmovq in gat_avx512.o, 18 with this). Same instructions' results, same bits
set_property(SOURCE gat_avx512.cpp APPEND PROPERTY COMPILE_OPTIONS -mtune=icelake-server)
# The bf16 linear (vdpbf16ps): AVX512-BF16 on top of the AVX-512 flags; its entry points check the
# CPU before any of its code runs (core/cpu.h require_avx512_bf16)
set_property(SOURCE linear_bf16_avx512.cpp APPEND PROPERTY COMPILE_OPTIONS -mavx512bf16)
