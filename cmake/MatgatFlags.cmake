# Compiler flags shared by every matgat target.
# The baseline ISA is x86-64-v3 (AVX2 + FMA); AVX-512 code lives in files compiled with their
# own flags (matgat_simd_sources) and is chosen at run time from CPUID.
add_library(matgat_flags INTERFACE)
target_compile_options(matgat_flags INTERFACE -Wall -Wextra -Wpedantic)
# GCC 12 reports false -Wrestrict overlaps inside libstdc++'s std::string (GCC PR 105329).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  target_compile_options(matgat_flags INTERFACE -Wno-restrict)
endif()
if(MATGAT_WERROR)
  target_compile_options(matgat_flags INTERFACE -Werror)
endif()
if(MATGAT_NATIVE)
  target_compile_options(matgat_flags INTERFACE -march=native)
else()
  target_compile_options(matgat_flags INTERFACE -march=x86-64-v3)
endif()
# One thread pool owns the cores: Eigen must never start threads of its own.
target_compile_definitions(matgat_flags INTERFACE EIGEN_DONT_PARALLELIZE)

if(MATGAT_SANITIZE)
  string(REPLACE "," ";" _san_list "${MATGAT_SANITIZE}")
  foreach(s IN LISTS _san_list)
    if(NOT s MATCHES "^(address|undefined|thread|leak)$")
      message(FATAL_ERROR "MATGAT_SANITIZE: unknown sanitizer '${s}' (expected address,undefined or thread)")
    endif()
  endforeach()
  if("thread" IN_LIST _san_list AND "address" IN_LIST _san_list)
    message(FATAL_ERROR "MATGAT_SANITIZE: 'thread' cannot be combined with 'address'")
  endif()
  target_compile_options(matgat_flags INTERFACE -fsanitize=${MATGAT_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all
                                                 ${MATGAT_SANITIZE_DEBUG})
  target_link_options(matgat_flags INTERFACE -fsanitize=${MATGAT_SANITIZE})
endif()

# Per-file ISA flags for run-time dispatched kernels: files named *_avx2.cpp / *_avx512.cpp.
set(MATGAT_AVX2_FLAGS -mavx2 -mfma -mf16c)
# GCC 12's AVX-512 intrinsic headers trip -W(maybe-)uninitialized on their own undefined
# pass-through operands (GCC PR 105593); the warning says nothing about our code there.
set(MATGAT_AVX512_FLAGS -mavx512f -mavx512bw -mavx512dq -mavx512vl -mavx2 -mfma -Wno-uninitialized -Wno-maybe-uninitialized)
function(matgat_simd_sources)
  foreach(f IN LISTS ARGN)
    if(f MATCHES "_avx512\\.cpp$")
      set_source_files_properties(${f} PROPERTIES COMPILE_OPTIONS "${MATGAT_AVX512_FLAGS}")
    elseif(f MATCHES "_avx2\\.cpp$")
      set_source_files_properties(${f} PROPERTIES COMPILE_OPTIONS "${MATGAT_AVX2_FLAGS}")
    endif()
  endforeach()
endfunction()
