# vecenv/cheetah: multi-agent MuJoCo half-cheetah 6x1 (spec §8; docs/cheetah.md).

# Debian's libmujoco-dev 2.2.2 exports /usr/include/libqhull_r/ as an include dir although the
# package does not need (or install) it; keep only the directories that exist.
get_target_property(_mj_inc mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
set(_mj_inc_ok "")
foreach(_d IN LISTS _mj_inc)
  if(EXISTS "${_d}")
    list(APPEND _mj_inc_ok "${_d}")
  endif()
endforeach()
set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_mj_inc_ok}")

matgat_library(matgat_cheetah
  SOURCES cheetah_model.cpp cheetah_options.cpp cheetah_sim.cpp cheetah_raw_rate.cpp
  DEPS matgat_core matgat_kernels mujoco::mujoco)
target_link_libraries(matgat_vecenv PUBLIC matgat_cheetah)
target_compile_definitions(matgat_vecenv PUBLIC MATGAT_HAVE_CHEETAH)
