# Finds SuiteSparse:GraphBLAS (Debian: libgraphblas-dev). Named GraphBLASLib so it does not
# shadow the FindGraphBLAS.cmake that Debian ships under cmake/SuiteSparse.
find_path(GraphBLASLib_INCLUDE_DIR GraphBLAS.h PATH_SUFFIXES suitesparse)
find_library(GraphBLASLib_LIBRARY NAMES graphblas)
include(FindPackageHandleStandardArgs)
find_package_handle_standard_args(GraphBLASLib REQUIRED_VARS GraphBLASLib_LIBRARY GraphBLASLib_INCLUDE_DIR)
if(GraphBLASLib_FOUND AND NOT TARGET SuiteSparse::GraphBLAS)
  add_library(SuiteSparse::GraphBLAS UNKNOWN IMPORTED)
  set_target_properties(SuiteSparse::GraphBLAS PROPERTIES
    IMPORTED_LOCATION ${GraphBLASLib_LIBRARY}
    INTERFACE_INCLUDE_DIRECTORIES ${GraphBLASLib_INCLUDE_DIR})
endif()
