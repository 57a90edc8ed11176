#include <fmt/format.h>

#include <exception>

#include "daemons/daemon_main.hpp"
#include "daemons/tools/daemon_options.hpp"
#include "link/parent_lifetime.hpp"

int main(int argc, char** argv) {
  qlio::link::end_with_parent();
  CLI::App app{
      "qlio-coprocessor: the QLIO coprocessor node over a real link, replaying a dataset in real "
      "time"};
  qlio::daemons::DaemonOptions options;
  qlio::daemons::add_daemon_options(app, options);
  CLI11_PARSE(app, argc, argv);
  try {
    return qlio::daemons::run_coprocessor_daemon(options);
  } catch (const std::exception& e) {
    fmt::print(stderr, "qlio-coprocessor: {}\n", e.what());
    return 1;
  }
}
