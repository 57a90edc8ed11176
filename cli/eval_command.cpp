#include "cli/commands.hpp"
#include "common/error.hpp"

namespace qlio::cli {

void add_eval_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("eval", "(placeholder until implemented)");
  cmd->callback([] { throw common::InputError("qlio eval: not implemented yet"); });
}

}  // namespace qlio::cli
