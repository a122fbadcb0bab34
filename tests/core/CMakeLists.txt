matgat_test(test_core
  SOURCES test_rng.cpp test_thread_pool.cpp test_buffer.cpp test_error.cpp test_atomic_file.cpp test_config_file.cpp test_alloc_counter.cpp
  DEPS matgat_core matgat_config_file
  LABELS core)
