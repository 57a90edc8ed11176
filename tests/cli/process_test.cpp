// Child processes of the front command: their log, exit code, and the tie to this process that
// makes the link tools and daemons end with it (link::end_with_parent).

#include "cli/process.hpp"

#include <gtest/gtest.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "link/parent_lifetime.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {
namespace {

std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

TEST(ChildProcess, TheChildIsToldOurPidAndItsOutputGoesToTheLog) {
  TempDir dir;
  const auto log = dir.path() / "child.log";
  cli::ChildProcess child("/bin/sh", {"-c", "echo \"parent=$QLIO_PARENT_PID\"; exit 3"}, log);
  EXPECT_EQ(child.wait_for(std::chrono::seconds(10)), 3);
  EXPECT_EQ(read_text(log), "parent=" + std::to_string(::getpid()) + "\n");
}

/// In a forked child: sets QLIO_PARENT_PID to `parent_pid`, calls end_with_parent and exits
/// with 0 if its death signal is SIGTERM and the variable is gone, else 1. The child's end.
int end_with_parent_in_child(pid_t parent_pid) {
  const pid_t child = ::fork();
  if (child == 0) {
    ::setenv(link::kParentPidVariable, std::to_string(parent_pid).c_str(), 1);
    link::end_with_parent();
    int signal_number = 0;
    ::prctl(PR_GET_PDEATHSIG, &signal_number);
    ::_exit(signal_number == SIGTERM && std::getenv(link::kParentPidVariable) == nullptr ? 0 : 1);
  }
  int status = 0;
  ::waitpid(child, &status, 0);
  return status;
}

// Tied to a live parent: the death signal is set, the variable is not passed on. Given a parent
// that is gone already: the process stops at once (SIGTERM).
TEST(ChildProcess, EndWithParentTiesToALiveParentAndStopsForADeadOne) {
  const int tied = end_with_parent_in_child(::getpid());
  ASSERT_TRUE(WIFEXITED(tied));
  EXPECT_EQ(WEXITSTATUS(tied), 0);

  const pid_t gone = ::fork();
  if (gone == 0) ::_exit(0);
  ::waitpid(gone, nullptr, 0);  // reaped: its pid names no process now
  const int stopped = end_with_parent_in_child(gone);
  ASSERT_TRUE(WIFSIGNALED(stopped));
  EXPECT_EQ(WTERMSIG(stopped), SIGTERM);
}

TEST(ChildProcess, SeeLogQuotesTheLastLines) {
  TempDir dir;
  const auto log = dir.path() / "x.log";
  std::ofstream(log) << "one\n\ntwo\nthree\n";
  EXPECT_EQ(cli::see_log(log, 2), "(see " + log.string() + "; its last lines:\n  two\n  three)");
  EXPECT_EQ(cli::see_log(dir.path() / "missing.log", 2),
            "(see " + (dir.path() / "missing.log").string() + ")");
}

}  // namespace
}  // namespace qlio::test
