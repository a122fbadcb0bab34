# train/dist: the data-parallel process group (Open MPI when built with it).
matgat_library(matgat_dist SOURCES comm.cpp DEPS matgat_core Threads::Threads)
if(MATGAT_HAVE_MPI)
  target_link_libraries(matgat_dist PUBLIC MPI::MPI_C)
endif()
