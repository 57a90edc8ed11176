# Benchmark runners (Google Benchmark); see bench/README.md for how to run and read them.
add_executable(bench_sim sim_bench.cpp)
qlio_set_target_options(bench_sim)
target_link_libraries(bench_sim PRIVATE qlio::dataset benchmark::benchmark)

add_executable(bench_coprocessor coprocessor_bench.cpp)
qlio_set_target_options(bench_coprocessor)
target_link_libraries(bench_coprocessor PRIVATE qlio::coprocessor qlio::dataset benchmark::benchmark)

add_executable(bench_scan_codec scan_codec_bench.cpp)
qlio_set_target_options(bench_scan_codec)
target_link_libraries(bench_scan_codec PRIVATE qlio::protocol qlio::coprocessor qlio::dataset benchmark::benchmark)

add_executable(bench_protocol protocol_bench.cpp)
qlio_set_target_options(bench_protocol)
target_link_libraries(bench_protocol PRIVATE qlio::protocol qlio::host benchmark::benchmark)
