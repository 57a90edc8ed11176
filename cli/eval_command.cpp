// `qlio eval`: accuracy of an estimated trajectory against ground truth (ATE and RPE, following
// evo's conventions; see docs/metrics.md).

#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <array>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "cli/option_checks.hpp"
#include "common/error.hpp"
#include "dataset/metrics.hpp"
#include "dataset/trajectory_io.hpp"

namespace qlio::cli {
namespace {

constexpr std::array kAlignments = {dataset::Alignment::kSe3, dataset::Alignment::kSim3,
                                    dataset::Alignment::kNone};
constexpr std::array kDeltaUnits = {dataset::DeltaUnit::kMeters, dataset::DeltaUnit::kSeconds,
                                    dataset::DeltaUnit::kFrames};

/// What `qlio eval` was asked to do; the enums arrive by name and are looked up after parsing.
struct EvalOptions {
  std::string gt_path;
  std::string est_path;
  std::string align_name{dataset::to_string(dataset::Alignment::kSe3)};
  std::string rpe_unit_name{dataset::to_string(dataset::DeltaUnit::kMeters)};
  bool json = false;
  dataset::MetricsConfig metrics;  // alignment and rpe_unit come from the names
};

template <typename Enum, std::size_t N>
std::vector<std::string> names_of(const std::array<Enum, N>& values) {
  std::vector<std::string> names;
  for (const Enum value : values) names.emplace_back(dataset::to_string(value));
  return names;
}

/// The value called `name` (already checked by CLI::IsMember).
template <typename Enum, std::size_t N>
Enum from_name(const std::array<Enum, N>& values, const std::string& name) {
  for (const Enum value : values) {
    if (dataset::to_string(value) == name) return value;
  }
  throw common::InputError("unknown name '" + name + "'");
}

std::string time_span(const common::Trajectory& trajectory) {
  return fmt::format("[{:.3f}, {:.3f}] s", trajectory.front().stamp.sec(),
                     trajectory.back().stamp.sec());
}

/// Fails early, with the flags to try, when the stamps do not line up.
void require_enough_matches(const common::Trajectory& gt, const common::Trajectory& est,
                            const EvalOptions& options, const dataset::MetricsConfig& config) {
  const std::size_t matched =
      dataset::associate(gt, est, config.max_diff_s, config.offset_s).size();
  const std::size_t needed = dataset::min_matched_poses(config.alignment);
  if (matched >= needed) return;
  throw common::InputError(fmt::format(
      "only {} of {} poses of {} (spanning {}) matched a pose of {} ({} poses, spanning {}) "
      "within --max-diff {} s at --offset {} s; --align {} needs at least {} matched poses: "
      "set --offset to the clock difference (added to est stamps) or raise --max-diff",
      matched, est.size(), options.est_path, time_span(est), options.gt_path, gt.size(),
      time_span(gt), config.max_diff_s, config.offset_s, options.align_name, needed));
}

nlohmann::json to_json(const EvalOptions& options, const dataset::TrajectoryMetrics& m) {
  return {
      {"gt_file", options.gt_path},
      {"est_file", options.est_path},
      {"align", std::string(dataset::to_string(m.alignment))},
      {"scale", m.S_gt_est.scale},
      {"poses_gt", m.poses_gt},
      {"poses_est", m.poses_est},
      {"poses_matched", m.poses_matched},
      {"poses_aligned", m.poses_aligned},
      {"max_diff_s", options.metrics.max_diff_s},
      {"offset_s", options.metrics.offset_s},
      {"ate_m", m.ate_trans_m.rmse},
      {"ate_mean_m", m.ate_trans_m.mean},
      {"ate_median_m", m.ate_trans_m.median},
      {"ate_std_m", m.ate_trans_m.stddev},
      {"ate_min_m", m.ate_trans_m.min},
      {"ate_max_m", m.ate_trans_m.max},
      {"ate_deg", m.ate_rot_deg.rmse},
      {"ate_mean_deg", m.ate_rot_deg.mean},
      {"ate_max_deg", m.ate_rot_deg.max},
      {"rpe_trans_m", m.rpe_trans_m.rmse},
      {"rpe_trans_mean_m", m.rpe_trans_m.mean},
      {"rpe_trans_max_m", m.rpe_trans_m.max},
      {"rpe_rot_deg", m.rpe_rot_deg.rmse},
      {"rpe_rot_mean_deg", m.rpe_rot_deg.mean},
      {"rpe_rot_max_deg", m.rpe_rot_deg.max},
      {"rpe_delta", m.rpe_delta},
      {"rpe_unit", std::string(dataset::to_string(m.rpe_unit))},
      {"rpe_all_pairs", m.rpe_all_pairs},
      {"rpe_pairs", m.rpe_trans_m.count},
      {"path_length_m", m.path_length_m},
  };
}

std::string stats_row(std::string_view label, const dataset::ErrorStats& s) {
  return fmt::format("{:<15}{:>11.5f}{:>11.5f}{:>11.5f}{:>11.5f}{:>11.5f}{:>11.5f}\n", label,
                     s.rmse, s.mean, s.median, s.stddev, s.min, s.max);
}

std::string format_table(const EvalOptions& options, const dataset::TrajectoryMetrics& m) {
  std::string out = fmt::format("qlio eval: {} against {}\n", options.est_path, options.gt_path);
  out += fmt::format("poses: {} gt, {} est, {} matched (max diff {} s, offset {} s)\n", m.poses_gt,
                     m.poses_est, m.poses_matched, options.metrics.max_diff_s,
                     options.metrics.offset_s);
  out += fmt::format("alignment: {} on {} poses, scale {:.6f}\n", dataset::to_string(m.alignment),
                     m.poses_aligned, m.S_gt_est.scale);
  out += fmt::format("gt path length: {:.3f} m\n", m.path_length_m);
  out += fmt::format("RPE pairs: {} ({} pairs, delta {} {})\n\n", m.rpe_trans_m.count,
                     m.rpe_all_pairs ? "all" : "consecutive", m.rpe_delta,
                     dataset::to_string(m.rpe_unit));
  out += fmt::format("{:<15}{:>11}{:>11}{:>11}{:>11}{:>11}{:>11}\n", "", "rmse", "mean", "median",
                     "std", "min", "max");
  out += stats_row("ATE trans [m]", m.ate_trans_m);
  out += stats_row("ATE rot [deg]", m.ate_rot_deg);
  out += stats_row("RPE trans [m]", m.rpe_trans_m);
  out += stats_row("RPE rot [deg]", m.rpe_rot_deg);
  return out;
}

void warn_if_no_rpe_pairs(const dataset::TrajectoryMetrics& m) {
  if (m.rpe_trans_m.count > 0) return;
  std::cerr << fmt::format(
      "qlio eval: warning: no RPE pairs {} {} apart along the {:.3f} m / {} matched gt poses; "
      "RPE is n/a (try a smaller --rpe-delta)\n",
      m.rpe_delta, dataset::to_string(m.rpe_unit), m.path_length_m, m.poses_matched);
}

/// The metrics config with the enums looked up by name.
dataset::MetricsConfig resolve_config(const EvalOptions& options) {
  dataset::MetricsConfig config = options.metrics;
  config.alignment = from_name(kAlignments, options.align_name);
  config.rpe_unit = from_name(kDeltaUnits, options.rpe_unit_name);
  return config;
}

void run_eval(const EvalOptions& options) {
  const dataset::MetricsConfig config = resolve_config(options);
  const common::Trajectory gt = dataset::read_trajectory(options.gt_path);
  const common::Trajectory est = dataset::read_trajectory(options.est_path);
  require_enough_matches(gt, est, options, config);
  const dataset::TrajectoryMetrics metrics = dataset::evaluate_trajectory(gt, est, config);
  warn_if_no_rpe_pairs(metrics);
  if (const std::string w = dataset::alignment_warning(metrics); !w.empty()) {
    std::cerr << "qlio eval: warning: " << w << "\n";
  }
  if (options.json) {
    std::cout << to_json(options, metrics).dump(2) << std::endl;
  } else {
    std::cout << format_table(options, metrics) << std::flush;
  }
}

}  // namespace

void add_eval_command(CLI::App& app) {
  auto options = std::make_shared<EvalOptions>();
  dataset::MetricsConfig& config = options->metrics;
  auto* cmd = app.add_subcommand(
      "eval", "Trajectory accuracy (ATE and RPE, evo conventions) of an estimate against gt");
  cmd->add_option("--gt", options->gt_path, "Ground truth: TUM file or MCD pose_inW.csv")
      ->required();
  cmd->add_option("--est", options->est_path, "Estimate: TUM file or MCD-style csv")->required();
  cmd->add_option("--align", options->align_name, "Alignment of the estimate onto the gt")
      ->check(CLI::IsMember(names_of(kAlignments)))
      ->capture_default_str();
  cmd->add_flag("--json", options->json, "Print a JSON object instead of a table");
  cmd->add_option("--max-diff", config.max_diff_s, "Max time difference to associate poses [s]")
      ->check(finite_at_least(0.0))
      ->capture_default_str();
  cmd->add_option("--offset", config.offset_s, "Time offset added to the estimate's stamps [s]")
      ->check(finite_number())
      ->capture_default_str();
  cmd->add_option("--rpe-delta", config.rpe_delta, "RPE pair distance, in --rpe-unit")
      ->check(finite_at_least(0.0, /*exclusive=*/true))
      ->capture_default_str();
  cmd->add_option("--rpe-unit", options->rpe_unit_name,
                  "Unit of --rpe-delta: m (gt path length), s (gt time), frames (matched poses)")
      ->check(CLI::IsMember(names_of(kDeltaUnits)))
      ->capture_default_str();
  cmd->add_flag("--rpe-all-pairs", config.rpe_all_pairs,
                "RPE over all pose pairs delta apart, not only consecutive ones");
  cmd->add_option("--n-to-align", config.n_to_align,
                  "Align on the first N matched poses only (0 = all)")
      ->check(whole_number())
      ->capture_default_str();
  cmd->callback([options] { run_eval(*options); });
}

}  // namespace qlio::cli
