#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "common/geometry.hpp"
#include "dataset/metrics.hpp"
#include "dataset/trajectory_io.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::cli {
namespace {

using ::testing::HasSubstr;

std::filesystem::path temp_path(const std::string& file_name) {
  return test::scratch_path("qlio_eval", file_name);
}

/// A 3D curve at 10 Hz, and a noisy estimate of it in another world frame at a later clock.
struct Files {
  std::filesystem::path gt;
  std::filesystem::path est;
};

Files write_gt_and_estimate(double scale_est_gt = 1.0, int64_t est_clock_shift_ns = 0) {
  std::mt19937 rng(5);
  std::normal_distribution<double> noise_m(0.0, 0.02);
  const Eigen::Isometry3d T_est_gt = common::make_pose(
      common::so3_exp(Eigen::Vector3d(0.1, 0.2, 0.7)), Eigen::Vector3d(1.0, 2.0, -0.5));
  common::Trajectory gt, est;
  for (int k = 0; k < 600; ++k) {
    const double t = 0.1 * k;
    const Eigen::Vector3d p(10.0 * std::cos(0.1 * t), 8.0 * std::sin(0.13 * t), std::sin(0.3 * t));
    const Eigen::Matrix3d R = common::so3_exp(Eigen::Vector3d(0.1 * std::sin(t), 0.0, 0.2 * t));
    const common::Stamp stamp =
        common::Stamp::from_ns(1'700'000'000'000'000'000 + k * 100'000'000LL);
    gt.push_back({stamp, common::make_pose(R, p)});
    const Eigen::Vector3d p_noisy = p + Eigen::Vector3d(noise_m(rng), noise_m(rng), noise_m(rng));
    est.push_back(
        {stamp.plus_ns(est_clock_shift_ns),
         common::make_pose(T_est_gt.linear() * R,
                           scale_est_gt * (T_est_gt.linear() * p_noisy) + T_est_gt.translation())});
  }
  const Files files{temp_path("pose_inW.csv"), temp_path("est.tum")};
  dataset::write_mcd_csv(files.gt, gt);
  dataset::write_tum(files.est, est);
  return files;
}

using RunResult = test::CliRun;
constexpr auto run = test::run_qlio;

nlohmann::json run_json(const std::vector<std::string>& args) {
  const RunResult result = run(args);
  EXPECT_EQ(result.code, 0) << result.err;
  return nlohmann::json::parse(result.out);
}

TEST(EvalCommand, JsonHasTheKeysAndMatchesTheLibrary) {
  const Files files = write_gt_and_estimate();
  const nlohmann::json j = run_json({"eval", "--gt", files.gt.string(), "--est", files.est.string(),
                                     "--json", "--rpe-delta", "5"});
  for (const char* key : {"ate_m", "ate_deg", "ate_mean_m", "ate_median_m", "ate_max_m",
                          "rpe_trans_m", "rpe_rot_deg", "rpe_delta", "rpe_unit", "path_length_m",
                          "poses_matched", "poses_gt", "poses_est", "align", "scale"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  dataset::MetricsConfig config;
  config.rpe_delta = 5.0;
  const dataset::TrajectoryMetrics m = dataset::evaluate_trajectory(
      dataset::read_trajectory(files.gt), dataset::read_trajectory(files.est), config);
  EXPECT_DOUBLE_EQ(j["ate_m"].get<double>(), m.ate_trans_m.rmse);
  EXPECT_DOUBLE_EQ(j["ate_deg"].get<double>(), m.ate_rot_deg.rmse);
  EXPECT_DOUBLE_EQ(j["ate_mean_m"].get<double>(), m.ate_trans_m.mean);
  EXPECT_DOUBLE_EQ(j["ate_median_m"].get<double>(), m.ate_trans_m.median);
  EXPECT_DOUBLE_EQ(j["ate_max_m"].get<double>(), m.ate_trans_m.max);
  EXPECT_DOUBLE_EQ(j["rpe_trans_m"].get<double>(), m.rpe_trans_m.rmse);
  EXPECT_DOUBLE_EQ(j["rpe_rot_deg"].get<double>(), m.rpe_rot_deg.rmse);
  EXPECT_DOUBLE_EQ(j["path_length_m"].get<double>(), m.path_length_m);
  EXPECT_EQ(j["rpe_pairs"].get<std::size_t>(), m.rpe_trans_m.count);
  EXPECT_EQ(j["poses_matched"], 600);
  EXPECT_EQ(j["poses_gt"], 600);
  EXPECT_EQ(j["poses_est"], 600);
  EXPECT_EQ(j["align"], "se3");
  EXPECT_EQ(j["scale"], 1.0);
  EXPECT_EQ(j["rpe_delta"], 5.0);
  EXPECT_EQ(j["rpe_unit"], "m");
  // Noise of 0.02 m per axis: ATE RMSE near sqrt(3) * 0.02 once the frame change is removed.
  EXPECT_NEAR(j["ate_m"].get<double>(), std::sqrt(3.0) * 0.02, 0.004);
}

TEST(EvalCommand, Sim3OffsetAndUnitsByName) {
  const Files files = write_gt_and_estimate(0.5, 1'500'000'000);  // half scale, clock +1.5 s
  const nlohmann::json j =
      run_json({"eval", "--gt", files.gt.string(), "--est", files.est.string(), "--json", "--align",
                "sim3", "--offset=-1.5", "--rpe-unit", "frames", "--rpe-delta", "10", "--max-diff",
                "0.001", "--n-to-align", "300"});
  EXPECT_EQ(j["align"], "sim3");
  EXPECT_NEAR(j["scale"].get<double>(), 2.0, 0.01);
  EXPECT_EQ(j["poses_matched"], 600);
  EXPECT_EQ(j["poses_aligned"], 300);
  EXPECT_EQ(j["rpe_unit"], "frames");
  EXPECT_EQ(j["rpe_pairs"], 59);
  EXPECT_LT(j["ate_m"].get<double>(), 0.06);
  const nlohmann::json none =
      run_json({"eval", "--gt", files.gt.string(), "--est", files.est.string(), "--json", "--align",
                "none", "--offset", "-1.5"});
  EXPECT_EQ(none["scale"], 1.0);
  EXPECT_GT(none["ate_m"].get<double>(), 1.0);
}

TEST(EvalCommand, PrintsATableByDefault) {
  const Files files = write_gt_and_estimate();
  const RunResult result = run({"eval", "--gt", files.gt.string(), "--est", files.est.string()});
  EXPECT_EQ(result.code, 0) << result.err;
  EXPECT_THAT(result.out, HasSubstr("600 matched"));
  EXPECT_THAT(result.out, HasSubstr("ATE trans [m]"));
  EXPECT_THAT(result.out, HasSubstr("RPE rot [deg]"));
  EXPECT_THAT(result.out, HasSubstr("alignment: se3"));
}

TEST(EvalCommand, BadArgumentsExitNonZero) {
  const Files files = write_gt_and_estimate();
  const std::string gt = files.gt.string(), est = files.est.string();
  const std::vector<std::vector<std::string>> bad = {
      {"eval", "--gt", gt},
      {"eval", "--est", est},
      {"eval", "--gt", gt, "--est", est, "--align", "bogus"},
      {"eval", "--gt", gt, "--est", est, "--align", "0"},
      {"eval", "--gt", gt, "--est", est, "--rpe-unit", "parsecs"},
      {"eval", "--gt", gt, "--est", est, "--rpe-unit", "1"},
      {"eval", "--gt", gt, "--est", est, "--rpe-delta", "-3"},
      {"eval", "--gt", gt, "--est", est, "--max-diff", "-0.1"},
      {"eval", "--gt", gt, "--est", est, "--n-to-align", "-1"},
      {"eval", "--gt", gt, "--est", est, "--rpe-unit", "frames", "--rpe-delta", "2.5"},
      {"eval", "--gt", gt, "--est", est, "--n-to-align", "2"},
  };
  for (const auto& args : bad) {
    const RunResult result = run(args);
    EXPECT_NE(result.code, 0) << ::testing::PrintToString(args);
    EXPECT_FALSE(result.err.empty()) << ::testing::PrintToString(args);
  }
}

TEST(EvalCommand, BadFilesAndUnmatchedStampsExplainThemselves) {
  // The estimate's clock is 1.55 s ahead: off the 10 Hz grid by 50 ms, so nothing matches.
  const Files files = write_gt_and_estimate(1.0, 1'550'000'000);
  const std::string missing = temp_path("missing.tum").string();
  const RunResult no_file = run({"eval", "--gt", missing, "--est", files.est.string()});
  EXPECT_EQ(no_file.code, 2);
  EXPECT_THAT(no_file.err, HasSubstr(missing));
  const RunResult unmatched = run({"eval", "--gt", files.gt.string(), "--est", files.est.string()});
  EXPECT_EQ(unmatched.code, 2);
  EXPECT_THAT(unmatched.err, HasSubstr("only 0 of 600 poses"));
  EXPECT_THAT(unmatched.err, HasSubstr("--offset"));
  EXPECT_THAT(unmatched.err, HasSubstr("--max-diff"));
  const RunResult fixed =
      run({"eval", "--gt", files.gt.string(), "--est", files.est.string(), "--offset", "-1.55"});
  EXPECT_EQ(fixed.code, 0) << fixed.err;
}

}  // namespace
}  // namespace qlio::cli
