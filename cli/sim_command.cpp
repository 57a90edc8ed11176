#include "cli/commands.hpp"
#include "common/error.hpp"

namespace qlio::cli {

void add_sim_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("sim", "(placeholder until implemented)");
  cmd->callback([] { throw common::InputError("qlio sim: not implemented yet"); });
}

}  // namespace qlio::cli
