# apps/: the one `matgat` executable. Every cmd_*.cpp registers its own subcommand.
add_subdirectory(render)
file(GLOB MATGAT_COMMAND_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_*.cpp)
add_library(matgat_config_file STATIC config_file.cpp)
target_include_directories(matgat_config_file PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(matgat_config_file PUBLIC matgat_flags matgat_core nlohmann_json::nlohmann_json)

add_executable(matgat main.cpp ${MATGAT_COMMAND_SOURCES})
target_link_libraries(matgat PRIVATE matgat_flags matgat_config_file matgat_core matgat_vecenv matgat_bench_support matgat_dist matgat_render CLI11::CLI11 nlohmann_json::nlohmann_json)
foreach(part matgat_model matgat_train matgat_bench_kernels)
  if(TARGET ${part})
    target_link_libraries(matgat PRIVATE ${part})
  endif()
endforeach()
matgat_simd_sources(${MATGAT_COMMAND_SOURCES})
matgat_unity(matgat BATCH 6)  # 11 files: two batches, one per core
set_target_properties(matgat PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
