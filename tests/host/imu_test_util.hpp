#pragma once
// The IMU stream the host's filter and node tests feed: 400 Hz from t = 100 s, at rest for the
// initializer, then a constant rotation with a varying acceleration (so the interpolation at a
// scan's t_k matters).

#include <Eigen/Core>
#include <cmath>
#include <cstdint>

#include "common/sensor_data.hpp"
#include "common/stamp.hpp"

namespace qlio::test {

inline constexpr int64_t kT0_ns = 100'000'000'000;   // 100 s
inline constexpr int64_t kImuPeriod_ns = 2'500'000;  // 400 Hz
inline constexpr int kStaticSamples = 80;            // 0.2 s at rest for the initializer

inline common::Stamp imu_stamp(int i) { return common::Stamp::from_ns(kT0_ns + i * kImuPeriod_ns); }

/// Sample i of the stream.
inline common::ImuSample imu_sample(int i) {
  common::ImuSample s;
  s.stamp = imu_stamp(i);
  s.acc_mps2 = {0.0, 0.0, 9.81};
  if (i >= kStaticSamples) {
    const double t = (i - kStaticSamples) * kImuPeriod_ns * 1e-9;
    s.gyro_radps = {0.1, -0.2, 0.3};
    s.acc_mps2 += Eigen::Vector3d(0.8 + 0.5 * std::sin(3 * t), -0.4, 0.3 * std::cos(2 * t));
  }
  return s;
}

}  // namespace qlio::test
