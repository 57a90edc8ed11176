// `qlio sim`: generate a simulated MCD-like sequence as a ROS1 bag plus ground truth.
#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>
#include <utility>
#include <vector>

#include "cli/commands.hpp"
#include "cli/option_checks.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/metrics.hpp"
#include "dataset/profile.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/trajectory_io.hpp"

namespace qlio::cli {
namespace {

struct SimOptions {
  std::string sequence = "day02";
  std::string sensor = "ouster";
  double duration_s = 60.0;
  uint64_t seed = 0;
  std::string out_dir = "qlio-sim";
  int columns = 1024;
  std::string profile;  ///< empty: mcd-<sensor>
  std::string compression = "none";
  bool write_bag = true;
  bool noise = true;
  bool json = false;
};

/// What a run produced, counted from the data itself.
struct SimStats {
  int64_t scans = 0, imu_samples = 0, points = 0, returns = 0;
  int64_t min_points = std::numeric_limits<int64_t>::max(), max_points = 0;
  double path_length_m = 0.0, max_speed_mps = 0.0;
  uint64_t bag_bytes = 0;
  double wall_s = 0.0;
};

class ProgressLine {
 public:
  explicit ProgressLine(double total_s) : total_s_(total_s), last_(Clock::now()) {}
  void update(double sim_s) {
    const auto now = Clock::now();
    if (now - last_ < std::chrono::seconds(2)) return;
    last_ = now;
    std::cerr << fmt::format("qlio sim: {:.1f}/{:.1f} s simulated ({:.0f}%)\n", sim_s, total_s_,
                             100.0 * sim_s / total_s_);
  }

 private:
  using Clock = std::chrono::steady_clock;
  double total_s_;
  Clock::time_point last_;
};

/// Writes the bag on a second thread so that ray casting and disk I/O overlap. Batches of events
/// (one sweep and the IMU samples before it) pass through a short bounded queue; an error in the
/// writer is rethrown by push() or finish().
class PipelinedBagWriter {
 public:
  explicit PipelinedBagWriter(dataset::BagWriter writer)
      : writer_(std::move(writer)), thread_([this] { drain(); }) {}
  ~PipelinedBagWriter() {
    if (thread_.joinable()) stop_and_join();
  }
  PipelinedBagWriter(const PipelinedBagWriter&) = delete;
  PipelinedBagWriter& operator=(const PipelinedBagWriter&) = delete;

  void push(std::vector<common::SensorEvent> batch) {
    std::unique_lock lock(mutex_);
    changed_.wait(lock, [this] { return queue_.size() < kMaxBatches || error_; });
    if (error_) std::rethrow_exception(error_);
    queue_.push_back(std::move(batch));
    changed_.notify_all();
  }

  /// Writes what is queued, closes the bag, and rethrows any writer error.
  void finish() {
    stop_and_join();
    if (error_) std::rethrow_exception(error_);
    writer_.close();
  }

 private:
  static constexpr size_t kMaxBatches = 3;

  void stop_and_join() {
    {
      std::lock_guard lock(mutex_);
      done_ = true;
    }
    changed_.notify_all();
    thread_.join();
  }

  void drain() {
    while (true) {
      std::vector<common::SensorEvent> batch;
      {
        std::unique_lock lock(mutex_);
        changed_.wait(lock, [this] { return !queue_.empty() || done_; });
        if (queue_.empty()) return;
        batch = std::move(queue_.front());
        queue_.pop_front();
        changed_.notify_all();
      }
      try {
        for (const auto& event : batch)
          std::visit([this](const auto& e) { writer_.write(e); }, event);
      } catch (...) {
        std::lock_guard lock(mutex_);
        error_ = std::current_exception();
        changed_.notify_all();
        return;
      }
    }
  }

