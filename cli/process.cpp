#include "cli/process.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <ranges>
#include <thread>
#include <utility>

#include "common/error.hpp"
#include "link/parent_lifetime.hpp"

extern char** environ;

namespace qlio::cli {

std::string shell_quote(const std::string& s) {
  if (s.find_first_of(" '\"\\$`") == std::string::npos && !s.empty()) return s;
  std::string q = "'";
  for (const char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

std::string command_line(const std::string& binary, const std::vector<std::string>& args) {
  std::string line = shell_quote(binary);
  for (const auto& a : args) line += " " + shell_quote(a);
  return line;
}

std::string this_executable() {
  std::error_code ec;
  const auto p = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::string("qlio") : p.string();
}

namespace {

/// The last `max_lines` non-empty lines of a text file (at most its last 4 KiB), each indented
/// two spaces and joined by "\n"; empty if it cannot be read.
std::string file_tail(const std::filesystem::path& path, std::size_t max_lines) {
  constexpr std::streamoff kTailBytes = 4096;
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) return {};
  const std::streamoff size = in.tellg();
  if (size < 0) return {};
  const std::streamoff start = size > kTailBytes ? size - kTailBytes : 0;
  in.seekg(start);
  std::string text(static_cast<size_t>(size - start), '\0');
  in.read(text.data(), static_cast<std::streamsize>(text.size()));
  text.resize(static_cast<size_t>(in.gcount()));
  std::vector<std::string> lines;
  bool partial = start > 0;  // the first line read may be the end of a longer one
  for (const auto part : std::views::split(text, '\n')) {
    if (std::exchange(partial, false)) continue;
    std::string line(part.begin(), part.end());
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") != std::string::npos) lines.push_back("  " + line);
  }
  const size_t first = lines.size() > max_lines ? lines.size() - max_lines : 0;
  std::string joined;
  for (size_t i = first; i < lines.size(); ++i) joined += (i > first ? "\n" : "") + lines[i];
  return joined;
}

}  // namespace

ChildProcess::ChildProcess(const std::string& program, const std::vector<std::string>& args,
                           const std::filesystem::path& log_path)
    : name_(std::filesystem::path(program).filename().string()), log_path_(log_path) {
  std::vector<std::string> argv_strings{program};
  argv_strings.insert(argv_strings.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_strings) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, log_path.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  posix_spawn_file_actions_addclose(&actions, STDIN_FILENO);
  // Our environment, and our pid for the link tools and daemons to end with us
  // (link::end_with_parent).
  const std::string tie = fmt::format("{}=", link::kParentPidVariable);
  std::vector<std::string> env_strings;
  for (char** e = environ; *e != nullptr; ++e) {
    if (!std::string_view(*e).starts_with(tie)) env_strings.emplace_back(*e);
  }
  env_strings.push_back(tie + std::to_string(::getpid()));
  std::vector<char*> envp;
  for (auto& e : env_strings) envp.push_back(e.data());
  envp.push_back(nullptr);
  const int rc = posix_spawn(&pid_, program.c_str(), &actions, nullptr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) {
    pid_ = -1;
    throw common::InputError(fmt::format("cannot start {}: {}", program, std::strerror(rc)));
  }
}

ChildProcess::~ChildProcess() {
  if (pid_ > 0 && !exit_code_) {
    ::kill(pid_, SIGKILL);
    int status = 0;
    ::waitpid(pid_, &status, 0);
  }
}

std::optional<int> ChildProcess::wait_for(std::chrono::milliseconds timeout) {
  if (exit_code_ || pid_ <= 0) return exit_code_;
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    int status = 0;
    const pid_t done = ::waitpid(pid_, &status, WNOHANG);
    if (done == pid_) {
      exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      return exit_code_;
    }
    if (std::chrono::steady_clock::now() >= deadline) return std::nullopt;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

void ChildProcess::signal(int signal_number) {
  if (pid_ > 0 && !exit_code_) ::kill(pid_, signal_number);
}

bool ChildProcess::running() { return !wait_for(std::chrono::milliseconds(0)).has_value(); }

std::string ChildProcess::see_log() const { return cli::see_log(log_path_, 3); }

std::string see_log(const std::filesystem::path& log, std::size_t max_lines) {
  const std::string tail = file_tail(log, max_lines);
  if (tail.empty()) return fmt::format("(see {})", log.string());
  return fmt::format("(see {}; its last lines:\n{})", log.string(), tail);
}

std::vector<std::filesystem::path> path_directories() {
  std::vector<std::filesystem::path> dirs;
  if (const char* path = std::getenv("PATH")) {
    std::string_view rest(path);
    while (!rest.empty()) {
      const auto colon = rest.find(':');
      dirs.emplace_back(std::string(rest.substr(0, colon)));
      rest = colon == std::string_view::npos ? std::string_view{} : rest.substr(colon + 1);
    }
  }
  return dirs;
}

std::optional<std::string> find_on_path(const std::string& name) {
  for (const auto& dir : path_directories()) {
    const auto candidate = dir / name;
    if (::access(candidate.c_str(), X_OK) == 0) return candidate.string();
  }
  return std::nullopt;
}

std::string find_tool(const std::string& name, const std::string& build_folder) {
  std::vector<std::filesystem::path> candidates;
  if (const char* dir = std::getenv("QLIO_BIN_DIR")) candidates.emplace_back(dir);
  const auto self_dir = std::filesystem::path(this_executable()).parent_path();
  candidates.push_back(self_dir.parent_path() / build_folder);  // build tree: <build>/cli/qlio
  candidates.push_back(self_dir);                               // installed side by side
  const auto path = path_directories();
  candidates.insert(candidates.end(), path.begin(), path.end());
  std::string tried;
  for (const auto& dir : candidates) {
    const auto candidate = dir / name;
    if (::access(candidate.c_str(), X_OK) == 0) return candidate.string();
    tried += (tried.empty() ? "" : ", ") + dir.string();
  }
  throw common::InputError(
      fmt::format("cannot find {} (looked in {}; build it, or set QLIO_BIN_DIR)", name, tried));
}

}  // namespace qlio::cli
