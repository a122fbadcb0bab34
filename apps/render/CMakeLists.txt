# apps/render: what `matgat render` draws. The cheetah GIF needs the cheetah env, giflib and
# (at run time) OSMesa.
if(NOT TARGET matgat_cheetah)
  return()
endif()
find_package(GIF QUIET)
matgat_require(GIF_FOUND "giflib (gif_lib.h)" libgif-dev)
matgat_library(matgat_render SOURCES gif.cpp cheetah_render.cpp cheetah_episode.cpp
  DEPS matgat_core matgat_vecenv mujoco::mujoco GIF::GIF ${CMAKE_DL_LIBS})
target_compile_definitions(matgat_render PUBLIC MATGAT_HAVE_RENDER)