  dataset::BagWriter writer_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<std::vector<common::SensorEvent>> queue_;
  bool done_ = false;
  std::exception_ptr error_;
  std::thread thread_;  // last: starts once the members it uses exist
};

dataset::SimConfig make_sim_config(const SimOptions& o, const dataset::DatasetProfile& profile) {
  const auto lidar = o.sensor == "ouster" ? common::LidarKind::kOuster : common::LidarKind::kLivox;
  if (profile.lidar != lidar) {
    throw common::InputError(fmt::format("profile '{}' is for a {} LiDAR, but --sensor is {}",
                                         profile.name, common::to_string(profile.lidar), o.sensor));
  }
  dataset::SimConfig c = dataset::sim_config_for(profile, o.sequence);
  c.seed = o.seed;
  c.duration_s = o.duration_s;
  c.ouster.columns = o.columns;
  c.noise = o.noise;
  return c;
}

void count_scan(const common::LidarScan& scan, SimStats& stats) {
  const auto n = static_cast<int64_t>(scan.points.size());
  ++stats.scans;
  stats.points += n;
  stats.min_points = std::min(stats.min_points, n);
  stats.max_points = std::max(stats.max_points, n);
  for (const auto& p : scan.points) stats.returns += p.range_mm > 0 ? 1 : 0;
}

// Path length as `qlio eval` measures it (along the written ground truth); top speed sampled
// at 100 Hz from the exact velocity.
void measure_motion(const dataset::SimSource& source, const common::Trajectory& gt,
                    double duration_s, SimStats& stats) {
  constexpr double kStep_s = 0.01;
  stats.path_length_m = dataset::path_length_m(gt);
  for (double t = 0.0; t <= duration_s + 1e-9; t += kStep_s) {
    stats.max_speed_mps =
        std::max(stats.max_speed_mps, source.trajectory().state(t).v_world_mps.norm());
  }
}

nlohmann::json to_json(const SimOptions& o, const dataset::SimSource& source, const SimStats& s,
                       const std::filesystem::path& bag) {
  const double mean_points = s.scans ? static_cast<double>(s.points) / s.scans : 0.0;
  return {
      {"sequence", o.sequence},
      {"sensor", source.describe()},
      {"seed", source.seed()},
      {"duration_s", o.duration_s},
      {"scans", s.scans},
      {"imu_samples", s.imu_samples},
      {"points_per_scan_mean", mean_points},
      {"points_per_scan_min", s.scans ? s.min_points : 0},
      {"points_per_scan_max", s.max_points},
      {"returns_per_scan_mean", s.scans ? static_cast<double>(s.returns) / s.scans : 0.0},
      {"path_length_m", s.path_length_m},
      {"max_speed_mps", s.max_speed_mps},
      {"scene_primitives", source.scene().primitives().size()},
      {"bag", o.write_bag ? bag.string() : ""},
      {"bag_bytes", s.bag_bytes},
      {"bag_bytes_per_s", s.bag_bytes / o.duration_s},
      {"wall_s", s.wall_s},
      {"speed_ratio", o.duration_s / s.wall_s},
  };
}

void print_summary(const nlohmann::json& j, const std::filesystem::path& out) {
  std::cout << fmt::format("qlio sim: {} ({} s simulated in {:.2f} s wall, {:.2f}x real time)\n",
                           j["sensor"].get<std::string>(), j["duration_s"].get<double>(),
                           j["wall_s"].get<double>(), j["speed_ratio"].get<double>());
  std::cout << fmt::format("  scans          {}  ({:.0f} points per scan, {:.0f} returns)\n",
                           j["scans"].get<int64_t>(), j["points_per_scan_mean"].get<double>(),
                           j["returns_per_scan_mean"].get<double>());
  std::cout << fmt::format("  imu samples    {}\n", j["imu_samples"].get<int64_t>());
  std::cout << fmt::format("  path length    {:.1f} m (max speed {:.1f} m/s), {} scene solids\n",
                           j["path_length_m"].get<double>(), j["max_speed_mps"].get<double>(),
                           j["scene_primitives"].get<size_t>());
  if (!j["bag"].get<std::string>().empty()) {
    std::cout << fmt::format("  bag            {} ({:.1f} MB, {:.2f} MB per second of data)\n",
                             j["bag"].get<std::string>(), j["bag_bytes"].get<double>() / 1e6,
                             j["bag_bytes_per_s"].get<double>() / 1e6);
  }
  std::cout << fmt::format("  ground truth   {} and {}\n", (out / "groundtruth.tum").string(),
                           (out / "pose_inW.csv").string());
}

void run_sim(const SimOptions& o) {
  const dataset::DatasetProfile profile =
      dataset::load_dataset_profile(o.profile.empty() ? "mcd-" + o.sensor : o.profile);
  const std::filesystem::path out = common::make_output_dir(o.out_dir);
  const auto t_start = std::chrono::steady_clock::now();
  dataset::SimSource source(make_sim_config(o, profile));
  const std::filesystem::path bag_path = out / (o.sequence + ".bag");
  std::optional<PipelinedBagWriter> bag;
  if (o.write_bag) {
    dataset::BagWriterConfig bag_config;
    bag_config.compression = dataset::parse_bag_compression(o.compression);
    bag.emplace(dataset::BagWriter(bag_path, profile, bag_config));
  }

  SimStats stats;
  ProgressLine progress(o.duration_s);
  std::vector<common::SensorEvent> batch;  // the events up to and including one sweep
  while (auto event = source.next()) {
    if (const auto* scan = std::get_if<common::LidarScan>(&*event)) {
      count_scan(*scan, stats);
      progress.update(scan->end.sec_since(source.t0()));
    } else {
      ++stats.imu_samples;
    }
    const bool end_of_batch = std::holds_alternative<common::LidarScan>(*event);
    if (bag) batch.push_back(std::move(*event));
    if (bag && end_of_batch) bag->push(std::exchange(batch, {}));
  }
  if (bag) {
    bag->push(std::move(batch));
    bag->finish();
    stats.bag_bytes = std::filesystem::file_size(bag_path);
  }
  const common::Trajectory gt = source.ground_truth_at_scans();
  dataset::write_tum(out / "groundtruth.tum", gt);
  dataset::write_mcd_csv(out / "pose_inW.csv", gt);
  stats.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  measure_motion(source, gt, o.duration_s, stats);

  nlohmann::json summary = to_json(o, source, stats, bag_path);
  std::ofstream(out / "sim_summary.json") << summary.dump(2) << "\n";
  if (o.json) {
    std::cout << summary.dump(2) << "\n";
  } else {
    print_summary(summary, out);
  }
}

}  // namespace

void add_sim_command(CLI::App& app) {
  auto opts = std::make_shared<SimOptions>();
  auto* cmd = app.add_subcommand(
      "sim", "Simulate an MCD-like sequence: ROS1 bag (MCD topics and layouts) + ground truth");
  cmd->add_option("--sequence", opts->sequence, "Sequence (route, terrain and scene)")
      ->check(CLI::IsMember(dataset::sequence_names()))
      ->capture_default_str();
  cmd->add_option("--sensor", opts->sensor, "LiDAR: ouster (OS1-128) or livox (Mid-70)")
      ->check(CLI::IsMember({"ouster", "livox"}))
      ->capture_default_str();
  cmd->add_option("--duration", opts->duration_s, "Simulated seconds")
      ->check(finite_in(0.1, 86400.0))
      ->capture_default_str();
  cmd->add_option("--seed", opts->seed, "World and noise seed (0: the sequence's own)")
      ->check(whole_number())
      ->capture_default_str();
  cmd->add_option("--out", opts->out_dir,
                  "Output directory: NAME.bag, groundtruth.tum, pose_inW.csv")
      ->capture_default_str();
  cmd->add_option("--columns", opts->columns, "OS1-128 columns per sweep")
      ->check(CLI::IsMember({512, 1024, 2048}))
      ->capture_default_str();
  cmd->add_option("--profile", opts->profile,
                  "Dataset profile (topics, extrinsics): name in config/ or a YAML file "
                  "[default: mcd-<sensor>]");
  cmd->add_option("--compression", opts->compression, "Bag chunk compression")
      ->check(CLI::IsMember({"none", "lz4", "bz2"}))
      ->capture_default_str();
  cmd->add_flag("!--no-bag", opts->write_bag, "Stream the sensors without writing a bag");
  cmd->add_flag("!--no-noise", opts->noise, "Exact IMU and ranges (no sensor noise)");
  cmd->add_flag("--json", opts->json, "Print the summary as JSON");
  cmd->callback([opts] { run_sim(*opts); });
}

}  // namespace qlio::cli
