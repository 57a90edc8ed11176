#pragma once
// Child processes of the front command: the sweep's runs and the HIL run's daemons.

#include <sys/types.h>

#include <chrono>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace qlio::cli {

/// s quoted for /bin/sh when it needs it.
std::string shell_quote(const std::string& s);
/// binary and args as one shell command line.
std::string command_line(const std::string& binary, const std::vector<std::string>& args);
/// The path of the running executable (/proc/self/exe), "qlio" if unknown.
std::string this_executable();

/// A program started with posix_spawn, stdout and stderr into a log file. The destructor kills a
/// child still running (SIGKILL) and reaps it.
class ChildProcess {
 public:
  /// Throws common::InputError naming the program when it cannot be started.
  ChildProcess(const std::string& program, const std::vector<std::string>& args,
               const std::filesystem::path& log_path);
  ~ChildProcess();
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  /// Waits up to `timeout` for the exit; the exit code (128 + signal when killed by one), or
  /// nullopt if it is still running.
  std::optional<int> wait_for(std::chrono::milliseconds timeout);
  void signal(int signal_number);
  bool running();
  const std::string& name() const { return name_; }
  const std::filesystem::path& log_path() const { return log_path_; }
  /// see_log(its log, 3 lines).
  std::string see_log() const;

 private:
  std::string name_;
  std::filesystem::path log_path_;
  pid_t pid_ = -1;
  std::optional<int> exit_code_;
};

/// "(see LOG; its last lines:\n  ...)" with the log's last `max_lines` non-empty lines (read from
/// its last 4 KiB), or "(see LOG)" when it has none: a child's own error on the terminal, not
/// only in its log.
std::string see_log(const std::filesystem::path& log, std::size_t max_lines);

/// The directories of $PATH, in order.
std::vector<std::filesystem::path> path_directories();
/// The first executable `name` in $PATH, nullopt if none.
std::optional<std::string> find_on_path(const std::string& name);

/// A sibling program of this executable: QLIO_BIN_DIR/name, then the build tree's
/// <build>/<folder>/name next to <build>/cli/qlio, then this executable's directory, then PATH.
/// Throws common::InputError naming the places looked in.
std::string find_tool(const std::string& name, const std::string& build_folder);

}  // namespace qlio::cli
