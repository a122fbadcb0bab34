# Every third-party dependency, as Debian 12 ships it. A missing one stops configure with the
# apt package that provides it (scripts/install-deps installs them all).
function(matgat_require found what package)
  if(NOT ${found})
    message(FATAL_ERROR "matgat: ${what} not found. Install it with: apt-get install ${package}  (or run scripts/install-deps)")
  endif()
endfunction()

find_package(Threads REQUIRED)

find_package(Eigen3 3.4 QUIET NO_MODULE)
matgat_require(Eigen3_FOUND "Eigen 3.4" libeigen3-dev)

find_package(CXSparse QUIET)
matgat_require(CXSparse_FOUND "SuiteSparse CXSparse (cs.h, libcxsparse)" libsuitesparse-dev)

find_package(GraphBLASLib QUIET)
matgat_require(GraphBLASLib_FOUND "SuiteSparse:GraphBLAS 7 (GraphBLAS.h, libgraphblas)" libgraphblas-dev)

find_package(mujoco 2.2 QUIET)
matgat_require(mujoco_FOUND "MuJoCo 2.2" libmujoco-dev)

find_package(embree 3 QUIET)
matgat_require(embree_FOUND "Embree 3" libembree-dev)

find_path(RANDOM123_INCLUDE_DIR Random123/philox.h)
matgat_require(RANDOM123_INCLUDE_DIR "Random123 (Random123/philox.h)" librandom123-dev)
add_library(matgat_random123 INTERFACE)
target_include_directories(matgat_random123 SYSTEM INTERFACE ${RANDOM123_INCLUDE_DIR})

find_package(CLI11 CONFIG QUIET)
matgat_require(CLI11_FOUND "CLI11" libcli11-dev)

find_package(nlohmann_json 3.10 QUIET)
matgat_require(nlohmann_json_FOUND "nlohmann-json 3" nlohmann-json3-dev)

if(MATGAT_BUILD_TESTS)
  find_package(GTest QUIET)
  matgat_require(GTest_FOUND "GoogleTest/GoogleMock" "libgtest-dev libgmock-dev")
endif()
if(MATGAT_BUILD_BENCH)
  find_package(benchmark QUIET)
  matgat_require(benchmark_FOUND "Google Benchmark" libbenchmark-dev)
endif()

set(MATGAT_HAVE_MPI OFF)
if(NOT MATGAT_MPI STREQUAL "OFF")
  find_package(MPI QUIET COMPONENTS C)
  if(MPI_C_FOUND)
    set(MATGAT_HAVE_MPI ON)
  elseif(MATGAT_MPI STREQUAL "ON")
    matgat_require(MPI_C_FOUND "Open MPI" "libopenmpi-dev openmpi-bin")
  endif()
endif()
message(STATUS "matgat: MPI data-parallel training: ${MATGAT_HAVE_MPI}")
