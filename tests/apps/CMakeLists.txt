# tests/apps: the command line's front door (bench, info) run as a user runs it.
matgat_test(test_cli SOURCES test_cli.cpp DEPS nlohmann_json::nlohmann_json LABELS apps)
target_compile_definitions(test_cli PRIVATE MATGAT_BIN="$<TARGET_FILE:matgat>"
  MATGAT_HAVE_CHEETAH_TESTS=$<BOOL:$<TARGET_EXISTS:matgat_cheetah>>
  MATGAT_HAVE_COMBAT_TESTS=$<BOOL:$<TARGET_EXISTS:matgat_combat>>
  MATGAT_HAVE_KERNEL_BENCH_TESTS=$<BOOL:$<TARGET_EXISTS:matgat_bench_kernels>>)
add_dependencies(test_cli matgat)
