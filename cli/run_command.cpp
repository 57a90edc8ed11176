// `qlio run`: the odometry on a simulated sequence or on bags; writes trajectory, per-scan CSV
// and a JSON summary, and reports ATE when ground truth is available.
#include <fmt/format.h>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "common/error.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/metrics.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/trajectory_io.hpp"
#include "pipeline/central_odometry.hpp"
#include "pipeline/lio_profile.hpp"

namespace qlio::cli {
namespace {

using Clock = std::chrono::steady_clock;

struct RunOptions {
  std::string mode = "central";
  std::string source = "sim:day02";
  std::string profile = "mcd-ouster";
  std::string out_dir = "qlio-run";
  double duration_s = 60.0;  ///< sim only
  uint64_t seed = 0;         ///< sim only
  int columns = 0;           ///< sim only; 0: the profile's
  bool noise = true;         ///< sim only
  std::string gt_path;       ///< bag only: TUM or MCD pose_inW.csv
  int threads = 0;           ///< 0: the profile's
  bool json = false;
  bool quiet = false;
};

/// The sensor stream and, for simulations, its ground truth.
struct Input {
  std::unique_ptr<common::SensorSource> source;
  dataset::SimSource* sim = nullptr;
  std::string description;
  double duration_s = 0.0;  ///< expected data length (progress), 0 if unknown
};

Input open_input(const RunOptions& o, const pipeline::LioProfile& profile) {
  const auto colon = o.source.find(':');
  const std::string kind = o.source.substr(0, colon);
  const std::string arg = colon == std::string::npos ? "" : o.source.substr(colon + 1);
  if (colon == std::string::npos || arg.empty() || (kind != "sim" && kind != "bag")) {
    throw common::InputError(
        fmt::format("--source '{}': expected sim:SEQUENCE (one of {}) or bag:PATH[,PATH...]",
                    o.source, fmt::join(dataset::sequence_names(), ", ")));
  }
  Input input;
  if (kind == "sim") {
    const auto names = dataset::sequence_names();
    if (std::find(names.begin(), names.end(), arg) == names.end()) {
      throw common::InputError(fmt::format("--source sim:{}: unknown sequence (valid: {})", arg,
                                           fmt::join(names, ", ")));
    }
    dataset::SimConfig c = dataset::sim_config_for(profile.dataset, arg);
    c.seed = o.seed;
    c.duration_s = o.duration_s;
    if (o.columns > 0) c.ouster.columns = o.columns;
    c.noise = o.noise;
    auto sim = std::make_unique<dataset::SimSource>(c);
    input.sim = sim.get();
    input.duration_s = o.duration_s;
    input.source = std::move(sim);
  } else {
    std::vector<std::filesystem::path> paths;
    size_t begin = 0;
    while (begin <= arg.size()) {
      const size_t end = std::min(arg.find(',', begin), arg.size());
      if (end > begin) paths.emplace_back(arg.substr(begin, end - begin));
      begin = end + 1;
    }
    input.source = std::make_unique<dataset::BagSource>(paths, profile.dataset);
  }
  input.description = input.source->describe();
  return input;
}

class Progress {
 public:
  Progress(double total_s, bool quiet) : total_s_(total_s), quiet_(quiet), last_(Clock::now()) {}
  void update(double data_s, int64_t scans) {
    const auto now = Clock::now();
    if (quiet_ || now - last_ < std::chrono::seconds(2)) return;
    last_ = now;
    if (total_s_ > 0) {
      std::cerr << fmt::format("qlio run: {:.1f}/{:.1f} s of data, {} scans ({:.0f}%)\n", data_s,
                               total_s_, scans, 100.0 * data_s / total_s_);
    } else {
      std::cerr << fmt::format("qlio run: {:.1f} s of data, {} scans\n", data_s, scans);
    }
  }

