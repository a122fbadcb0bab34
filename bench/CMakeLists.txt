# bench/: the machine probe every benchmark reports against, plus per-part benchmark programs.
matgat_library(matgat_bench_support
  SOURCES roofline.cpp roofline_probe_avx2.cpp roofline_probe_avx512.cpp
  DEPS matgat_core)
file(GLOB MATGAT_BENCH_PARTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
if(NOT MATGAT_BUILD_BENCH)
  return()
endif()
foreach(f IN LISTS MATGAT_BENCH_PARTS)
  get_filename_component(d ${f} DIRECTORY)
  add_subdirectory(${d})
endforeach()
