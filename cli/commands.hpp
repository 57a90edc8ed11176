#pragma once

// Forward-declared: the tests and `qlio`'s main call run_main without parsing CLI11's header (4.7 s
// of compile time per source); the commands' sources include <CLI/CLI.hpp> themselves.
namespace CLI {
class App;
}  // namespace CLI

namespace qlio::cli {

// Each `qlio` subcommand registers itself on the front command; its callback runs the job and
// throws common::InputError (reported as "qlio <cmd>: error: ...", exit 2) on bad input.
void add_sim_command(CLI::App& app);
void add_eval_command(CLI::App& app);
void add_inspect_command(CLI::App& app);
void add_run_command(CLI::App& app);
void add_sweep_command(CLI::App& app);
void add_capture_command(CLI::App& app);

/// Runs the front command with the given arguments; returns the process exit code.
int run_main(int argc, char** argv);

}  // namespace qlio::cli