 private:
  double total_s_;
  bool quiet_;
  Clock::time_point last_;
};

void write_scan_row(std::ostream& out, const pipeline::ScanReport& r) {
  const auto& t = r.times;
  out << fmt::format(
      "{:.9f},{},{},{},{},{},{},{},{},{},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f}\n",
      r.pose.stamp.sec(), r.points_in, r.points_preprocessed, r.points_downsampled, r.points_used,
      r.points_inserted, r.map_points, r.iterations, r.searches, r.converged ? 1 : 0,
      t.preprocess_ms, t.undistort_ms, t.downsample_ms, t.association_ms, t.solve_ms,
      t.map_insert_ms, t.total_ms);
}

constexpr const char* kScanCsvHeader =
    "stamp_s,points_in,points_preprocessed,points_downsampled,points_used,points_inserted,"
    "map_points,iterations,searches,converged,preprocess_ms,undistort_ms,downsample_ms,"
    "association_ms,solve_ms,map_insert_ms,total_ms\n";

/// A pose or velocity that is not finite or absurd: the filter has diverged.
bool diverged(const host::NavState& x) {
  constexpr double kMaxSpeed_mps = 100.0;
  return !x.p_world_m.allFinite() || !x.R_world_body.allFinite() ||
         !(x.v_world_mps.norm() < kMaxSpeed_mps);
}

double percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const double pos = q * static_cast<double>(values.size() - 1);
  const auto lo = static_cast<size_t>(std::floor(pos));
  const auto hi = std::min(lo + 1, values.size() - 1);
  return values[lo] + (pos - static_cast<double>(lo)) * (values[hi] - values[lo]);
}

nlohmann::json stage_json(const std::vector<pipeline::ScanReport>& reports) {
  nlohmann::json j;
  auto add = [&](const char* name, auto member) {
    std::vector<double> v;
    for (const auto& r : reports) {
      if (!r.map_initialized) v.push_back(r.times.*member);
    }
    j[name] = {{"median_ms", percentile(v, 0.5)},
               {"p99_ms", percentile(v, 0.99)},
               {"max_ms", v.empty() ? 0.0 : *std::max_element(v.begin(), v.end())}};
  };
  add("preprocess", &pipeline::StageTimes::preprocess_ms);
  add("undistort", &pipeline::StageTimes::undistort_ms);
  add("downsample", &pipeline::StageTimes::downsample_ms);
  add("association", &pipeline::StageTimes::association_ms);
  add("solve", &pipeline::StageTimes::solve_ms);
  add("map_insert", &pipeline::StageTimes::map_insert_ms);
  add("total", &pipeline::StageTimes::total_ms);
  return j;
}

double mean_of(const std::vector<pipeline::ScanReport>& reports, size_t pipeline::ScanReport::*m) {
  double sum = 0.0;
  for (const auto& r : reports) sum += static_cast<double>(r.*m);
  return reports.empty() ? 0.0 : sum / static_cast<double>(reports.size());
}

std::optional<common::Trajectory> load_ground_truth(const RunOptions& o, const Input& input) {
  if (input.sim) return input.sim->ground_truth_at_scans();
  if (!o.gt_path.empty()) return dataset::read_trajectory(o.gt_path);
  return std::nullopt;
}

nlohmann::json accuracy_json(const common::Trajectory& gt, const common::Trajectory& est) {
  dataset::MetricsConfig config;
  const auto m = dataset::evaluate_trajectory(gt, est, config);
  return {{"poses_matched", m.poses_matched},
          {"path_length_m", m.path_length_m},
          {"ate_trans_rmse_m", m.ate_trans_m.rmse},
          {"ate_trans_max_m", m.ate_trans_m.max},
          {"ate_trans_percent_of_path",
           m.path_length_m > 0 ? 100.0 * m.ate_trans_m.rmse / m.path_length_m : 0.0},
          {"ate_rot_rmse_deg", m.ate_rot_deg.rmse},
          {"ate_rot_max_deg", m.ate_rot_deg.max},
          {"rpe_trans_rmse_m", m.rpe_trans_m.rmse},
          {"rpe_rot_rmse_deg", m.rpe_rot_deg.rmse},
          {"rpe_delta_m", m.rpe_delta}};
}

nlohmann::json final_state_json(const host::NavState& x) {
  auto vec = [](const Eigen::Vector3d& v) { return std::vector<double>{v.x(), v.y(), v.z()}; };
  return {{"gravity_norm_mps2", x.gravity_mps2.norm()},
          {"bias_gyro_radps", vec(x.bias_gyro_radps)},
          {"bias_acc_mps2", vec(x.bias_acc_mps2)},
          {"speed_mps", x.v_world_mps.norm()}};
}

long peak_rss_kib() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss;
}

