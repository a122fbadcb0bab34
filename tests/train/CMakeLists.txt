matgat_test(test_train_units
  SOURCES test_ppo.cpp test_optim.cpp test_records.cpp
  DEPS matgat_ppo matgat_kernels
  LABELS train)
# The loop's tests need the model and a simulator (they skip when the build has no simulator).
if(TARGET matgat_train)
  matgat_test(test_trainer SOURCES test_trainer.cpp DEPS matgat_train LABELS train)
  matgat_test(test_train_resume SOURCES test_resume.cpp DEPS matgat_train LABELS train)
endif()
