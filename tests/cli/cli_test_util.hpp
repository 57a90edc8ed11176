#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "cli/commands.hpp"
#include "tests/test_util.hpp"

namespace qlio::test {

/// A JSON file the run wrote (summary.json, report.json, ...), parsed.
inline nlohmann::json read_json(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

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

/// The shipped profile config/NAME.yaml with each edit's first text replaced by its second (an
/// edit whose text is missing fails the test), for runs of a variant of it.
inline std::string edited_profile(const std::string& name,
                                  const std::vector<std::pair<std::string, std::string>>& edits) {
  std::ifstream in(std::string(QLIO_SOURCE_DIR) + "/config/" + name + ".yaml");
  std::stringstream text;
  text << in.rdbuf();
  std::string yaml = text.str();
  for (const auto& [from, to] : edits) {
    const auto at = yaml.find(from);
    EXPECT_NE(at, std::string::npos) << name << ".yaml has no '" << from << "'";
    if (at != std::string::npos) yaml.replace(at, from.size(), to);
  }
  return yaml;
}

}  // namespace qlio::test
