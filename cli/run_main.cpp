#include <exception>
#include <iostream>

#include "cli/commands.hpp"
#include "common/error.hpp"

namespace qlio::cli {

int run_main(int argc, char** argv) {
  CLI::App app{"qlio: quantized LiDAR-inertial odometry over a hardware-in-the-loop link"};
  app.require_subcommand(1);
  add_sim_command(app);
  add_eval_command(app);
  add_inspect_command(app);
  add_run_command(app);
  add_sweep_command(app);
  add_capture_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const common::InputError& e) {
    std::cerr << "qlio: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "qlio: internal error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}

}  // namespace qlio::cli
