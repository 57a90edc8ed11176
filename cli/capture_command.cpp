// qlio capture analyze FILE [--link SPEC] [--json] [--csv FILE] [--scans] [--plots DIR]
// qlio capture compare A B [--link-a SPEC] [--link-b SPEC] [--json] [--plots DIR]

#include "cli/capture_command.hpp"

#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "captures/capture_report.hpp"
#include "cli/capture_plots.hpp"
#include "cli/commands.hpp"
#include "cli/run_support.hpp"
#include "common/error.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::cli {
namespace fs = std::filesystem;

std::string capture_link_spec(const fs::path& capture, const std::string& spec) {
  if (!spec.empty()) return spec;
  for (const char* name : {"report.json", "link_report.json"}) {
    const fs::path report = capture.parent_path() / name;
    if (!fs::exists(report)) continue;
    std::ifstream in(report);
    const nlohmann::json j = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
    if (j.is_object() && j.contains("link") && j["link"].is_string()) {
      return j["link"].get<std::string>();
    }
  }
  throw common::InputError(fmt::format(
      "{}: the link's rates are not in a capture: give --link SPEC (e.g. can:1M, canfd:1M/5M, "
      "uart:921600, spi:10M), or keep the run's report.json next to the capture",
      capture.string()));
}

captures::CaptureAnalysis analyze_capture_file(const fs::path& capture, const std::string& spec,
                                               const captures::AnalysisConfig& base,
                                               std::string_view link_option) {
  const std::string link_spec = capture_link_spec(capture, spec);
  captures::AnalysisConfig config = base;
  config.link = parse_link_option(link_option, link_spec);
  try {
    const captures::CaptureInput input = captures::read_capture(capture.string());
    return captures::analyze(input, config);
  } catch (const link::CaptureError& e) {
    throw common::InputError(e.what());
  } catch (const std::invalid_argument& e) {
    throw common::InputError(fmt::format("{}: {}", capture.string(), e.what()));
  }
}

namespace {

struct AnalyzeOptions {
  std::string file, link, csv, plots;
  bool json = false, scans = false;
};

struct CompareOptions {
  std::string a, b, link_a, link_b, plots;
  bool json = false;
};

/// A capture that gave no QLIO message at all is an error (after its summary is printed): the
/// link spec is wrong, or it is not a capture of this protocol.
void require_messages(const captures::CaptureAnalysis& a, const std::string& file) {
  if (a.totals.messages > 0) return;
  throw common::InputError(
      a.totals.frames == 0
          ? fmt::format("{}: no frames of a {} link in the capture", file, a.link)
          : fmt::format("{}: no QLIO message decoded from its {} frames ({} problems): is the "
                        "link {} right?",
                        file, a.totals.frames, a.problems.total(), a.link));
}

void run_analyze(const AnalyzeOptions& o) {
  const captures::CaptureAnalysis analysis = analyze_capture_file(o.file, o.link);
  if (!o.csv.empty()) open_output(o.csv) << captures::format_scan_csv(analysis);
  if (!o.plots.empty()) write_capture_plots(analysis, o.plots);
  if (o.json) {
    std::cout << captures::to_json(analysis).dump(2) << "\n";
  } else {
    std::cout << captures::format_summary(analysis);
    if (o.scans) std::cout << "\n" << captures::format_scan_table(analysis);
  }
  require_messages(analysis, o.file);
}

void run_compare(const CompareOptions& o) {
  const captures::CaptureAnalysis a = analyze_capture_file(o.a, o.link_a, {}, "--link-a");
  const captures::CaptureAnalysis b = analyze_capture_file(o.b, o.link_b, {}, "--link-b");
  require_messages(a, o.a);
  require_messages(b, o.b);
  const captures::CaptureComparison c = captures::compare(a, b);
  if (!o.plots.empty()) {
    render_figures({compare_figure(c, fs::path(o.a).filename().string() + " (" + a.link + ")",
                                   fs::path(o.b).filename().string() + " (" + b.link + ")", {})},
                   o.plots);
  }
  if (o.json) {
    std::cout << captures::to_json(c).dump(2) << "\n";
    return;
  }
  std::cout << captures::format_comparison(c);
}

}  // namespace

void add_capture_command(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "capture", "analyse link captures: bits per scan, overhead, utilization, latency");
  cmd->require_subcommand(1);

  auto analyze = std::make_shared<AnalyzeOptions>();
  auto* a = cmd->add_subcommand("analyze", "reassemble and decode one capture, report per scan");
  a->add_option("file", analyze->file, "capture: pcap (CAN), candump -L log, pcapng (UART, SPI)")
      ->required()
      ->check(CLI::ExistingFile);
  a->add_option("--link", analyze->link,
                "link spec (can:1M, canfd:1M/5M, uart:921600, spi:10M); default: the \"link\" "
                "of report.json next to the capture");
  a->add_flag("--json", analyze->json, "print the whole analysis as JSON");
  a->add_option("--csv", analyze->csv, "write the per-scan rows as CSV to this file");
  a->add_flag("--scans", analyze->scans, "print the per-scan table after the summary");
  a->add_option("--plots", analyze->plots,
                "draw PNGs into this directory (gnuplot): bits per scan, utilization, latency "
                "histogram, measurements per rQ bucket; .dat and .gp kept next to them");
  a->callback([analyze] { run_analyze(*analyze); });

  auto compare = std::make_shared<CompareOptions>();
  auto* c = cmd->add_subcommand("compare", "the same scans in two captures side by side");
  c->add_option("a", compare->a, "capture A")->required()->check(CLI::ExistingFile);
  c->add_option("b", compare->b, "capture B")->required()->check(CLI::ExistingFile);
  c->add_option("--link-a", compare->link_a, "link spec of A (default: its report.json)");
  c->add_option("--link-b", compare->link_b, "link spec of B (default: its report.json)");
  c->add_flag("--json", compare->json, "print the comparison as JSON");
  c->add_option("--plots", compare->plots,
                "draw the bits per scan of A and B into this directory "
                "(compare_bits_per_frame.png, gnuplot)");
  c->callback([compare] { run_compare(*compare); });
}

}  // namespace qlio::cli
