#pragma once

#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "tests/test_util.hpp"

namespace qlio::test {

/// Runs `qlio <args...>` in-process, capturing its exit code, stdout and stderr.
inline CliRun run_qlio(std::vector<std::string> args) {
  args.insert(args.begin(), "qlio");
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  testing::internal::CaptureStdout();
  testing::internal::CaptureStderr();
  CliRun run;
  run.code = cli::run_main(static_cast<int>(args.size()), argv.data());
  run.out = testing::internal::GetCapturedStdout();
  run.err = testing::internal::GetCapturedStderr();
  return run;
}

}  // namespace qlio::test
