#pragma once
// Checks shared by the plot and report tests: PNG headers, data files, gnuplot present.

#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "cli/process.hpp"

namespace qlio::test {

struct PngSize {
  uint32_t width = 0;
  uint32_t height = 0;
};

/// The width and height of a PNG: the 8-byte signature, then the IHDR chunk (length 13) first;
/// nullopt if the file is not a PNG.
inline std::optional<PngSize> png_size(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  const std::vector<unsigned char> b((std::istreambuf_iterator<char>(in)),
                                     std::istreambuf_iterator<char>());
  static const unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (b.size() < 8 + 8 + 13 + 4) return std::nullopt;
  for (int i = 0; i < 8; ++i) {
    if (b[i] != kSignature[i]) return std::nullopt;
  }
  auto be32 = [&](size_t at) {
    return (uint32_t{b[at]} << 24) | (uint32_t{b[at + 1]} << 16) | (uint32_t{b[at + 2]} << 8) |
           uint32_t{b[at + 3]};
  };
  if (be32(8) != 13 || std::string(b.begin() + 12, b.begin() + 16) != "IHDR") return std::nullopt;
  return PngSize{be32(16), be32(20)};
}

/// The rows of a whitespace-separated data file's text, '#' lines skipped.
inline std::vector<std::vector<double>> data_rows(const std::string& text) {
  std::vector<std::vector<double>> rows;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::vector<double> row;
    for (std::string f; fields >> f;) row.push_back(std::stod(f));
    rows.push_back(row);
  }
  return rows;
}

inline std::string read_file_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

inline bool have_gnuplot() { return cli::find_on_path("gnuplot").has_value(); }

#define QLIO_SKIP_WITHOUT_GNUPLOT()                                                   \
  do {                                                                                \
    if (!::qlio::test::have_gnuplot()) {                                              \
      GTEST_SKIP() << "gnuplot not found on PATH (apt-get install gnuplot-nox): the " \
                      "PNG checks need it";                                           \
    }                                                                                 \
  } while (0)

}  // namespace qlio::test
