#include <fmt/format.h>
#include <fmt/ranges.h>

#include <CLI/CLI.hpp>
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "common/error.hpp"

namespace qlio::cli {
namespace {

/// CLI11 answers a misspelled command with "A subcommand is required"; this names the word and
/// the commands there are. Walks the leading words down the command tree.
void check_command_words(const CLI::App& app, int argc, char** argv) {
  const CLI::App* at = &app;
  std::string path;  // the command words so far
  for (int i = 1; i < argc && at->get_require_subcommand_min() > 0; ++i) {
    const std::string word = argv[i];
    if (word.starts_with("-")) return;
    const CLI::App* next = nullptr;
    std::vector<std::string> names;
    for (const CLI::App* sub : at->get_subcommands({})) {
      names.push_back(sub->get_name());
      if (sub->get_name() == word) next = sub;
    }
    if (next == nullptr) {
      throw common::InputError(
          fmt::format("{}unknown command '{}' (commands: {})", path, word, fmt::join(names, ", ")));
    }
    at = next;
    path += word + ": ";
  }
}

}  // namespace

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
    check_command_words(app, argc, argv);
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
