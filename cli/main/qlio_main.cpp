#include "cli/commands.hpp"
#include "link/parent_lifetime.hpp"

int main(int argc, char** argv) {
  qlio::link::end_with_parent();  // the virtual-time run of `qlio run --hil` ends with it
  return qlio::cli::run_main(argc, argv);
}
