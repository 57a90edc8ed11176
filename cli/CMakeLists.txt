qlio_add_library(cli)
find_package(Threads REQUIRED)
target_link_libraries(qlio_cli PUBLIC qlio::captures qlio::pipeline qlio::dataset qlio::common CLI11::CLI11 nlohmann_json::nlohmann_json
  fmt::fmt spdlog::spdlog yaml-cpp Threads::Threads)
add_executable(qlio main/qlio_main.cpp)
qlio_set_target_options(qlio)
target_link_libraries(qlio PRIVATE qlio::cli)