void print_summary(const nlohmann::json& j) {
  std::cout << fmt::format("qlio run ({}): {}\n", j["mode"].get<std::string>(),
                           j["source"].get<std::string>());
  std::cout << fmt::format(
      "  scans          {} processed ({} before IMU init, {} out of order){}\n",
      j["scans"].get<int64_t>(), j["scans_before_init"].get<int64_t>(),
      j["scans_late"].get<int64_t>(), j["diverged"].get<bool>() ? "  DIVERGED" : "");
  std::cout << fmt::format("  points/scan    {:.0f} in, {:.0f} downsampled, {:.0f} used\n",
                           j["points_in_mean"].get<double>(),
                           j["points_downsampled_mean"].get<double>(),
                           j["points_used_mean"].get<double>());
  const auto& s = j["stages"];
  std::cout << fmt::format(
      "  time/scan      median {:.2f} ms, p99 {:.2f} ms (preprocess {:.2f}, undistort {:.2f}, "
      "downsample {:.2f}, association {:.2f}, solve {:.2f}, map insert {:.2f})\n",
      s["total"]["median_ms"].get<double>(), s["total"]["p99_ms"].get<double>(),
      s["preprocess"]["median_ms"].get<double>(), s["undistort"]["median_ms"].get<double>(),
      s["downsample"]["median_ms"].get<double>(), s["association"]["median_ms"].get<double>(),
      s["solve"]["median_ms"].get<double>(), s["map_insert"]["median_ms"].get<double>());
  std::cout << fmt::format("  wall           {:.2f} s, peak memory {:.1f} MiB\n",
                           j["wall_s"].get<double>(), j["peak_rss_kib"].get<double>() / 1024.0);
  if (j.contains("accuracy")) {
    const auto& a = j["accuracy"];
    std::cout << fmt::format(
        "  ATE            {:.3f} m ({:.3f}% of {:.1f} m), {:.3f} deg  [RPE {:.3f} m / {:.3f} deg "
        "per {} m]\n",
        a["ate_trans_rmse_m"].get<double>(), a["ate_trans_percent_of_path"].get<double>(),
        a["path_length_m"].get<double>(), a["ate_rot_rmse_deg"].get<double>(),
        a["rpe_trans_rmse_m"].get<double>(), a["rpe_rot_rmse_deg"].get<double>(),
        a["rpe_delta_m"].get<double>());
  }
  std::cout << fmt::format("  output         {}\n", j["out_dir"].get<std::string>());
}

/// Runs the source through the odometry. A read error in the middle of the stream ends the run
/// but keeps what was estimated: it is returned as `error` and reported after the outputs exist.
struct RunResult {
  std::vector<pipeline::ScanReport> reports;
  common::Trajectory estimate;
  bool diverged = false;
  std::string error;
  double wall_s = 0.0;
};

RunResult run_odometry(Input& input, pipeline::CentralOdometry& odometry, std::ostream& scans_csv,
                       bool quiet) {
  RunResult run;
  const auto t_start = Clock::now();
  Progress progress(input.duration_s, quiet);
  std::optional<common::Stamp> first_stamp;
  auto consume = [&](std::vector<pipeline::ScanReport> batch) {
    for (auto& r : batch) {
      if (diverged(odometry.estimator().belief().x) || !r.pose.T_world_body.matrix().allFinite()) {
        run.diverged = true;  // the diverged pose is not written as an estimate
        break;
      }
      write_scan_row(scans_csv, r);
      run.estimate.push_back(r.pose);
      run.reports.push_back(std::move(r));
    }
  };
  try {
    while (!run.diverged) {
      auto event = input.source->next();
      if (!event) break;
      const common::Stamp at = common::available_at(*event);
      if (!first_stamp) first_stamp = at;
      consume(odometry.add(*event));
      progress.update(at.sec_since(*first_stamp), static_cast<int64_t>(run.reports.size()));
    }
    if (!run.diverged) consume(odometry.finish());
  } catch (const common::InputError& e) {
    run.error = e.what();
  }
  run.wall_s = std::chrono::duration<double>(Clock::now() - t_start).count();
  return run;
}

nlohmann::json summary_json(const RunOptions& o, const Input& input,
                            const pipeline::LioProfile& profile,
                            const pipeline::CentralOdometry& odometry, const RunResult& run,
                            const std::filesystem::path& out) {
  const auto& reports = run.reports;
  return {
      {"mode", o.mode},
      {"source", input.description},
      {"profile", profile.dataset.name},
      {"scans", reports.size()},
      {"scans_before_init", odometry.scans_before_init()},
      {"scans_late", odometry.scans_late()},
      {"diverged", run.diverged},
      {"error", run.error},
      {"threads", profile.central.association.threads},
      {"points_in_mean", mean_of(reports, &pipeline::ScanReport::points_in)},
      {"points_preprocessed_mean", mean_of(reports, &pipeline::ScanReport::points_preprocessed)},
      {"points_downsampled_mean", mean_of(reports, &pipeline::ScanReport::points_downsampled)},
      {"points_used_mean", mean_of(reports, &pipeline::ScanReport::points_used)},
      {"map_points", odometry.map().point_count()},
      {"map_voxels", odometry.map().voxel_count()},
      {"map_bytes", odometry.map().memory_bytes()},
      {"stages", stage_json(reports)},
      {"final_state", final_state_json(odometry.estimator().belief().x)},
      {"wall_s", run.wall_s},
      {"peak_rss_kib", peak_rss_kib()},
      {"out_dir", out.string()},
  };
}

std::ofstream open_output(const std::filesystem::path& path) {
  std::ofstream stream(path);
  if (!stream) throw common::InputError(fmt::format("cannot write {}", path.string()));
  return stream;
}

