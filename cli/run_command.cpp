// `qlio run`: the odometry on a simulated sequence or on bags; writes trajectory, per-scan CSV
// and a JSON summary, and reports ATE when ground truth is available.
#include <fmt/format.h>
#include <sys/resource.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <ranges>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "cli/commands.hpp"
#include "cli/option_checks.hpp"
#include "cli/run_report.hpp"
#include "cli/run_support.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "coprocessor/association_refine.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/metrics.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/trajectory_io.hpp"
#include "host/quantized_update.hpp"
#include "pipeline/central_odometry.hpp"
#include "pipeline/lio_profile.hpp"
#include "protocol/messages.hpp"

namespace qlio::cli {
namespace {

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

nlohmann::json stage_json(const std::vector<pipeline::ScanReport>& reports) {
  nlohmann::json j;
  auto add = [&](const char* name, auto member) {
    std::vector<double> v;
    for (const auto& r : reports) {
      if (!r.map_initialized) v.push_back(r.times.*member);
    }
    j[name] = distribution_json(v);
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
  print_accuracy(j);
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
  std::size_t imu_samples = 0;  ///< read from the source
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
      run.imu_samples += std::holds_alternative<common::ImuSample>(*event) ? 1 : 0;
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

void run_central(const RunOptions& o) {
  pipeline::LioProfile profile = pipeline::load_lio_profile(o.profile);
  if (o.threads > 0) profile.central.association.threads = o.threads;
  if (!o.gt_path.empty() && o.source.rfind("sim:", 0) == 0) {
    throw common::InputError("--gt applies to bag sources; a sim: source has its own ground truth");
  }
  Input input = open_input(o, profile);
  // Read the ground truth first, so that a bad file fails before a long run, not after it.
  const std::optional<common::Trajectory> gt = load_ground_truth(o, input);
  const std::filesystem::path out = common::make_output_dir(o.out_dir);

  pipeline::CentralOdometry odometry(profile.central, wall_seconds);
  std::ofstream scans_csv = open_output(out / "scans.csv");
  scans_csv << kScanCsvHeader;
  const RunResult result = run_odometry(input, odometry, scans_csv, o.quiet);
  scans_csv.close();
  if (!scans_csv)
    throw common::InputError(fmt::format("writing {} failed", (out / "scans.csv").string()));
  dataset::write_tum(out / "trajectory.tum", result.estimate);

  nlohmann::json summary = summary_json(o, input, profile, odometry, result, out);
  add_accuracy(summary, gt, input, result.estimate, out);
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
  if (!odometry.estimator().initialized() &&
      result.imu_samples < static_cast<std::size_t>(profile.central.estimator.init.min_samples)) {
    throw common::InputError(
        fmt::format("the source held {} IMU samples, fewer than the {} the filter starts on "
                    "(imu.init_samples): "
                    "{}",
                    result.imu_samples, profile.central.estimator.init.min_samples,
                    input.sim ? "a longer --duration" : "a longer --limit, or a longer bag"));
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

/// The options that shape the split alone (quantizer, resampling, the split host's update).
constexpr std::string_view kSplitOptions =
    "--lp --ln --lz --rthr --gate --rq-mode --no-resample --estimator --newton-steps --refine "
    "--plane-threshold --residual-anchor --motion-samples --prior-spread --dither --max-bytes";

/// The options of `names` (space-separated) given on the command line.
std::vector<std::string> given_options(const CLI::App& cmd, std::string_view names) {
  std::vector<std::string> given;
  for (const auto word : std::views::split(names, ' ')) {
    const std::string name(word.begin(), word.end());
    if (cmd.count(name) > 0) given.push_back(name);
  }
  return given;
}

/// A flag this run would drop without a word is refused by name: a scan mode has no quantizer
/// or split host, central without --link no link, a bag no simulator, a sim: source no --limit.
void refuse_what_the_run_ignores(const CLI::App& cmd, const RunOptions& o) {
  std::vector<std::string> problems;
  const bool scan_mode = o.mode == "central" || o.mode == "int8" || o.mode == "draco";
  if (const auto g = given_options(cmd, kSplitOptions); scan_mode && !g.empty()) {
    problems.push_back(fmt::format("{}: for the split modes (qlio, rqrs) only, not --mode {}",
                                   fmt::join(g, ", "), o.mode));
  }
  if (cmd.count("--link") > 0 && o.link.empty()) {
    problems.emplace_back("--link is empty (e.g. spi:10M)");
  }
  if (const auto g = given_options(cmd, "--impair --background --zero-compute");
      o.mode == "central" && o.link.empty() && !g.empty()) {
    problems.push_back(fmt::format(
        "{}: only over a --link (--mode central without one runs in-process)", fmt::join(g, ", ")));
  }
  const bool sim = o.source.starts_with("sim:");
  if (sim && cmd.count("--limit") > 0) {
    problems.emplace_back("--limit bounds a bag: source; a sim: source takes --duration");
  }
  if (const auto g = given_options(cmd, "--duration --noise-seed --columns --no-noise");
      !sim && !g.empty()) {
    problems.push_back(fmt::format("{}: for a sim: source only, not a bag (--limit S bounds a bag)",
                                   fmt::join(g, ", ")));
  }
  if (problems.empty()) return;
  throw common::InputError(fmt::format("{}", fmt::join(problems, "; ")));
}

/// `--hil` starts the daemons with --profile alone, so a flag that overrides the profile (or
/// shapes a sim: source) would be dropped without a word. It is refused instead, naming the way.
void refuse_what_hil_ignores(const CLI::App& cmd, const RunOptions& o) {
  // The flags that shape the run in-process; --hil passes none of them on.
  std::vector<std::string> given = given_options(cmd, kSplitOptions);
  const auto in_process = given_options(
      cmd, "--zero-compute --threads --limit --seed --noise-seed --columns --no-noise");
  given.insert(given.end(), in_process.begin(), in_process.end());
  if (cmd.count("--mode") > 0 && o.mode != "qlio" && o.mode != "rqrs") {
    throw common::InputError(fmt::format(
        "--hil --mode {}: the daemons run the split modes only (qlio, rqrs); leave --mode out "
        "for qlio, or run --mode {} without --hil",
        o.mode, o.mode));
  }
  if (given.empty()) return;
  throw common::InputError(fmt::format(
      "--hil: {} not taken: the daemons read every setting from --profile. Set it in a copy of "
      "the profile's YAML and pass --profile PATH (a sim: source takes the sequence's own "
      "seeds; --duration bounds the replay)",
      fmt::join(given, ", ")));
}

void run(const RunOptions& o) {
  if (!o.report_dir.empty())
    common::make_output_dir(o.report_dir);  // fails before a long run, not after
  if (o.hil) {
    run_hil(o);
  } else if (o.mode != "central" || !o.link.empty()) {
    run_linked(o);
  } else {
    run_central(o);
  }
  if (!o.report_dir.empty()) {
    const auto report = write_run_report(o);
    if (!o.json) std::cout << fmt::format("  report         {}\n", report.string());
  }
}

}  // namespace

void add_run_command(CLI::App& app) {
  auto opts = std::make_shared<RunOptions>();
  auto* cmd = app.add_subcommand(
      "run",
      "Run the odometry on a simulated sequence or on bags: trajectory, per-scan CSV, "
      "summary (and ATE with ground truth)");
  cmd->add_option("--mode", opts->mode,
                  "central (float FAST-LIO2-class baseline; in-process unless --link), qlio "
                  "(quantized split), rqrs (split, float residuals), int8 or draco (compressed "
                  "scans, central host)")
      ->check(CLI::IsMember({"central", "qlio", "rqrs", "int8", "draco"}))
      ->capture_default_str();
  cmd->add_option("--link", opts->link,
                  "Link between co-processor and host: ideal, can:1M, canfd:1M/5M, uart:921600, "
                  "spi:10M, ... (default: spi:10M; central without --link runs in-process)");
  cmd->add_option("--impair", opts->impair,
                  "Link impairments: per frame on CAN/CAN FD (the bus model) and UART, per "
                  "transfer on SPI (loss and ber only), e.g. ber=1e-4,loss=0.001,delay=200us,"
                  "jitter=50us,seed=7 (docs/links.md)")
      ->capture_default_str();
  cmd->add_option("--background", opts->background,
                  "CAN links: background traffic ID:PERIOD_MS:LEN[,...], e.g. 0x100:10:8")
      ->capture_default_str();
  cmd->add_option("--lp", opts->l_p,
                  "qlio: bits per point coordinate l_p (default: the profile's qlio.l_p)")
      ->check(CLI::Range(1, 16));
  cmd->add_option("--ln", opts->l_n,
                  "qlio/rqrs: bits per rQ axis l_n (default: the profile's qlio.l_n)")
      ->check(CLI::Range(1, 8));
  cmd->add_option("--lz", opts->l_z,
                  "qlio: bits per residual l_z (default: the profile's qlio.l_z)")
      ->check(CLI::Range(1, 8));
  cmd->add_option("--rthr", opts->r_thr_m, "Residual quantizer range r_thr [m] (0: the profile's)")
      ->check(finite_in(0.0, 10.0));
  cmd->add_option("--gate", opts->r_gate_m,
                  "Residual gate r_gate [m]: beyond r_thr the end cells saturate up to it (0: the "
                  "gate is r_thr, the paper; default: the profile's r_gate_m)")
      ->check(finite_in(0.0, 10.0));
  cmd->add_option("--rq-mode", opts->rq_mode,
                  "rQ vector: normal (unit normal + signed residual) or residual (n = z u); "
                  "default: the profile's qlio.rq_mode")
      ->check(CLI::IsMember(names_of(protocol::kRqModeNames)));
  cmd->add_flag("!--no-resample", opts->resample, "qlio: send every association (no rQrs)");
  cmd->add_option("--estimator", opts->estimator,
                  "qlio: qmap (interval likelihood, every cell against the prior), qmap-seq (the "
                  "same moment match one measurement at a time) or midpoint (dequantize to the "
                  "midpoint); default: the profile's qlio.estimator")
      ->check(CLI::IsMember(names_of(host::kQuantizedUpdateMethodNames)));
  cmd->add_option("--newton-steps", opts->newton_steps,
                  "Further Newton steps of the host update with the same associations")
      ->check(CLI::Range(0, 50))
      ->capture_default_str();
  cmd->add_option(
         "--refine", opts->refine_iterations,
         "qlio/rqrs: registration steps on the co-processor before associating (the "
         "residuals stay those at the IMU prior; 0 = the paper's single association; default: "
         "the profile's refine_iterations)")
      ->check(CLI::Range(0, 20));
  cmd->add_option("--plane-threshold", opts->plane_threshold_m,
                  "qlio/rqrs: the co-processor's plane threshold [m], every neighbour within it of "
                  "the fitted plane (default: the profile's qlio.plane_threshold_m, else "
                  "mapping.plane_threshold_m)")
      ->check(finite_in(1e-4, 10.0));
  cmd->add_option("--residual-anchor", opts->residual_anchor,
                  "qlio: with --refine, where the residuals sent are exact for the host's model: "
                  "prior (the plane's residual at the IMU prior) or refined (corrected for the "
                  "host's bucket normal and dequantized point over the refined step; default: the "
                  "profile's residual_anchor)")
      ->check(CLI::IsMember(names_of(coprocessor::kResidualAnchorNames)));
  cmd->add_option("--motion-samples", opts->motion_samples,
                  "qlio/rqrs: IMU poses inside each sweep that the host sends with POSE_RESPONSE "
                  "for undistortion (0 = the paper's constant-velocity interpolation; default: the "
                  "profile's motion_samples)")
      ->check(CLI::Range(0, 16));
  cmd->add_option("--prior-spread", opts->prior_spread,
                  "qlio/rqrs: 1 = the host sends its prior pose covariance with POSE_RESPONSE and "
                  "the co-processor's re-association is regularized by it; 0 = a fixed prior "
                  "(default: the profile's prior_spread)")
      ->check(CLI::Range(0, 1));
  cmd->add_option("--dither", opts->dither,
                  "qlio: 1 = subtractive dither of the residual code (protocol/README.md), 0 = "
                  "none, the paper's (default: the profile's dither)")
      ->check(CLI::Range(0, 1));
  cmd->add_option("--max-bytes", opts->max_message_bytes,
                  "qlio: cap on each MEASUREMENTS message [bytes], kept by choosing the "
                  "measurements that tell most about the pose (0 = no cap; default: the profile's "
                  "max_message_bytes)")
      ->check(CLI::Range(0, 65535));
  cmd->add_option("--limit", opts->limit_s,
                  "bag: run on the first S seconds of data only (0: all; --hil: --duration)")
      ->check(finite_at_least(0.0));
  cmd->add_flag("--hil", opts->hil,
                "Hardware-in-the-loop: qlio-link, qlio-host and qlio-coprocessor as processes "
                "over the emulated --link (can:R, canfd:A/D, uart:B; default canfd:1M/5M), then "
                "the same run in virtual time; DIR/report.json and DIR/capture.*");
  cmd->add_flag("--zero-compute", opts->zero_compute,
                "Linked runs: compute takes no virtual time (latency = link only)");
  cmd->add_option("--source", opts->source, "sim:SEQUENCE or bag:PATH[,PATH...]")
      ->capture_default_str();
  cmd->add_option("--profile", opts->profile, "Profile name in config/ or a YAML path")
      ->capture_default_str();
  cmd->add_option("--out", opts->out_dir,
                  "Output directory: trajectory.tum, scans.csv, summary.json")
      ->capture_default_str();
  cmd->add_option("--duration", opts->duration_s, "sim: seconds to simulate")
      ->check(finite_in(0.5, 86400.0))
      ->capture_default_str();
  cmd->add_option("--seed", opts->seed, "sim: world and noise seed (0: the sequence's own)")
      ->check(whole_number());
  cmd->add_option("--noise-seed", opts->noise_seed,
                  "sim: another realization of the sensor noise on the same world and route (0: "
                  "the sequence's own)")
      ->check(whole_number());
  cmd->add_option("--columns", opts->columns, "sim: OS1-128 columns (0: the profile's)")
      ->check(CLI::IsMember({0, 512, 1024, 2048}));
  cmd->add_flag("!--no-noise", opts->noise, "sim: exact IMU and ranges");
  cmd->add_option("--gt", opts->gt_path, "bag: ground truth (TUM or MCD pose_inW.csv) for ATE");
  cmd->add_option("--threads", opts->threads, "Association threads (0: the profile's)")
      ->check(CLI::Range(0, 256));
  cmd->add_option("--report", opts->report_dir,
                  "Write a Markdown run report into DIR (report.md): the ATE table, the "
                  "trajectory plot (PNG, gnuplot) and, with --hil, the capture's analysis and "
                  "figures");
  cmd->add_flag("--json", opts->json, "Print the summary as JSON");
  cmd->add_flag("--quiet", opts->quiet, "No progress lines on stderr");
  cmd->callback([opts, cmd] {
    if (opts->hil) {
      refuse_what_hil_ignores(*cmd, *opts);
    } else {
      refuse_what_the_run_ignores(*cmd, *opts);
    }
    run(*opts);
  });
}

}  // namespace qlio::cli
