cmake_minimum_required(VERSION 3.25)
project(matgat VERSION 0.1.0 LANGUAGES C CXX)

# --- options -----------------------------------------------------------------
option(MATGAT_BUILD_TESTS "Build the GoogleTest suites" ON)
option(MATGAT_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(MATGAT_WERROR "Treat warnings as errors (CI turns this on)" OFF)
option(MATGAT_NATIVE "Tune the whole build for this CPU (-march=native); off keeps binaries portable" OFF)
set(MATGAT_SANITIZE "" CACHE STRING "Sanitizers: '' | address,undefined | thread")
# Debug info of sanitizer builds, after the build type's flags: '' keeps the build type's (-g in
# RelWithDebInfo); -g1 keeps only line tables (reports still name file:line; CI, ~20% faster to build).
set(MATGAT_SANITIZE_DEBUG "" CACHE STRING "Debug-info flag of sanitizer builds: '' | -g1 | -g")
option(MATGAT_UNITY "Compile the JSON-heavy targets (apps, train) in unity batches: each batch instantiates nlohmann::json once" ON)
set(MATGAT_MPI "AUTO" CACHE STRING "Data-parallel training over MPI: AUTO (on when found) | ON | OFF")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)

include(MatgatFlags)
include(MatgatDeps)
include(MatgatHelpers)

# --- the parts, in dependency order (DESIGN.md "The parts") --------------------
add_subdirectory(core)
add_subdirectory(kernels)
add_subdirectory(vecenv)
add_subdirectory(train/dist)  # the process group; the rest of train/ builds on it
foreach(part model train)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
add_subdirectory(bench)   # the roofline probe is always built (matgat bench uses it)
add_subdirectory(apps)
if(MATGAT_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
