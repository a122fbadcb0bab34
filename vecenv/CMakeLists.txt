# vecenv/: the batched env interface and its simulators. Each simulator folder adds its sources
# to matgat_vecenv and defines MATGAT_HAVE_<NAME> so the factory can see it.
matgat_library(matgat_vecenv SOURCES make_vecenv.cpp DEPS matgat_core matgat_kernels)
foreach(sim combat cheetah)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${sim}/CMakeLists.txt)
    add_subdirectory(${sim})
  endif()
endforeach()
