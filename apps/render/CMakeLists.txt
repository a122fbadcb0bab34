# apps/render: what `matgat render` draws. Cheetah GIFs need the cheetah env, giflib and (at run
# time) OSMesa; battle replays need the combat simulator.
find_package(GIF QUIET)
matgat_require(GIF_FOUND "giflib (gif_lib.h)" libgif-dev)
set(render_sources gif.cpp action_source.cpp)
set(render_defs "")
if(TARGET matgat_cheetah)
  list(APPEND render_sources cheetah_render.cpp cheetah_episode.cpp video.cpp)
  list(APPEND render_defs MATGAT_HAVE_CHEETAH_RENDER)
endif()
if(TARGET matgat_combat)
  list(APPEND render_sources replay.cpp replay_page.cpp)
  list(APPEND render_defs MATGAT_HAVE_REPLAY)
endif()
matgat_library(matgat_render SOURCES ${render_sources}
  DEPS matgat_core matgat_vecenv mujoco::mujoco GIF::GIF nlohmann_json::nlohmann_json ${CMAKE_DL_LIBS})
target_compile_definitions(matgat_render PUBLIC ${render_defs})
matgat_unity(matgat_render BATCH 4)
if(TARGET matgat_train)
  target_link_libraries(matgat_render PUBLIC matgat_train)  # --checkpoint plays a trained policy
endif()
