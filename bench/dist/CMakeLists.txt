# bench/dist: allreduce cost of data-parallel PPO (run under mpirun).
add_executable(bench_allreduce bench_allreduce.cpp)
target_link_libraries(bench_allreduce PRIVATE matgat_flags matgat_dist)
