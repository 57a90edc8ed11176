#pragma once
// Helpers shared by every test binary: scratch files and running the `qlio` front command.

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

namespace qlio::test {

/// A scratch directory removed with everything in it at the end of the test.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = std::filesystem::temp_directory_path() /
            ("qlio-test-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path file(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

/// The whole file as it is on disk ("" when it cannot be opened).
inline std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// The lines of a text file, without their line ends.
inline std::vector<std::string> read_lines(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

/// A fresh file path in a directory named after the running test (tests may run in parallel),
/// inside this process's scratch directory, removed with everything in it when the process exits.
inline std::filesystem::path scratch_path(const std::string& prefix, const std::string& file_name) {
  static const TempDir root;
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::filesystem::path dir = root.path() / (prefix + "_" + std::string(info->name()));
  std::filesystem::create_directories(dir);
  return dir / file_name;
}

/// What one `qlio ...` invocation returned and printed.
struct CliRun {
  int code = 0;
  std::string out;
  std::string err;
};

}  // namespace qlio::test
