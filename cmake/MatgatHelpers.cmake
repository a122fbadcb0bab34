# Small helpers so each folder's CMakeLists.txt stays a list of names.

# matgat_library(name SOURCES ... DEPS ...): one static library per folder.
function(matgat_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${CMAKE_SOURCE_DIR})
  target_link_libraries(${name} PUBLIC matgat_flags ${ARG_DEPS})
  matgat_simd_sources(${ARG_SOURCES})
endfunction()

# matgat_test(name SOURCES ... DEPS ... [LABELS ...] [TIMEOUT s]): a GoogleTest binary, one ctest
# entry per test case (gtest_discover_tests), labelled so `ctest -L core` runs a part alone.
function(matgat_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE matgat_flags matgat_test_support ${ARG_DEPS} GTest::gtest GTest::gmock)
  matgat_simd_sources(${ARG_SOURCES})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 600)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
    PROPERTIES LABELS "${ARG_LABELS}" TIMEOUT ${ARG_TIMEOUT}
    WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
endfunction()

# matgat_benchmark(name SOURCES ... DEPS ...): a Google Benchmark binary.
function(matgat_benchmark name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE matgat_flags ${ARG_DEPS} benchmark::benchmark)
  matgat_simd_sources(${ARG_SOURCES})
endfunction()

# matgat_unity(target BATCH n): compile target's sources n at a time as one translation unit
# (MATGAT_UNITY). For targets whose files each instantiate the same heavy templates (nlohmann::json,
# CLI11): the apps' commands took 20 s each at -O2 and 50-80 s under ASan, nearly all of it the same
# instantiations; in batches they are compiled once per batch. Not for targets with per-file ISA
# flags (matgat_simd_sources): a batch has one set of flags.
function(matgat_unity target)
  cmake_parse_arguments(ARG "" "BATCH" "" ${ARGN})
  if(MATGAT_UNITY)
    set_target_properties(${target} PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE ${ARG_BATCH})
  endif()
endfunction()
