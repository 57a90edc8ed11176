// `qlio run ... --report DIR`: report.md's ATE table carries the run's own JSON figures, its image
// links resolve inside DIR, and the trajectory plot's data are the run's trajectory files.

#include "cli/run_report.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/plots.hpp"
#include "dataset/trajectory_io.hpp"
#include "tests/cli/cli_test_util.hpp"
#include "tests/cli/plot_test_util.hpp"

namespace qlio::test {
namespace {

namespace fs = std::filesystem;

std::vector<std::string> cells_of(const std::string& line) {
  std::vector<std::string> cells;
  std::string cell;
  for (size_t i = 1; i < line.size(); ++i) {
    if (line[i] == '|') {
      const auto b = cell.find_first_not_of(' ');
      const auto e = cell.find_last_not_of(' ');
      cells.push_back(b == std::string::npos ? "" : cell.substr(b, e - b + 1));
      cell.clear();
    } else {
      cell += line[i];
    }
  }
  return cells;
}

/// The ATE table of report.md: row name -> header -> cell.
std::map<std::string, std::map<std::string, std::string>> ate_table(const std::string& md) {
  std::istringstream in(md);
  std::vector<std::string> headers;
  std::map<std::string, std::map<std::string, std::string>> table;
  bool in_accuracy = false;
  for (std::string line; std::getline(in, line);) {
    if (line.starts_with("## ")) in_accuracy = line == "## Accuracy";
    if (!in_accuracy || !line.starts_with("|")) continue;
    const auto cells = cells_of(line);
    if (headers.empty()) {
      headers = cells;
    } else if (!cells.empty() && !cells[0].starts_with("---")) {
      for (size_t i = 1; i < cells.size() && i < headers.size(); ++i) {
        table[cells[0]][headers[i]] = cells[i];
      }
    }
  }
  return table;
}

/// Every accuracy column of the row equals the JSON value to the printed decimals.
void expect_row_matches(const std::map<std::string, std::string>& row,
                        const nlohmann::json& accuracy, const std::string& name) {
  ASSERT_EQ(row.size(), cli::accuracy_columns().size()) << name;
  for (const auto& col : cli::accuracy_columns()) {
    ASSERT_TRUE(row.contains(col.header)) << name << ": " << col.header;
    ASSERT_TRUE(accuracy.contains(col.key)) << col.key;
    if (accuracy[col.key].is_null()) {  // NaN in the JSON: e.g. no RPE pair on a short path
      EXPECT_EQ(row.at(col.header), "n/a") << name << ": " << col.key;
      continue;
    }
    const double printed = std::stod(row.at(col.header));
    const double half_unit = 0.5 * std::pow(10.0, -col.decimals) * (1 + 1e-9);
    EXPECT_NEAR(printed, accuracy[col.key].get<double>(), half_unit) << name << ": " << col.key;
  }
}

/// The image links of a Markdown text: the targets of `![caption](target)`. (Scanned by hand:
/// std::regex trips GCC 12's -Wmaybe-uninitialized under the sanitizers.)
std::vector<std::string> image_links(const std::string& md) {
  std::vector<std::string> links;
  for (std::size_t at = md.find("!["); at != std::string::npos; at = md.find("![", at + 2)) {
    const std::size_t close = md.find("](", at + 2);
    if (close == std::string::npos || md.find('\n', at) < close) continue;
    const std::size_t end = md.find(')', close + 2);
    if (end == std::string::npos || end == close + 2) continue;
    links.push_back(md.substr(close + 2, end - close - 2));
  }
  return links;
}

void expect_images_resolve(const std::vector<std::string>& links, const fs::path& dir) {
  const cli::PlotConfig defaults;
  for (const auto& link : links) {
    EXPECT_TRUE(fs::path(link).is_relative()) << link;
    const auto size = png_size(dir / link);
    ASSERT_TRUE(size) << link << " is not a PNG in " << dir;
    EXPECT_EQ(size->width, static_cast<uint32_t>(defaults.width_px));
    EXPECT_EQ(size->height, static_cast<uint32_t>(defaults.height_px));
  }
}

/// The positions of a trajectory plot's data file by stamp [ns] (seconds with 9 decimals).
std::map<int64_t, Eigen::Vector3d> plotted(const fs::path& dat) {
  std::map<int64_t, Eigen::Vector3d> by_stamp;
  std::istringstream in(read_file_text(dat));
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string t;
    Eigen::Vector3d p;
    fields >> t >> p.x() >> p.y() >> p.z();
    const auto dot = t.find('.');
    EXPECT_EQ(t.size() - dot, 10u) << t;
    by_stamp[std::stoll(t.substr(0, dot)) * 1'000'000'000 + std::stoll(t.substr(dot + 1))] = p;
  }
  return by_stamp;
}

// A short virtual-time run in-process: the report's ATE table is summary.json's, the trajectory
// plot shows the ground truth as written and the estimate aligned onto it (every plotted pose
// within the run's ATE max of the ground truth at its stamp).
TEST(RunReport, VirtualTimeRunReportsItsSummaryAndTrajectory) {
  QLIO_SKIP_WITHOUT_GNUPLOT();
  TempDir dir;
  const auto out = dir.path() / "run";
  const auto report_dir = dir.path() / "report";
  const CliRun run =
      run_qlio({"run", "--source", "sim:day02", "--profile", "mcd-livox", "--duration", "3",
                "--out", out.string(), "--report", report_dir.string(), "--quiet"});
  ASSERT_EQ(run.code, 0) << run.err;
  EXPECT_NE(run.out.find((report_dir / "report.md").string()), std::string::npos) << run.out;
  const auto summary = read_json(out / "summary.json");
  ASSERT_TRUE(summary.contains("accuracy")) << summary.dump(2);
  const std::string md = read_file_text(report_dir / "report.md");
  const auto table = ate_table(md);
  ASSERT_EQ(table.size(), 1u) << md;
  ASSERT_TRUE(table.contains("run")) << md;
  expect_row_matches(table.at("run"), summary["accuracy"], "run");

  const auto links = image_links(md);
  ASSERT_EQ(links.size(), 1u) << md;
  EXPECT_EQ(links[0], "trajectory.png");
  expect_images_resolve(links, report_dir);
  EXPECT_TRUE(fs::exists(report_dir / "trajectory.gp"));

  const auto gt = dataset::read_tum(out / "groundtruth.tum");
  const auto gt_plotted = plotted(report_dir / "trajectory_groundtruth.dat");
  ASSERT_EQ(gt_plotted.size(), gt.size());
  for (const auto& p : gt) {
    ASSERT_TRUE(gt_plotted.contains(p.stamp.ns));
    EXPECT_EQ(gt_plotted.at(p.stamp.ns), p.T_world_body.translation());
  }
  const auto est = dataset::read_tum(out / "trajectory.tum");
  const auto est_plotted = plotted(report_dir / "trajectory_estimate.dat");
  ASSERT_EQ(est_plotted.size(), est.size());
  const double ate_max_m = summary["accuracy"]["ate_trans_max_m"].get<double>();
  size_t compared = 0;
  for (const auto& [ns, p] : est_plotted) {
    if (!gt_plotted.contains(ns)) continue;
    EXPECT_LE((p - gt_plotted.at(ns)).norm(), ate_max_m + 1e-9) << ns;
    ++compared;
  }
  EXPECT_EQ(compared, summary["accuracy"]["poses_matched"].get<size_t>());
}

// A report directory that cannot be made is an input error naming it, before the run.
TEST(RunReport, UnwritableReportDirectoryIsNamed) {
  TempDir dir;
  const auto blocker = dir.path() / "file";
  std::ofstream(blocker) << "x";
  const CliRun run = run_qlio({"run", "--source", "sim:day02", "--profile", "mcd-livox",
                               "--duration", "1", "--out", (dir.path() / "run").string(),
                               "--report", (blocker / "report").string(), "--quiet"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find((blocker / "report").string()), std::string::npos) << run.err;
  EXPECT_FALSE(fs::exists(dir.path() / "run" / "summary.json"));
}

}  // namespace
}  // namespace qlio::test
