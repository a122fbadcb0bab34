matgat_test(test_model
  SOURCES test_gradcheck.cpp test_policy.cpp
  DEPS matgat_model
  LABELS model)
