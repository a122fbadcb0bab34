# kernels/: pure compute over raw buffers (owned by the kernels issue).
add_library(matgat_kernels INTERFACE)
target_include_directories(matgat_kernels INTERFACE ${CMAKE_SOURCE_DIR})
target_link_libraries(matgat_kernels INTERFACE matgat_core)
