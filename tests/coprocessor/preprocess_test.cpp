#include "coprocessor/preprocess.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace qlio::coprocessor {
namespace {

common::LidarPoint make_point(const Eigen::Vector3f& p, uint32_t offset_ns) {
  common::LidarPoint point;
  point.p_lidar = p;
  point.offset_ns = offset_ns;
  return point;
}

common::LidarScan make_scan(std::vector<common::LidarPoint> points) {
  common::LidarScan scan;
  scan.start = common::Stamp::from_ns(1'644'822'000'000'000'000);
  scan.end = scan.start.plus_ns(100'000'000);
  scan.points = std::move(points);
  return scan;
}

TEST(Preprocess, DropsNoReturnNonFiniteBlindAndFarPoints) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  common::LidarScan scan = make_scan({
      make_point({0.f, 0.f, 0.f}, 0),        // no return
      make_point({nan, 1.f, 1.f}, 1),        // non-finite
      make_point({inf, 0.f, 0.f}, 2),        // non-finite
      make_point({0.3f, 0.3f, 0.f}, 3),      // |p| = 0.42 < blind
      make_point({0.f, 0.f, 0.5f}, 4),       // |p| = blind: kept
      make_point({3.f, 4.f, 0.f}, 5),        // 5 m: kept
      make_point({0.f, -149.9f, 0.f}, 6),    // inside max range: kept
      make_point({90.f, 0.f, 120.f}, 7),     // |p| = 150 (exactly max): kept
      make_point({100.f, 100.f, 100.f}, 8),  // 173 m > max
      make_point({-1.f, -2.f, 2.f}, 9),      // 3 m: kept
  });
  PreprocessConfig config;
  config.blind_m = 0.5;
  config.max_range_m = 150.0;
  const TimedCloud cloud = preprocess(scan, config);
  ASSERT_EQ(cloud.size(), 5u);
  EXPECT_EQ(cloud[0].p_lidar, Eigen::Vector3f(0.f, 0.f, 0.5f));
  EXPECT_EQ(cloud[1].p_lidar, Eigen::Vector3f(3.f, 4.f, 0.f));
  EXPECT_EQ(cloud[2].p_lidar, Eigen::Vector3f(0.f, -149.9f, 0.f));
  EXPECT_EQ(cloud[3].p_lidar, Eigen::Vector3f(90.f, 0.f, 120.f));
  EXPECT_EQ(cloud[4].p_lidar, Eigen::Vector3f(-1.f, -2.f, 2.f));
}

TEST(Preprocess, PointFilterKeepsEveryNthValidReturn) {
  // 20 valid returns with an invalid one after each: every 3rd valid one survives (0, 3, ...).
  std::vector<common::LidarPoint> points;
  for (uint32_t i = 0; i < 20; ++i) {
    points.push_back(make_point({2.f + static_cast<float>(i), 0.f, 0.f}, i * 1000));
    points.push_back(make_point({0.f, 0.f, 0.f}, i * 1000 + 1));
  }
  PreprocessConfig config;
  config.point_filter_num = 3;
  const TimedCloud cloud = preprocess(make_scan(points), config);
  ASSERT_EQ(cloud.size(), 7u);  // valid returns 0, 3, 6, 9, 12, 15, 18
  for (size_t j = 0; j < cloud.size(); ++j) {
    EXPECT_FLOAT_EQ(cloud[j].p_lidar.x(), 2.f + 3.f * static_cast<float>(j));
  }
  config.point_filter_num = 1;
  EXPECT_EQ(preprocess(make_scan(points), config).size(), 20u);
  config.point_filter_num = 0;  // treated as 1
  EXPECT_EQ(preprocess(make_scan(points), config).size(), 20u);
}

TEST(Preprocess, TimesAreRelativeToScanEndInSeconds) {
  common::LidarScan scan =
      make_scan({make_point({1.f, 1.f, 1.f}, 0), make_point({1.f, 1.f, 1.f}, 25'000'000),
                 make_point({1.f, 1.f, 1.f}, 100'000'000)});
  const TimedCloud cloud = preprocess(scan, {});
  ASSERT_EQ(cloud.size(), 3u);
  EXPECT_FLOAT_EQ(cloud[0].t_rel_end_s, -0.1f);
  EXPECT_FLOAT_EQ(cloud[1].t_rel_end_s, -0.075f);
  EXPECT_EQ(cloud[2].t_rel_end_s, 0.f);
  // A scan end that is not start + offset span: still (start + offset - end).
  scan.end = scan.start.plus_ns(120'000'000);
  EXPECT_FLOAT_EQ(preprocess(scan, {})[2].t_rel_end_s, -0.02f);
}

TEST(Preprocess, OutputIsStablySortedByTime) {
  // A ring-major organized cloud: 4 rings x 6 columns, column c fired at c * 10 ms. Storage order
  // is by ring, so times repeat; the output must be by time, and by ring within one column.
  std::vector<common::LidarPoint> points;
  for (int ring = 0; ring < 4; ++ring) {
    for (int col = 0; col < 6; ++col) {
      points.push_back(make_point({10.f + static_cast<float>(col), static_cast<float>(ring), 0.f},
                                  static_cast<uint32_t>(col) * 10'000'000u));
    }
  }
  // Plus a large unsorted range of offsets to exercise every radix digit.
  for (uint32_t i = 0; i < 2000; ++i) {
    points.push_back(make_point({20.f, 0.05f * static_cast<float>(i), 0.f},
                                (i * 2'654'435'761u) % 100'000'000u));
  }
  const TimedCloud cloud = preprocess(make_scan(points), {});
  ASSERT_EQ(cloud.size(), points.size());
  for (size_t j = 1; j < cloud.size(); ++j) {
    ASSERT_LE(cloud[j - 1].t_rel_end_s, cloud[j].t_rel_end_s) << j;
  }
  // Stability: the organized points of one column come out in ring order.
  int last_col = -1, last_ring = -1;
  for (const TimedPoint& p : cloud) {
    if (p.p_lidar.x() >= 20.f) continue;
    const int col = static_cast<int>(p.p_lidar.x()) - 10, ring = static_cast<int>(p.p_lidar.y());
    if (col == last_col)
      EXPECT_EQ(ring, last_ring + 1);
    else
      EXPECT_EQ(ring, 0);
    last_col = col;
    last_ring = ring;
  }
  // Times match the input offsets one to one.
  for (const TimedPoint& p : cloud) {
    if (p.p_lidar.x() < 20.f) continue;
    const auto i = static_cast<uint32_t>(std::lround(p.p_lidar.y() / 0.05f));
    const double expected_s = static_cast<double>((i * 2'654'435'761u) % 100'000'000u) * 1e-9 - 0.1;
    EXPECT_NEAR(p.t_rel_end_s, expected_s, 1e-8);
  }
}

TEST(Preprocess, AlreadySortedScanKeepsInputOrder) {
  std::vector<common::LidarPoint> points;
  for (uint32_t i = 0; i < 100; ++i) {
    points.push_back(make_point({5.f, static_cast<float>(i), 0.f}, (i / 10) * 1000));
  }
  const TimedCloud cloud = preprocess(make_scan(points), {});
  ASSERT_EQ(cloud.size(), 100u);
  for (size_t j = 0; j < cloud.size(); ++j) EXPECT_EQ(cloud[j].p_lidar.y(), static_cast<float>(j));
}

}  // namespace
}  // namespace qlio::coprocessor
