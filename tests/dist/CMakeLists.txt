# tests/dist: the process group, single-process and under mpirun with 2 ranks.
add_executable(dist_worker dist_worker.cpp)
target_link_libraries(dist_worker PRIVATE matgat_flags matgat_dist)
matgat_test(test_dist SOURCES test_dist.cpp DEPS matgat_dist LABELS dist TIMEOUT 180)
target_compile_definitions(test_dist PRIVATE
  MATGAT_DIST_WORKER="$<TARGET_FILE:dist_worker>"
  MATGAT_MPIEXEC="${MPIEXEC_EXECUTABLE}")
add_dependencies(test_dist dist_worker)

# 2-rank training through the real `matgat train` (needs the trainer and the cheetah env).
if(TARGET matgat_train AND TARGET matgat_cheetah)
  matgat_test(test_dist_train SOURCES test_dist_train.cpp DEPS matgat_ppo LABELS dist TIMEOUT 300)
  target_compile_definitions(test_dist_train PRIVATE
    MATGAT_BIN="$<TARGET_FILE:matgat>" MATGAT_MPIEXEC="${MPIEXEC_EXECUTABLE}")
  add_dependencies(test_dist_train matgat)
endif()
