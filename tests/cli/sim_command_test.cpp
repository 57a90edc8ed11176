#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/profile.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/trajectory_io.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::cli {
namespace {

struct SensorCase {
  std::string sensor;
  std::string profile;
  common::LidarKind kind;
};
void PrintTo(const SensorCase& c, std::ostream* os) { *os << c.sensor; }

class SimCommandTest : public testing::TestWithParam<SensorCase> {};

// `qlio sim` writes the bag and ground truth; reading the bag back through BagSource gives
// exactly what the simulator streams: the same points, every field, and the same timestamps.
TEST_P(SimCommandTest, GeneratedBagReadsBackIdentically) {
  const SensorCase& c = GetParam();
  const test::TempDir tmp;
  const auto& dir = tmp.path();
  const test::CliRun run =
      test::run_qlio({"sim", "--sequence", "night13", "--sensor", c.sensor, "--duration", "1.2",
                      "--columns", "512", "--out", dir.string(), "--json"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto summary = nlohmann::json::parse(run.out);
  EXPECT_EQ(summary["scans"].get<int>(), 12);
  EXPECT_EQ(summary["imu_samples"].get<int>(), 481);
  ASSERT_TRUE(std::filesystem::exists(dir / "night13.bag"));
  EXPECT_EQ(summary["bag_bytes"].get<uint64_t>(), std::filesystem::file_size(dir / "night13.bag"));

  const dataset::DatasetProfile profile = dataset::load_dataset_profile(c.profile);
  dataset::SimConfig config;
  config.sequence = "night13";
  config.lidar = c.kind;
  config.duration_s = 1.2;
  config.ouster.columns = 512;
  config.T_body_lidar = profile.T_body_lidar;
  dataset::SimSource sim(config);
  dataset::BagSource bag({dir / "night13.bag"}, profile);
  int scans = 0, imus = 0;
  while (auto expected = sim.next()) {
    auto got = bag.next();
    ASSERT_TRUE(got.has_value()) << "bag ended early";
    ASSERT_EQ(expected->index(), got->index());
    if (auto* s = std::get_if<common::LidarScan>(&*expected)) {
      const auto& g = std::get<common::LidarScan>(*got);
      ++scans;
      EXPECT_EQ(s->start, g.start);
      EXPECT_EQ(s->end, g.end);
      EXPECT_EQ(s->height, g.height);
      ASSERT_EQ(s->points.size(), g.points.size());
      for (size_t i = 0; i < s->points.size(); ++i) ASSERT_EQ(s->points[i], g.points[i]) << i;
    } else {
      const auto& e = std::get<common::ImuSample>(*expected);
      const auto& g = std::get<common::ImuSample>(*got);
      ++imus;
      ASSERT_EQ(e.stamp, g.stamp);
      ASSERT_EQ(e.acc_mps2, g.acc_mps2);
      ASSERT_EQ(e.gyro_radps, g.gyro_radps);
    }
  }
  EXPECT_FALSE(bag.next().has_value());
  EXPECT_EQ(scans, 12);
  EXPECT_EQ(imus, 481);

  // Ground truth files: one pose per sweep end, equal in both formats and to the simulator's.
  const common::Trajectory tum = dataset::read_trajectory(dir / "groundtruth.tum");
  const common::Trajectory csv = dataset::read_trajectory(dir / "pose_inW.csv");
  const common::Trajectory truth = sim.ground_truth_at_scans();
  ASSERT_EQ(tum.size(), 12u);
  ASSERT_EQ(csv.size(), 12u);
  for (size_t i = 0; i < truth.size(); ++i) {
    EXPECT_EQ(tum[i].stamp, truth[i].stamp);
    EXPECT_EQ(csv[i].stamp, truth[i].stamp);
    EXPECT_LT((tum[i].T_world_body.translation() - truth[i].T_world_body.translation()).norm(),
              1e-9);
    EXPECT_LT((csv[i].T_world_body.linear() - truth[i].T_world_body.linear()).norm(), 1e-9);
  }
}

INSTANTIATE_TEST_SUITE_P(
    Sensors, SimCommandTest,
    testing::Values(SensorCase{"ouster", "mcd-ouster", common::LidarKind::kOuster},
                    SensorCase{"livox", "mcd-livox", common::LidarKind::kLivox}),
    [](const testing::TestParamInfo<SensorCase>& info) { return info.param.sensor; });

TEST(SimCommand, BadArgumentsAreRejectedWithNonZeroExit) {
  const test::TempDir tmp;
  const auto& dir = tmp.path();
  std::string err;
  const std::vector<std::vector<std::string>> bad_args = {
      {"--sequence", "day99"},
      {"--sensor", "velodyne"},
      {"--columns", "1000"},
      {"--duration", "-3"},
      {"--sensor", "livox", "--profile", "mcd-ouster"}};
  for (const auto& bad : bad_args) {
    std::vector<std::string> args = {"sim", "--out", dir.string()};
    args.insert(args.end(), bad.begin(), bad.end());
    const test::CliRun run = test::run_qlio(args);
    EXPECT_NE(run.code, 0) << bad.front();
    err += run.err;
  }
  EXPECT_NE(err.find("day99"), std::string::npos);
  EXPECT_NE(err.find("profile 'mcd-ouster' is for a ouster LiDAR"), std::string::npos) << err;
  EXPECT_FALSE(std::filesystem::exists(dir / "day02.bag"));
}

}  // namespace
}  // namespace qlio::cli
