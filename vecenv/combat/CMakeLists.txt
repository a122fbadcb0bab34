# vecenv/combat: the SoA SMAC re-creation (issue 4).
matgat_library(matgat_combat
  SOURCES combat_data.cpp combat_terrain.cpp combat_sim.cpp combat_simd_avx512.cpp combat_env.cpp
  DEPS matgat_core matgat_kernels embree)  # compress_rows (the rows form's compressing writer)
target_link_libraries(matgat_vecenv PUBLIC matgat_combat)
target_compile_definitions(matgat_vecenv PUBLIC MATGAT_HAVE_COMBAT)
