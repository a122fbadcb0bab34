# train/: PPO as MAT trains it, the trainer loop, checkpoints and metrics (issue 7).
# matgat_ppo holds everything that stands without a model or an env (PPO math, buffers, optimiser,
# checkpoints, records); matgat_train adds the loop, which needs model/ (make_policy).
matgat_library(matgat_ppo
  SOURCES ppo.cpp optim.cpp rollout_buffer.cpp config.cpp checkpoint.cpp tb_writer.cpp metrics.cpp
  DEPS matgat_core nlohmann_json::nlohmann_json)
matgat_unity(matgat_ppo BATCH 4)
if(TARGET matgat_model)
  matgat_library(matgat_train SOURCES trainer.cpp DEPS matgat_ppo matgat_model matgat_vecenv matgat_dist)
  target_compile_definitions(matgat_train PUBLIC MATGAT_HAVE_TRAINER=1)
endif()
