// docs/links.md's sizing table must be what the code computes.

#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "sim_link/frame_timing.hpp"

namespace qlio::sim_link {
namespace {

std::vector<std::string> split_row(const std::string& line) {
  std::vector<std::string> cells;
  std::stringstream stream(line);
  std::string cell;
  std::getline(stream, cell, '|');  // before the first '|'
  while (std::getline(stream, cell, '|')) {
    const auto first = cell.find_first_not_of(' ');
    const auto last = cell.find_last_not_of(' ');
    cells.push_back(first == std::string::npos ? "" : cell.substr(first, last - first + 1));
  }
  return cells;
}

std::string row_for(const std::string& spec) {
  const MessageTiming t = message_timing(parse_link_spec(spec), 1500);
  char ms[32];
  std::snprintf(ms, sizeof ms, "%.3f", 1e3 * t.delivery_s);
  return spec + " | " + std::to_string(t.frames) + " | " + std::to_string(t.fc_frames) + " | " +
         std::to_string(t.wire_bits) + " | " + std::to_string(t.data_bytes) + " | " + ms;
}

TEST(SizingTable, DocsMatchTheCode) {
  std::ifstream docs(std::string(QLIO_SOURCE_DIR) + "/docs/links.md");
  ASSERT_TRUE(docs.good()) << "docs/links.md not found";
  std::string line;
  bool inside = false;
  int rows = 0;
  while (std::getline(docs, line)) {
    if (line.find("<!-- sizing-table:begin -->") != std::string::npos) inside = true;
    if (line.find("<!-- sizing-table:end -->") != std::string::npos) break;
    if (!inside || line.rfind("| ", 0) != 0 || line.rfind("| link ", 0) == 0) continue;
    const std::vector<std::string> cells = split_row(line);
    ASSERT_EQ(cells.size(), 6u) << line;
    std::string documented = cells[0];
    for (std::size_t i = 1; i < cells.size(); ++i) documented += " | " + cells[i];
    EXPECT_EQ(documented, row_for(cells[0]));
    ++rows;
  }
  EXPECT_EQ(rows, 9);
}

}  // namespace
}  // namespace qlio::sim_link