void run(const RunOptions& o) {
  pipeline::LioProfile profile = pipeline::load_lio_profile(o.profile);
  if (o.threads > 0) profile.central.association.threads = o.threads;
  if (!o.gt_path.empty() && o.source.rfind("sim:", 0) == 0) {
    throw common::InputError("--gt applies to bag sources; a sim: source has its own ground truth");
  }
  Input input = open_input(o, profile);
  // Read the ground truth first, so that a bad file fails before a long run, not after it.
  const std::optional<common::Trajectory> gt = load_ground_truth(o, input);
  const std::filesystem::path out(o.out_dir);
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) throw common::InputError(fmt::format("cannot create {}: {}", out.string(), ec.message()));

  pipeline::CentralOdometry odometry(profile.central, [] {
    return std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
  });
  std::ofstream scans_csv = open_output(out / "scans.csv");
  scans_csv << kScanCsvHeader;
  const RunResult result = run_odometry(input, odometry, scans_csv, o.quiet);
  scans_csv.close();
  if (!scans_csv)
    throw common::InputError(fmt::format("writing {} failed", (out / "scans.csv").string()));
  dataset::write_tum(out / "trajectory.tum", result.estimate);

  nlohmann::json summary = summary_json(o, input, profile, odometry, result, out);
  if (gt) {
    if (input.sim) dataset::write_tum(out / "groundtruth.tum", *gt);
    try {
      if (result.estimate.size() >= dataset::min_matched_poses(dataset::Alignment::kSe3)) {
        summary["accuracy"] = accuracy_json(*gt, result.estimate);
      }
    } catch (const common::InputError& e) {
      summary["accuracy_error"] = e.what();
    }
  }
  open_output(out / "summary.json") << summary.dump(2) << "\n";
  if (o.json) {
    std::cout << summary.dump(2) << "\n";
  } else {
    print_summary(summary);
  }
  if (!result.error.empty()) {
    throw common::InputError(fmt::format("{} (stopped after {} scans; outputs in {})", result.error,
                                         result.reports.size(), out.string()));
  }
  if (!odometry.estimator().initialized()) {
    throw common::InputError(fmt::format(
        "the IMU never rested for {} consecutive samples (turn rate <= {} rad/s, |acc - mean| <= "
        "{} m/s^2), so the filter did not start; {} scans were skipped. Start the data at a "
        "standstill or relax imu.init_max_gyro_radps / imu.init_max_acc_deviation_mps2",
        profile.central.estimator.init.min_samples,
        profile.central.estimator.init.max_gyro_norm_radps,
        profile.central.estimator.init.max_acc_deviation_mps2, odometry.scans_before_init()));
  }
  if (summary.contains("accuracy_error")) {
    throw common::InputError(fmt::format("ground truth {}: {} (outputs in {})", o.gt_path,
                                         summary["accuracy_error"].get<std::string>(),
                                         out.string()));
  }
  if (result.diverged) {
    throw common::InputError(fmt::format("the estimate diverged after {} scans (outputs in {})",
                                         result.reports.size(), out.string()));
  }
}

}  // namespace

void add_run_command(CLI::App& app) {
  auto opts = std::make_shared<RunOptions>();
  auto* cmd = app.add_subcommand(
      "run",
      "Run the odometry on a simulated sequence or on bags: trajectory, per-scan CSV, "
      "summary (and ATE with ground truth)");
  cmd->add_option("--mode", opts->mode, "Pipeline: central (FAST-LIO2-class float baseline)")
      ->check(CLI::IsMember({"central"}))
      ->capture_default_str();
  cmd->add_option("--source", opts->source, "sim:SEQUENCE or bag:PATH[,PATH...]")
      ->capture_default_str();
  cmd->add_option("--profile", opts->profile, "Profile name in config/ or a YAML path")
      ->capture_default_str();
  cmd->add_option("--out", opts->out_dir,
                  "Output directory: trajectory.tum, scans.csv, summary.json")
      ->capture_default_str();
  cmd->add_option("--duration", opts->duration_s, "sim: seconds to simulate")
      ->check(CLI::Range(0.5, 86400.0))
      ->capture_default_str();
  cmd->add_option("--seed", opts->seed, "sim: world and noise seed (0: the sequence's own)");
  cmd->add_option("--columns", opts->columns, "sim: OS1-128 columns (0: the profile's)")
      ->check(CLI::IsMember({0, 512, 1024, 2048}));
  cmd->add_flag("!--no-noise", opts->noise, "sim: exact IMU and ranges");
  cmd->add_option("--gt", opts->gt_path, "bag: ground truth (TUM or MCD pose_inW.csv) for ATE");
  cmd->add_option("--threads", opts->threads, "Association threads (0: the profile's)")
      ->check(CLI::Range(0, 256));
  cmd->add_flag("--json", opts->json, "Print the summary as JSON");
  cmd->add_flag("--quiet", opts->quiet, "No progress lines on stderr");
  cmd->callback([opts] { run(*opts); });
}

}  // namespace qlio::cli
