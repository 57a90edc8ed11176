#include "pipeline/central_odometry.hpp"

#include <gtest/gtest.h>

#include "dataset/metrics.hpp"
#include "dataset/sim_source.hpp"
#include "pipeline/lio_profile.hpp"

namespace qlio::pipeline {
namespace {

struct RunResult {
  common::Trajectory estimate, ground_truth;
  std::vector<ScanReport> reports;
};

RunResult run_simulated(const std::string& profile_name, const std::string& sequence,
                        double duration_s) {
  const LioProfile profile = load_lio_profile(profile_name);
  dataset::SimConfig sim = dataset::sim_config_for(profile.dataset, sequence);
  sim.duration_s = duration_s;
  dataset::SimSource source(sim);
  CentralOdometry odometry(profile.central);
  RunResult run;
  auto take = [&](std::vector<ScanReport> reports) {
    for (auto& r : reports) {
      run.estimate.push_back(r.pose);
      run.reports.push_back(std::move(r));
    }
  };
  while (auto event = source.next()) take(odometry.add(*event));
  take(odometry.finish());
  run.ground_truth = source.ground_truth_at_scans();
  return run;
}

common::ImuSample resting_imu(double t_s) {
  return {common::Stamp::from_sec(t_s), {0.0, 0.0, -9.81}, {0.0, 0.0, 0.0}};
}

common::LidarScan empty_scan(double start_s, double end_s) {
  common::LidarScan scan;
  scan.start = common::Stamp::from_sec(start_s);
  scan.end = common::Stamp::from_sec(end_s);
  return scan;
}

// Scans before the IMU initialized are dropped and counted; a scan completes only once an IMU
// sample at or after its end arrived; a scan older than the filter's time is dropped as late.
TEST(CentralOdometry, ScanBookkeepingFollowsTheImu) {
  CentralOdometry odometry(CentralConfig{});
  EXPECT_TRUE(odometry.add(empty_scan(99.9, 100.0)).empty());
  EXPECT_TRUE(odometry.add(resting_imu(100.0)).empty());  // the init needs 20 samples
  EXPECT_EQ(odometry.scans_before_init(), 0);  // still waiting for an IMU sample past its end
  EXPECT_TRUE(odometry.add(resting_imu(100.0025)).empty());
  EXPECT_EQ(odometry.scans_before_init(), 1);
  for (int i = 2; i < 40; ++i) EXPECT_TRUE(odometry.add(resting_imu(100.0 + 0.0025 * i)).empty());
  ASSERT_TRUE(odometry.estimator().initialized());
  EXPECT_TRUE(odometry.add(empty_scan(100.0, 100.1)).empty());  // waits for IMU past 100.1
  std::vector<ScanReport> reports;
  for (int i = 40; i < 44 && reports.empty(); ++i)
    reports = odometry.add(resting_imu(100.0 + 0.0025 * i));
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].pose.stamp, common::Stamp::from_sec(100.1));
  EXPECT_TRUE(odometry.add(resting_imu(100.2)).empty());
  EXPECT_TRUE(odometry.add(empty_scan(100.0, 100.15)).empty());
  EXPECT_TRUE(odometry.add(resting_imu(100.21)).empty());
  EXPECT_EQ(odometry.scans_late(), 1);
  // At rest the pose stays put.
  EXPECT_LT(odometry.estimator().belief().x.p_world_m.norm(), 1e-9);
}

class CentralOdometrySim : public ::testing::TestWithParam<std::string> {};

// End to end on 10 s of simulated day02 (1 s static, then accelerating to cruise speed) with
// the sensor's MCD profile: every scan after the first is updated, and the trajectory error
// against the simulator's ground truth stays within a small fraction of the path.
TEST_P(CentralOdometrySim, TenSecondsOfDay02TrackGroundTruth) {
  const RunResult run = run_simulated(GetParam(), "day02", 10.0);
  ASSERT_GE(run.reports.size(), 95u);
  EXPECT_TRUE(run.reports.front().map_initialized);
  for (size_t i = 1; i < run.reports.size(); ++i) {
    EXPECT_TRUE(run.reports[i].updated) << "scan " << i;
    EXPECT_GT(run.reports[i].points_used, 100u) << "scan " << i;
  }
  const dataset::TrajectoryMetrics m =
      dataset::evaluate_trajectory(run.ground_truth, run.estimate, dataset::MetricsConfig{});
  EXPECT_GE(m.poses_matched, run.reports.size() - 1);
  EXPECT_GT(m.path_length_m, 20.0);
  EXPECT_LT(m.ate_trans_m.rmse, 0.005 * m.path_length_m) << "path " << m.path_length_m << " m";
  EXPECT_LT(m.ate_trans_m.max, 0.01 * m.path_length_m);
  EXPECT_LT(m.ate_rot_deg.rmse, 0.5);
  std::cout << GetParam() << ": ATE " << m.ate_trans_m.rmse << " m over " << m.path_length_m
            << " m, " << m.ate_rot_deg.rmse << " deg\n";
}

INSTANTIATE_TEST_SUITE_P(Sensors, CentralOdometrySim, ::testing::Values("mcd-ouster", "mcd-livox"),
                         [](const auto& info) {
                           return info.param == "mcd-ouster" ? std::string("Ouster")
                                                             : std::string("Livox");
                         });

}  // namespace
}  // namespace qlio::pipeline
