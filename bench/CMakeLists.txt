# bench/: the machine probe every benchmark reports against, plus per-part benchmark programs.
matgat_library(matgat_bench_support
  SOURCES roofline.cpp roofline_probe_avx2.cpp roofline_probe_avx512.cpp roofline_probe_bf16_avx512.cpp
  DEPS matgat_core)
# vdpbf16ps on top of the AVX-512 flags; run only where the CPU has it (measure_roofline checks)
set_property(SOURCE roofline_probe_bf16_avx512.cpp APPEND PROPERTY COMPILE_OPTIONS -mavx512bf16)
file(GLOB MATGAT_BENCH_PARTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
if(NOT MATGAT_BUILD_BENCH)
  return()
endif()
foreach(f IN LISTS MATGAT_BENCH_PARTS)
  get_filename_component(d ${f} DIRECTORY)
  add_subdirectory(${d})
endforeach()
