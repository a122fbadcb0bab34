matgat_test(test_train_units
  SOURCES test_ppo.cpp test_optim.cpp test_records.cpp
  DEPS matgat_ppo
  LABELS train)
