if(TARGET matgat_render)
  matgat_test(test_render SOURCES test_render.cpp DEPS matgat_render LABELS render TIMEOUT 300)
endif()
