# tests/: one folder per part, each with its own CMakeLists.txt (ctest -L <part> runs one).
include(GoogleTest)
add_library(matgat_test_support STATIC support/alloc_counter.cpp support/test_main.cpp)
target_include_directories(matgat_test_support PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(matgat_test_support PUBLIC matgat_flags matgat_core GTest::gtest)

file(GLOB MATGAT_TEST_PARTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
foreach(f IN LISTS MATGAT_TEST_PARTS)
  get_filename_component(d ${f} DIRECTORY)
  add_subdirectory(${d})
endforeach()
