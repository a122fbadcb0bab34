# Finds SuiteSparse's CXSparse (Debian: libsuitesparse-dev, header in include/suitesparse/).
find_path(CXSparse_INCLUDE_DIR cs.h PATH_SUFFIXES suitesparse)
find_library(CXSparse_LIBRARY NAMES cxsparse)
include(FindPackageHandleStandardArgs)
find_package_handle_standard_args(CXSparse REQUIRED_VARS CXSparse_LIBRARY CXSparse_INCLUDE_DIR)
if(CXSparse_FOUND AND NOT TARGET SuiteSparse::CXSparse)
  add_library(SuiteSparse::CXSparse UNKNOWN IMPORTED)
  set_target_properties(SuiteSparse::CXSparse PROPERTIES
    IMPORTED_LOCATION ${CXSparse_LIBRARY}
    INTERFACE_INCLUDE_DIRECTORIES ${CXSparse_INCLUDE_DIR})
endif()
