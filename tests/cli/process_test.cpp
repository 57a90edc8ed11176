// Child processes of the front command: their log, exit code, and the tie to this process that
// makes the link tools and daemons end with it (link::end_with_parent).

#include "cli/process.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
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

// A grandchild is not tied to our child's parent: end_with_parent takes the variable away.
TEST(ChildProcess, EndWithParentKeepsTheTieToItself) {
  ASSERT_EQ(::setenv(link::kParentPidVariable, std::to_string(::getppid()).c_str(), 1), 0);
  link::end_with_parent();  // our parent is alive: nothing happens to us
  EXPECT_EQ(std::getenv(link::kParentPidVariable), nullptr);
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
