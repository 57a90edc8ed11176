# Benchmark runners (Google Benchmark); see bench/README.md for how to run and read them.
add_executable(bench_sim sim_bench.cpp)
qlio_set_target_options(bench_sim)
target_link_libraries(bench_sim PRIVATE qlio::dataset benchmark::benchmark)
