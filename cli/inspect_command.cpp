// qlio inspect: stream ROS1 bags through a dataset profile and summarize what they hold.

#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <filesystem>
#include <iostream>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <variant>
#include <vector>

#include "cli/commands.hpp"
#include "common/sensor_data.hpp"
#include "common/stamp.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/profile.hpp"

namespace qlio::cli {
namespace {

struct InspectOptions {
  std::vector<std::string> bags;
  std::string profile;
  bool json = false;
  bool verify_chunks = false;
};

/// Running statistics over the streamed events (constant memory).
struct BagStats {
  uint64_t scans = 0;
  uint64_t points = 0;
  uint64_t min_points = std::numeric_limits<uint64_t>::max();
  uint64_t max_points = 0;
  std::string shape;  ///< Ouster: "rings x columns" of the scans, "varies" if they differ
  uint64_t imu_samples = 0;
  common::Stamp first_imu, last_imu;
  common::Stamp first{std::numeric_limits<int64_t>::max()};
  common::Stamp last{std::numeric_limits<int64_t>::min()};

  void add(const common::SensorEvent& event) {
    if (const auto* imu = std::get_if<common::ImuSample>(&event)) {
      if (imu_samples++ == 0) first_imu = imu->stamp;
      last_imu = imu->stamp;
      span(imu->stamp, imu->stamp);
      return;
    }
    const auto& scan = std::get<common::LidarScan>(event);
    ++scans;
    points += scan.points.size();
    min_points = std::min<uint64_t>(min_points, scan.points.size());
    max_points = std::max<uint64_t>(max_points, scan.points.size());
    span(scan.start, scan.end);
    if (scan.kind == common::LidarKind::kOuster) {
      const auto height = std::max<uint32_t>(scan.height, 1);
      const auto this_shape = fmt::format("{} x {}", height, scan.points.size() / height);
      shape = scans == 1 || shape == this_shape ? this_shape : "varies";
    }
  }

  void span(common::Stamp from, common::Stamp to) {
    first = std::min(first, from);
    last = std::max(last, to);
  }

  double mean_points() const { return scans == 0 ? 0.0 : static_cast<double>(points) / scans; }
  double imu_rate_hz() const {
    const double dt = last_imu.sec_since(first_imu);
    return imu_samples < 2 || dt <= 0.0 ? 0.0 : static_cast<double>(imu_samples - 1) / dt;
  }
  double duration_s() const { return scans + imu_samples == 0 ? 0.0 : last.sec_since(first); }
};

std::string stamp_text(common::Stamp t) {
  return fmt::format("{}.{:09d}", t.ns / common::kNsPerSec, t.ns % common::kNsPerSec);
}

std::string topic_text(const dataset::BagSource& source, const std::string& topic) {
  std::string out;
  for (const auto& t : source.topics()) {
    if (t.topic != topic) continue;
    out += fmt::format("{}{} [{}] ({} messages in {})", out.empty() ? "" : "; ", t.topic,
                       t.datatype, t.messages, t.bag.string());
  }
  return out;
}

nlohmann::json topics_json(const dataset::BagSource& source) {
  auto out = nlohmann::json::array();
  for (const auto& t : source.topics()) {
    out.push_back({{"bag", t.bag.string()},
                   {"topic", t.topic},
                   {"type", t.datatype},
                   {"messages", t.messages}});
  }
  return out;
}

void print_json(const InspectOptions& opts, const dataset::DatasetProfile& profile,
                const dataset::BagSource& source, const BagStats& s) {
  const bool any = s.scans + s.imu_samples > 0;
  const nlohmann::json out = {
      {"bags", opts.bags},
      {"profile", profile.name},
      {"lidar", std::string(common::to_string(profile.lidar))},
      {"lidar_topic", profile.lidar_topic},
      {"imu_topic", profile.imu_topic},
      {"topics", topics_json(source)},
      {"scans", s.scans},
      {"points_per_scan",
       {{"min", s.scans == 0 ? 0 : s.min_points},
        {"mean", s.mean_points()},
        {"max", s.max_points}}},
      {"cloud_shape", s.shape},
      {"imu_samples", s.imu_samples},
      {"imu_rate_hz", s.imu_rate_hz()},
      {"start_ns", any ? s.first.ns : 0},
      {"end_ns", any ? s.last.ns : 0},
      {"duration_s", s.duration_s()},
  };
  std::cout << out.dump(2) << "\n";
}

void print_text(const InspectOptions& opts, const dataset::DatasetProfile& profile,
                const dataset::BagSource& source, const BagStats& s) {
  std::string bags;
  for (const auto& b : opts.bags) bags += (bags.empty() ? "" : ", ") + b;
  std::cout << fmt::format("bags:        {}\n", bags)
            << fmt::format("profile:     {} ({}, header stamp = {}, scan period {:.3f} s)\n",
                           profile.name, common::to_string(profile.lidar),
                           dataset::to_string(profile.lidar_stamp), profile.scan_period_s)
            << fmt::format("lidar topic: {}\n", topic_text(source, profile.lidar_topic))
            << fmt::format("imu topic:   {}\n", topic_text(source, profile.imu_topic))
            << fmt::format("scans:       {} (points per scan min {} / mean {:.1f} / max {}{})\n",
                           s.scans, s.scans == 0 ? 0 : s.min_points, s.mean_points(), s.max_points,
                           s.shape.empty() ? "" : "; rings x columns " + s.shape)
            << fmt::format("imu samples: {} at {:.1f} Hz\n", s.imu_samples, s.imu_rate_hz());
  if (s.scans + s.imu_samples > 0) {
    std::cout << fmt::format("time span:   {} .. {} s ({:.3f} s)\n", stamp_text(s.first),
                             stamp_text(s.last), s.duration_s());
  }
}

void run_inspect(const InspectOptions& opts) {
  const dataset::DatasetProfile profile = dataset::load_dataset_profile(opts.profile);
  const std::vector<std::filesystem::path> paths(opts.bags.begin(), opts.bags.end());
  dataset::BagSource source(paths, profile, {.verify_compressed_chunks = opts.verify_chunks});
  BagStats stats;
  while (const auto event = source.next()) stats.add(*event);
  if (opts.json) {
    print_json(opts, profile, source, stats);
  } else {
    print_text(opts, profile, source, stats);
  }
}

}  // namespace

void add_inspect_command(CLI::App& app) {
  auto opts = std::make_shared<InspectOptions>();
  auto* cmd = app.add_subcommand("inspect",
                                 "Stream ROS1 bags through a dataset profile and "
                                 "summarize them (scans, points, IMU rate, time span)");
  cmd->add_option("--bag", opts->bags, "ROS1 bag file; repeat for bags split per sensor")
      ->required();
  cmd->add_option("--profile", opts->profile,
                  "dataset profile: a name in the config directory (mcd-ouster, mcd-livox) or a "
                  "YAML file")
      ->required();
  cmd->add_flag("--json", opts->json, "print the summary as JSON");
  cmd->add_flag("--verify-chunks", opts->verify_chunks,
                "also check inside every compressed chunk first (decompresses them twice)");
  cmd->callback([opts] { run_inspect(*opts); });
}

}  // namespace qlio::cli
