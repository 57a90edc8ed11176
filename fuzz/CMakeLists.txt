# libFuzzer target for the protocol decoder (clang only; scripts/fuzz.sh builds and runs it).
# Both targets are EXCLUDE_FROM_ALL: a clang build of the project does not build them by default.
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  add_executable(fuzz_decode EXCLUDE_FROM_ALL decode_fuzzer.cpp)
  qlio_set_target_options(fuzz_decode)
  target_compile_options(fuzz_decode PRIVATE -fsanitize=fuzzer,address)
  target_link_options(fuzz_decode PRIVATE -fsanitize=fuzzer,address)
  target_link_libraries(fuzz_decode PRIVATE qlio::protocol)

  add_executable(fuzz_write_seeds EXCLUDE_FROM_ALL write_seeds.cpp)
  qlio_set_target_options(fuzz_write_seeds)
  target_link_libraries(fuzz_write_seeds PRIVATE qlio::protocol)
endif()
