#include "cli/run_report.hpp"

#include <fmt/format.h>

#include <iostream>
#include <sstream>

#include "captures/capture_report.hpp"
#include "cli/capture_command.hpp"
#include "cli/capture_plots.hpp"
#include "cli/plots.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "dataset/metrics.hpp"
#include "dataset/trajectory_io.hpp"

namespace qlio::cli {
namespace {

namespace fs = std::filesystem;

std::string fixed(const nlohmann::json& j, const char* key, int decimals) {
  if (!j.is_object() || !j.contains(key) || !j[key].is_number()) return "n/a";
  return fmt::format("{:.{}f}", j[key].get<double>(), decimals);
}

std::string text_of(const nlohmann::json& j, const char* key) {
  if (!j.is_object() || !j.contains(key)) return "n/a";
  return j[key].is_string() ? j[key].get<std::string>() : j[key].dump();
}

void table_row(std::ostream& md, const std::vector<std::string>& cells) {
  md << "|";
  for (const auto& c : cells) md << " " << c << " |";
  md << "\n";
}

void table_header(std::ostream& md, const std::vector<std::string>& headers) {
  table_row(md, headers);
  md << "|---|";
  for (size_t i = 1; i < headers.size(); ++i) md << "---:|";
  md << "\n";
}

void images(std::ostream& md, const std::vector<ReportImage>& list) {
  for (const auto& image : list) md << "![" << image.caption << "](" << image.path << ")\n\n";
}

void accuracy_section(std::ostream& md, const RunReportContent& c) {
  md << "## Accuracy\n\n";
  std::vector<std::pair<std::string, nlohmann::json>> rows;
  if (c.hil) {
    if (c.run.contains("accuracy")) rows.emplace_back("HIL (real time)", c.run["accuracy"]);
    const auto& virt = c.run.value("virtual_time", nlohmann::json::object());
    if (virt.contains("accuracy") && !virt["accuracy"].empty()) {
      rows.emplace_back("virtual time", virt["accuracy"]);
    }
  } else if (c.run.contains("accuracy")) {
    rows.emplace_back("run", c.run["accuracy"]);
  }
  if (rows.empty()) {
    md << (c.run.contains("accuracy_error")
               ? "No ATE: " + c.run["accuracy_error"].get<std::string>() + "\n\n"
               : std::string("No ground truth for this run: no ATE.\n\n"));
    return;
  }
  md << "ATE and RPE against the ground truth" +
            (c.ground_truth.empty() ? std::string() : " `" + c.ground_truth + "`") +
            ", the estimate aligned onto it (SE(3), Umeyama; see docs/metrics.md). RPE over " +
            fixed(rows.front().second, "rpe_delta_m", 1) + " m.\n\n";
  std::vector<std::string> headers{"run"};
  for (const auto& col : accuracy_columns()) headers.emplace_back(col.header);
  table_header(md, headers);
  for (const auto& [name, acc] : rows) {
    std::vector<std::string> cells{name};
    for (const auto& col : accuracy_columns()) cells.push_back(fixed(acc, col.key, col.decimals));
    table_row(md, cells);
  }
  md << "\n";
  if (c.run.contains("ate_ratio_hil_to_virtual")) {
    md << "ATE ratio HIL / virtual time: **" << fixed(c.run, "ate_ratio_hil_to_virtual", 4)
       << "**\n\n";
  }
}

void hil_section(std::ostream& md, const RunReportContent& c) {
  const auto& r = c.run;
  const auto& latency = r.value("latency_ms", nlohmann::json::object());
  const auto& virt = r.value("virtual_time", nlohmann::json::object());
  const auto& vlat = virt.value("latency_ms", nlohmann::json::object());
  const auto& link = r.value("link_emulator", nlohmann::json::object());
  md << "## Latency and link\n\n";
  md << "Latency: POSE_REQUEST sent to STATE_UPDATE received, per fused scan, on the "
        "co-processor.\n\n";
  table_header(md, {"figure", "HIL (real time)", "virtual time"});
  table_row(md, {"scans replayed / fused",
                 text_of(r, "scans_replayed") + " / " + text_of(r, "scans_fused"), ""});
  table_row(md, {"latency p50 [ms]", fixed(latency, "p50_ms", 2), fixed(vlat, "median_ms", 2)});
  table_row(md, {"latency p99 [ms]", fixed(latency, "p99_ms", 2), fixed(vlat, "p99_ms", 2)});
  table_row(md, {"latency max [ms]", fixed(latency, "max_ms", 2), fixed(vlat, "max_ms", 2)});
  nlohmann::json utilization_percent = nlohmann::json::object();
  if (link.contains("utilization") && link["utilization"].is_number()) {
    utilization_percent["u"] = 100.0 * link["utilization"].get<double>();
  }
  // The emulator's busy time over its whole life (start-up and drain included); the capture
  // analysis below divides by the first to the last frame, so it reads higher.
  table_row(md, {"link utilization [%] (link emulator, over its whole run)",
                 fixed(utilization_percent, "u", 2), ""});
  table_row(md, {"bits per frame (link emulator)", fixed(link, "bits_per_frame", 1), ""});
  md << "\n";
}

void linked_section(std::ostream& md, const nlohmann::json& r) {
  md << "## Link (virtual time)\n\n";
  table_header(md, {"figure", "value"});
  table_row(md, {"scans fused / dropped / abandoned / timed out",
                 text_of(r, "scans") + " / " + text_of(r, "scans_dropped") + " / " +
                     text_of(r, "scans_abandoned") + " / " + text_of(r, "scans_timed_out")});
  table_row(md, {"measurements per scan (mean)", fixed(r, "measurements_per_scan_mean", 1)});
  table_row(md, {"bytes per scan (mean)", fixed(r, "bytes_per_scan_mean", 1)});
  table_row(md, {"bits on the wire per scan (mean)", fixed(r, "wire_bits_per_scan_mean", 1)});
  table_row(md, {"bits per measurement", fixed(r, "bits_per_measurement", 3)});
  const auto& latency = r.value("latency_ms", nlohmann::json::object());
  table_row(md, {"latency p50 [ms]", fixed(latency, "median_ms", 2)});
  table_row(md, {"latency p99 [ms]", fixed(latency, "p99_ms", 2)});
  md << "\n";
}

void central_section(std::ostream& md, const nlohmann::json& r) {
  md << "## Run\n\n";
  table_header(md, {"figure", "value"});
  table_row(md, {"scans", text_of(r, "scans")});
  table_row(md, {"points per scan used (mean)", fixed(r, "points_used_mean", 1)});
  const auto stages = r.value("stages", nlohmann::json::object());
  const auto total = stages.value("total", nlohmann::json::object());
  table_row(md, {"time per scan median [ms]", fixed(total, "median_ms", 2)});
  table_row(md, {"time per scan p99 [ms]", fixed(total, "p99_ms", 2)});
  table_row(md, {"wall [s]", fixed(r, "wall_s", 2)});
  md << "\n";
}

/// The estimate in the ground truth's frame, aligned as the ATE aligns it.
common::Trajectory aligned(const common::Trajectory& gt, const common::Trajectory& est) {
  const auto m = dataset::evaluate_trajectory(gt, est, dataset::MetricsConfig{});
  return dataset::apply_alignment(m.S_gt_est, est);
}

}  // namespace

const std::vector<AccuracyColumn>& accuracy_columns() {
  static const std::vector<AccuracyColumn> columns{
      {"poses_matched", "poses matched", 0},
      {"path_length_m", "path [m]", 2},
      {"ate_trans_rmse_m", "ATE RMSE [m]", 4},
      {"ate_trans_max_m", "ATE max [m]", 4},
      {"ate_trans_percent_of_path", "ATE [% of path]", 3},
      {"ate_rot_rmse_deg", "ATE rot. RMSE [deg]", 3},
      {"rpe_trans_rmse_m", "RPE RMSE [m]", 4},
      {"rpe_rot_rmse_deg", "RPE rot. RMSE [deg]", 3},
  };
  return columns;
}

std::string run_report_markdown(const RunReportContent& c) {
  std::ostringstream md;
  const auto& r = c.run;
  md << "# qlio run report\n\n";
  table_header(md, {"run", "value"});
  table_row(md, {"kind", c.hil ? "hardware in the loop (--hil): processes over the link emulator"
                               : "virtual time (in-process)"});
  table_row(md, {"mode", text_of(r, "mode")});
  if (r.contains("link")) table_row(md, {"link", text_of(r, "link")});
  table_row(md, {"source", c.hil ? text_of(r, "bag") : text_of(r, "source")});
  table_row(md, {"profile", text_of(r, "profile")});
  table_row(md, {"outputs", "`" + c.out_dir + "`"});
  md << "\n";
  accuracy_section(md, c);
  md << "## Trajectory\n\n";
  if (c.trajectory_images.empty()) md << "No trajectory plot (see the notes).\n\n";
  images(md, c.trajectory_images);
  if (c.hil) {
    hil_section(md, c);
  } else if (r.contains("link")) {
    linked_section(md, r);
  } else {
    central_section(md, r);
  }
  if (!c.capture_path.empty()) {
    md << "## Capture\n\n";
    md << "What crossed the link, from the capture `" << c.capture_path
       << "` (`qlio capture analyze`; see docs/captures.md).\n\n";
    if (!c.capture_summary.empty()) md << "```\n" << c.capture_summary << "```\n\n";
    images(md, c.capture_images);
  }
  if (!c.notes.empty()) {
    md << "## Notes\n\n";
    for (const auto& n : c.notes) md << "- " << n << "\n";
    md << "\n";
  }
  return md.str();
}

fs::path write_run_report(const RunOptions& o) {
  const fs::path out(o.out_dir);
  const fs::path dir = common::make_output_dir(o.report_dir);
  RunReportContent c;
  c.hil = o.hil;
  c.out_dir = fs::absolute(out).lexically_normal().string();
  struct Estimate {
    std::string label, file_stem;
    fs::path path;
  };
  std::vector<Estimate> estimates;
  if (o.hil) {
    c.run = read_json_file(out / "report.json");
    c.ground_truth = c.run.value("ground_truth", std::string());
    estimates = {
        {"HIL estimate", "trajectory_hil", out / "host" / "trajectory.tum"},
        {"virtual-time estimate", "trajectory_virtual", out / "virtual" / "trajectory.tum"}};
  } else {
    c.run = read_json_file(out / "summary.json");
    if (!o.gt_path.empty()) {
      c.ground_truth = o.gt_path;
    } else if (fs::exists(out / "groundtruth.tum")) {
      c.ground_truth = (out / "groundtruth.tum").string();
    }
    estimates = {{"estimate", "trajectory_estimate", out / "trajectory.tum"}};
  }

  std::vector<Figure> figures;
  std::vector<TrajectoryCurve> curves;
  common::Trajectory gt;
  if (!c.ground_truth.empty()) {
    gt = dataset::read_trajectory(c.ground_truth);
    curves.push_back({"ground truth", "trajectory_groundtruth", gt});
  }
  for (const auto& [label, file_stem, path] : estimates) {
    if (!fs::exists(path)) {
      c.notes.push_back(fmt::format("no {}: {} is missing", label, path.string()));
      continue;
    }
    common::Trajectory est = dataset::read_tum(path);
    if (!gt.empty()) {
      try {
        est = aligned(gt, est);
      } catch (const common::InputError& e) {
        c.notes.push_back(fmt::format("{} not aligned onto the ground truth: {}", label, e.what()));
      }
    }
    curves.push_back({label, file_stem, std::move(est)});
  }
  const PlotConfig plot_config;
  figures.push_back(trajectory_figure(curves, plot_config));

  bool have_gnuplot = true;
  try {
    find_gnuplot();
  } catch (const common::InputError& e) {
    have_gnuplot = false;
    c.notes.push_back(fmt::format("no figures: {}", e.what()));
    std::cerr << fmt::format("qlio run --report: {}; the report has no figures\n", e.what());
  }
  if (have_gnuplot) {
    render_figures(figures, dir);
    c.trajectory_images.push_back({figures.front().title, "trajectory.png"});
  }

  if (o.hil && c.run.contains("capture")) {
    c.capture_path = c.run["capture"].get<std::string>();
    try {
      const captures::CaptureAnalysis analysis =
          analyze_capture_file(c.capture_path, c.run.value("link", std::string()));
      c.capture_summary = captures::format_summary(analysis);
      if (have_gnuplot) {
        const auto figures = capture_figures(analysis, plot_config);
        render_figures(figures, dir / "capture");
        for (const auto& f : figures)
          c.capture_images.push_back({f.title, "capture/" + f.name + ".png"});
      }
    } catch (const std::exception& e) {
      c.notes.push_back(fmt::format("capture {} not analysed: {}", c.capture_path, e.what()));
    }
  }
  const fs::path md = dir / "report.md";
  open_output(md) << run_report_markdown(c);
  return md;
}

}  // namespace qlio::cli
