matgat_test(test_model
  SOURCES test_gradcheck.cpp test_policy.cpp test_golden.cpp test_bf16.cpp
  DEPS matgat_model
  LABELS model)
target_compile_definitions(test_model PRIVATE MATGAT_TESTDATA_DIR="${CMAKE_SOURCE_DIR}/tests/testdata")
