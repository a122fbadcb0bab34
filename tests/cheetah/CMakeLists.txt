matgat_test(test_cheetah
  SOURCES test_cheetah_model.cpp test_cheetah_env.cpp test_cheetah_soak.cpp
  DEPS matgat_cheetah
  LABELS cheetah)
