#pragma once
// Helpers shared by the bag tests: hand-made deterministic sensor data and scratch files.

#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "common/sensor_data.hpp"
#include "dataset/profile.hpp"
#include "dataset/ros_decode.hpp"
#include "tests/test_util.hpp"

namespace qlio::dataset::bag_test {

inline constexpr int64_t kBaseNs = 1'700'000'000'123'456'789;  // an arbitrary epoch time
inline constexpr int64_t kPeriodNs = 100'000'000;              // 10 Hz scans
inline constexpr int64_t kImuStepNs = 2'500'000;               // 400 Hz IMU

using test::TempDir;

inline std::vector<char> read_bytes(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

inline void write_bytes(const std::filesystem::path& path, const std::vector<char>& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

/// The MCD Ouster profile, shrunk to a small organized cloud.
inline DatasetProfile small_ouster_profile(uint32_t rings = 4, uint32_t columns = 8) {
  DatasetProfile p;
  p.name = "test-ouster";
  p.lidar = common::LidarKind::kOuster;
  p.lidar_topic = "/os_cloud_node/points";
  p.imu_topic = "/vn100/imu";
  p.lidar_stamp = LidarStamp::kSweepEnd;
  p.ouster_rings = rings;
  p.ouster_columns = columns;
  return p;
}

inline DatasetProfile livox_profile() {
  DatasetProfile p;
  p.name = "test-livox";
  p.lidar = common::LidarKind::kLivox;
  p.lidar_topic = "/livox/lidar";
  p.imu_topic = "/vn100/imu";
  p.lidar_frame_id = "livox_frame";
  p.lidar_stamp = LidarStamp::kSweepStart;
  return p;
}

/// Scan `k` of an organized Ouster sweep: every field gets a distinct, exactly representable
/// value; one point per scan is a "no return" (all zero but its time).
inline common::LidarScan make_ouster_scan(int k, uint32_t rings = 4, uint32_t columns = 8) {
  common::LidarScan scan;
  scan.kind = common::LidarKind::kOuster;
  scan.height = rings;
  scan.start = common::Stamp::from_ns(kBaseNs + k * kPeriodNs);
  scan.end = scan.start.plus_ns(kPeriodNs);
  for (uint32_t r = 0; r < rings; ++r) {
    for (uint32_t c = 0; c < columns; ++c) {
      const auto i = static_cast<float>(r * columns + c);
      common::LidarPoint p;
      p.p_lidar = {1.5f + 0.25f * i + static_cast<float>(k), -2.0f + 0.125f * i,
                   0.5f - 0.0625f * i};
      p.intensity = 10.0f * i + 0.5f + static_cast<float>(k);
      p.offset_ns = static_cast<uint32_t>(c * (kPeriodNs / columns) + r * 7 + 3);
      p.range_mm = 1000 + 17 * static_cast<uint32_t>(i) + static_cast<uint32_t>(k);
      p.reflectivity = static_cast<uint16_t>(300 + 11 * r + c);
      p.ambient = static_cast<uint16_t>(60000 - 13 * c - r);
      p.ring = static_cast<uint16_t>(r);
      scan.points.push_back(p);
    }
  }
  auto& none = scan.points[(static_cast<size_t>(k) * 5 + 1) % scan.points.size()];
  none = common::LidarPoint{};
  none.offset_ns = 42;
  return scan;
}

/// Scan `k` of a Livox sweep, already in the form a Livox message can carry: intensity equals
/// reflectivity (8 bit), range is |p|, no ambient, ring is the 8-bit line.
inline common::LidarScan make_livox_scan(int k, uint32_t points = 40) {
  common::LidarScan scan;
  scan.kind = common::LidarKind::kLivox;
  scan.height = 1;
  scan.start = common::Stamp::from_ns(kBaseNs + k * kPeriodNs + 5'000'000);
  scan.end = scan.start.plus_ns(kPeriodNs);
  for (uint32_t i = 0; i < points; ++i) {
    common::LidarPoint p;
    const auto f = static_cast<float>(i);
    p.p_lidar = {10.0f + 0.5f * f, -1.0f + 0.03125f * f + static_cast<float>(k), 0.25f * f};
    p.offset_ns = i * 10'000 + static_cast<uint32_t>(k);
    p.reflectivity = static_cast<uint16_t>((i * 37 + static_cast<uint32_t>(k)) % 256);
    p.intensity = static_cast<float>(p.reflectivity);
    p.tag = static_cast<uint8_t>(i % 4 == 0 ? 0x10 : 0);
    p.ring = static_cast<uint16_t>(i % 6);
    p.range_mm = range_mm_of(p.p_lidar);
    scan.points.push_back(p);
  }
  return scan;
}

/// IMU samples at 400 Hz over [kBaseNs, kBaseNs + duration_ns].
inline std::vector<common::ImuSample> make_imu(int64_t duration_ns, int64_t offset_ns = 0) {
  std::vector<common::ImuSample> samples;
  for (int64_t t = 0; t <= duration_ns; t += kImuStepNs) {
    common::ImuSample s;
    s.stamp = common::Stamp::from_ns(kBaseNs + offset_ns + t);
    const double k = static_cast<double>(samples.size());
    s.acc_mps2 = {0.1 * k - 0.3, -0.02 * k, 9.80665 + 1e-3 * k};
    s.gyro_radps = {1e-3 * k, -0.5 + 0.01 * k, 0.125};
    samples.push_back(s);
  }
  return samples;
}

}  // namespace qlio::dataset::bag_test
