# Shared compile options for every qlio target: warnings as errors, the optional sanitizers and
# how much debug information the build types that carry it (RelWithDebInfo, Debug) emit.

# QLIO_DEBUG_INFO: full is the compiler's -g (variables and types, for a debugger); lines is -g1
# (file and line tables only: what backtraces and sanitizer reports print). The full DWARF of the
# Eigen- and gtest-heavy sources costs a fifth of the ASan build's time and 60% of its disk, so
# scripts/test.sh builds with lines.
set(QLIO_DEBUG_INFO "full" CACHE STRING "Debug information in RelWithDebInfo and Debug: full or lines")
set_property(CACHE QLIO_DEBUG_INFO PROPERTY STRINGS full lines)
if(QLIO_DEBUG_INFO STREQUAL "lines")
  foreach(_config RELWITHDEBINFO DEBUG)
    string(REGEX REPLACE "(^| )-g( |$)" "\\1-g1\\2" CMAKE_CXX_FLAGS_${_config}
      "${CMAKE_CXX_FLAGS_${_config}}")
  endforeach()
elseif(NOT QLIO_DEBUG_INFO STREQUAL "full")
  message(FATAL_ERROR "QLIO_DEBUG_INFO: unknown value '${QLIO_DEBUG_INFO}' (use full or lines)")
endif()

if(QLIO_SANITIZE)
  string(REPLACE "," ";" _qlio_sanitizers "${QLIO_SANITIZE}")
  foreach(_san IN LISTS _qlio_sanitizers)
    if(NOT _san MATCHES "^(address|undefined|leak|thread)$")
      message(FATAL_ERROR "QLIO_SANITIZE: unknown sanitizer '${_san}' (use address, undefined, leak, thread)")
    endif()
  endforeach()
  # -O1 in the optimized build types, as the sanitizers' documentation advises: the ASan + UBSan
  # build takes 0.70x the time of -O2 (1271 -> 895 s on 2 cores) and its tests run as fast.
  foreach(_config RELWITHDEBINFO RELEASE)
    string(REGEX REPLACE "(^| )-O[23]( |$)" "\\1-O1\\2" CMAKE_CXX_FLAGS_${_config}
      "${CMAKE_CXX_FLAGS_${_config}}")
  endforeach()
  # Applied globally so that tests and benchmarks are instrumented like the libraries.
  add_compile_options(-fsanitize=${QLIO_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${QLIO_SANITIZE})
endif()

function(qlio_set_target_options target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror)
  target_compile_features(${target} PUBLIC cxx_std_20)
endfunction()

# qlio_add_library(<folder> [SEPARATE <source>...]): one static library per architecture folder,
# named qlio_<folder>, built from the folder's .cpp files, with the repository root on the include
# path. SEPARATE names sources that a unity build (CMAKE_UNITY_BUILD, scripts/build.sh) compiles
# on their own: those whose pimpl holds types from the file's anonymous namespace, which GCC's
# -Wsubobject-linkage reports once the file is included in a batch (it then looks like a header).
function(qlio_add_library folder)
  cmake_parse_arguments(ARG "" "" "SEPARATE" ${ARGN})
  file(GLOB _sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
  if(ARG_SEPARATE)
    set_source_files_properties(${ARG_SEPARATE} PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
  endif()
  add_library(qlio_${folder} STATIC ${_sources})
  add_library(qlio::${folder} ALIAS qlio_${folder})
  target_include_directories(qlio_${folder} PUBLIC ${PROJECT_SOURCE_DIR})
  qlio_set_target_options(qlio_${folder})
endfunction()
