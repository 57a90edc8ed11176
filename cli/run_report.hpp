#pragma once
// `qlio run ... --report DIR`: a Markdown report of one run (DIR/report.md) with the ATE table,
// the trajectory plot and, for --hil runs, the link figures and the capture's analysis and plots.
// Image links are relative to DIR, so the folder can be moved as a whole.

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/run_support.hpp"

namespace qlio::cli {

/// An image of the report: caption and path relative to the report directory.
struct ReportImage {
  std::string caption;
  std::string path;
};

/// What report.md is made of.
struct RunReportContent {
  bool hil = false;
  /// summary.json of a virtual-time run, or report.json of a --hil run.
  nlohmann::json run;
  std::string out_dir;       ///< where the run wrote its outputs
  std::string ground_truth;  ///< the ground-truth file, empty if none
  std::vector<ReportImage> trajectory_images;
  /// The capture's analysis (--hil): its summary (captures::format_summary) and figures.
  std::string capture_path;
  std::string capture_summary;
  std::vector<ReportImage> capture_images;
  std::vector<std::string> notes;  ///< what could not be made, and why
};

/// The columns of the ATE table: the accuracy JSON's key, the header, the decimals printed.
struct AccuracyColumn {
  const char* key;
  const char* header;
  int decimals;
};
const std::vector<AccuracyColumn>& accuracy_columns();

/// report.md's text.
std::string run_report_markdown(const RunReportContent& content);

/// Writes DIR/report.md (and its figures) for the run `o` that has just written its outputs in
/// o.out_dir; returns the report's path.
std::filesystem::path write_run_report(const RunOptions& o);

}  // namespace qlio::cli
