#pragma once
// What `qlio run` shares between its in-process and its linked (co-processor + host) paths.

#include <array>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/geometry.hpp"
#include "common/sensor_source.hpp"
#include "dataset/sim_source.hpp"
#include "host/state.hpp"
#include "pipeline/linked_run.hpp"
#include "pipeline/lio_profile.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::cli {

/// The names of a (name, value) table, e.g. for CLI::IsMember.
template <typename Enum, std::size_t N>
std::vector<std::string> names_of(const std::array<std::pair<std::string_view, Enum>, N>& table) {
  std::vector<std::string> names;
  for (const auto& [name, value] : table) names.emplace_back(name);
  return names;
}

/// Sets `value` to the table's value called `name`; leaves it (the profile's) for any other
/// name, "" included.
template <typename Enum, std::size_t N>
void set_if_named(const std::array<std::pair<std::string_view, Enum>, N>& table,
                  const std::string& name, Enum& value) {
  for (const auto& [n, v] : table) {
    if (name == n) value = v;
  }
}

using Clock = std::chrono::steady_clock;

struct RunOptions {
  std::string mode = "central";
  std::string source = "sim:day02";
  std::string profile = "mcd-ouster";
  std::string out_dir = "qlio-run";
  double duration_s = 60.0;  ///< sim only
  uint64_t seed = 0;         ///< sim only
  uint64_t noise_seed = 0;   ///< sim only: sensor noise realization (0: the sequence's own)
  int columns = 0;           ///< sim only; 0: the profile's
  bool noise = true;         ///< sim only
  std::string gt_path;       ///< bag only: TUM or MCD pose_inW.csv
  double limit_s = 0.0;      ///< bag only: the first limit_s seconds of data (0: all)
  int threads = 0;           ///< 0: the profile's
  bool json = false;
  bool quiet = false;
  // Linked runs (every mode but central without --link).
  std::string link;             ///< empty: central runs in-process, the other modes over spi:10M
  std::string impair = "none";  ///< sim_link::parse_impairment_spec (apply_impairments)
  std::string background = "none";  ///< CAN links: sim_link::parse_can_background_spec
  int l_p = 0, l_n = 0, l_z = 0;    ///< 0: the profile's qlio.l_p, l_n, l_z
  double r_thr_m = 0.0;             ///< 0: the profile's
  double r_gate_m = -1.0;           ///< < 0: the profile's
  std::string rq_mode;              ///< normal | residual; empty: the profile's qlio.rq_mode
  bool resample = true;
  std::string estimator;  ///< empty: the profile's qlio.estimator
  int newton_steps = 0;
  std::string residual_anchor;  ///< split: prior | refined (association_refine.hpp); "": profile's
  int refine_iterations = -1;   ///< co-processor re-association steps (split modes); -1: profile's
  double plane_threshold_m = 0.0;  ///< split co-processor's plane threshold [m]; 0: the profile's
  int dither = -1;          ///< qlio: subtractive dither of the residual code (0/1); -1: profile's
  int prior_spread = -1;    ///< split: host sends its prior pose covariance (0/1); -1: profile's
  int motion_samples = -1;  ///< split: IMU motion samples per POSE_RESPONSE; -1: the profile's
  int max_message_bytes = -1;  ///< qlio: MEASUREMENTS byte cap; 0: none; -1: the profile's
  bool hil = false;            ///< three processes over the link emulator (run_hil)
  bool zero_compute = false;   ///< link time only: compute is instantaneous in virtual time
  std::string report_dir;      ///< --report: DIR/report.md and its figures (run_report.hpp)
};

/// The sensor stream and, for simulations, its ground truth.
struct Input {
  std::unique_ptr<common::SensorSource> source;
  dataset::SimSource* sim = nullptr;
  std::string description;
  double duration_s = 0.0;  ///< expected data length (progress), 0 if unknown
};

Input open_input(const RunOptions& o, const pipeline::LioProfile& profile);

/// Progress lines on stderr, at most every 2 s.
class Progress {
 public:
  Progress(double total_s, bool quiet) : total_s_(total_s), quiet_(quiet), last_(Clock::now()) {}
  void update(double data_s, int64_t scans);

 private:
  double total_s_;
  bool quiet_;
  Clock::time_point last_;
};

/// A pose or velocity that is not finite or absurd: the filter has diverged.
bool diverged(const host::NavState& x);
/// The q-quantile (0..1) by linear interpolation; 0 for no values.
double percentile(std::vector<double> values, double q);
/// {median_ms, p99_ms, max_ms} of the values.
nlohmann::json distribution_json(const std::vector<double>& values_ms);
std::optional<common::Trajectory> load_ground_truth(const RunOptions& o, const Input& input);
nlohmann::json accuracy_json(const common::Trajectory& gt, const common::Trajectory& est);
nlohmann::json final_state_json(const host::NavState& x);
long peak_rss_kib();
std::ofstream open_output(const std::filesystem::path& path);
/// A JSON file a run wrote (summary.json, the daemons' reports); throws common::InputError
/// naming the path when it is missing or not JSON.
nlohmann::json read_json_file(const std::filesystem::path& path);

/// Sets --impair and --background on `link` and validates it (sim_link::validate, and on CAN the
/// bus model's config): what one link cannot have is refused by name. Throws common::InputError.
void apply_impairments(sim_link::LinkConfig& link, const RunOptions& o);
/// The share of a scan period that one scan's messages may take on the link before a split run
/// is warned (scan_cycle_warning). Measured (docs/daemons.md): 67% fits on can:1M (Mid-70,
/// 3000 B), 76% does not on can:500k (OS1-128, 1500 B), whose compute is heavier.
inline constexpr double kCycleLinkShareWarned = 0.7;
/// A warning when one scan's messages (POSE_REQUEST, POSE_RESPONSE, MEASUREMENTS at the byte cap,
/// STATE_UPDATE) take more than kCycleLinkShareWarned of a scan period on the link: the host
/// answers one scan at a time, so they and both ends' compute must fit a scan period, or scans
/// queue and time out. Empty for other modes, no cap, an ideal link or a cycle that fits.
std::string scan_cycle_warning(const pipeline::LinkedRunConfig& c, std::string_view link_spec,
                               double scan_period_s);
/// A link spec given as `option` (e.g. "--link"), parsed and validated; common::InputError
/// "OPTION: link 'SPEC': what" when it is not one.
sim_link::LinkConfig parse_link_option(std::string_view option, std::string_view spec);

/// The wall clock the cores' stage timers read [s].
double wall_seconds();
/// Adds "accuracy" (or "accuracy_error") to the summary when ground truth is known.
void add_accuracy(nlohmann::json& summary, const std::optional<common::Trajectory>& gt,
                  const Input& input, const common::Trajectory& estimate,
                  const std::filesystem::path& out);
void print_accuracy(const nlohmann::json& summary);

/// Runs the odometry over the link (every mode but the in-process central one).
void run_linked(const RunOptions& o);

/// `qlio run --hil`: qlio-link, qlio-host and qlio-coprocessor as processes over the emulated
/// link, then the same configuration in virtual time; writes DIR/report.json and the capture.
void run_hil(const RunOptions& o);

}  // namespace qlio::cli
