# model/: MAT-GAT and MAT assembled from the kernels (issue 6).
matgat_library(matgat_model
  SOURCES params.cpp acts.cpp mat_policy.cpp flops.cpp
  DEPS matgat_core matgat_kernels)
