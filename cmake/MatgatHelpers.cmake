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
