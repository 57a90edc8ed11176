#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "dataset/bag_writer.hpp"
#include "tests/cli/cli_test_util.hpp"
#include "tests/dataset/bag_test_util.hpp"

namespace qlio::cli {
namespace {

using testing::AllOf;
using testing::HasSubstr;
namespace bt = dataset::bag_test;

using CommandResult = test::CliRun;
constexpr auto qlio = test::run_qlio;

/// A profile file for the small test clouds (4 rings x 8 columns).
std::string write_profile(const bt::TempDir& dir) {
  const auto path = dir.file("small-ouster.yaml");
  std::ofstream(path) << R"(dataset:
  lidar: ouster
  lidar_topic: /os_cloud_node/points
  imu_topic: /vn100/imu
  lidar_stamp: sweep_end
  ouster_rings: 4
  ouster_columns: 8
  T_body_lidar:
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_m: [0, 0, 0]
)";
  return path.string();
}

std::string write_ouster_bag(const bt::TempDir& dir) {
  const auto path = dir.file("os.bag");
  dataset::BagWriter writer(path, bt::small_ouster_profile(), {dataset::BagCompression::kLz4});
  for (const auto& s : bt::make_imu(3 * bt::kPeriodNs)) writer.write(s);
  for (int k = 0; k < 3; ++k) writer.write(bt::make_ouster_scan(k));
  return path.string();
}

TEST(InspectCommand, JsonSummaryOfAnOusterBag) {
  bt::TempDir dir;
  const CommandResult run = qlio({"inspect", "--bag", write_ouster_bag(dir), "--profile",
                                  write_profile(dir), "--json", "--verify-chunks"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto j = nlohmann::json::parse(run.out);
  EXPECT_EQ(j["profile"], "small-ouster");
  EXPECT_EQ(j["scans"], 3);
  EXPECT_EQ(j["points_per_scan"]["min"], 32);
  EXPECT_EQ(j["points_per_scan"]["mean"], 32.0);
  EXPECT_EQ(j["points_per_scan"]["max"], 32);
  EXPECT_EQ(j["imu_samples"], 121);
  EXPECT_NEAR(j["imu_rate_hz"].get<double>(), 400.0, 1e-6);
  EXPECT_EQ(j["start_ns"], bt::kBaseNs);
  EXPECT_EQ(j["end_ns"], bt::kBaseNs + 3 * bt::kPeriodNs);
  EXPECT_NEAR(j["duration_s"].get<double>(), 0.3, 1e-9);
  EXPECT_EQ(j["lidar_topic"], "/os_cloud_node/points");
  EXPECT_EQ(j["cloud_shape"], "4 x 8");
  ASSERT_EQ(j["topics"].size(), 2u);
  EXPECT_EQ(j["topics"][0]["type"], "sensor_msgs/PointCloud2");
}

TEST(InspectCommand, TextSummaryOfSplitLivoxBagsWithTheMcdProfile) {
  bt::TempDir dir;
  {
    dataset::BagWriter lidar(dir.file("mid70.bag"), dataset::load_dataset_profile("mcd-livox"));
    dataset::BagWriter imu(dir.file("vn100.bag"), dataset::load_dataset_profile("mcd-livox"));
    for (int k = 0; k < 2; ++k) lidar.write(bt::make_livox_scan(k, 10 + k));
    for (const auto& s : bt::make_imu(bt::kPeriodNs)) imu.write(s);
  }
  const CommandResult run = qlio({"inspect", "--bag", dir.file("mid70.bag").string(), "--bag",
                                  dir.file("vn100.bag").string(), "--profile", "mcd-livox"});
  ASSERT_EQ(run.code, 0) << run.err;
  EXPECT_THAT(run.out,
              AllOf(HasSubstr("scans:       2 (points per scan min 10 / mean 10.5 / max 11)\n"),
                    HasSubstr("imu samples: 41 at 400.0 Hz"),
                    HasSubstr("/livox/lidar [livox_ros_driver/CustomMsg] (2 messages"),
                    HasSubstr("header stamp = sweep_start")));
}

TEST(InspectCommand, BadBagsExitWithTwo) {
  bt::TempDir dir;
  const auto text = dir.file("notes.txt");
  std::ofstream(text) << "not a bag\n";
  CommandResult run = qlio({"inspect", "--bag", text.string(), "--profile", "mcd-ouster"});
  EXPECT_EQ(run.code, 2);
  EXPECT_THAT(run.err, AllOf(HasSubstr("qlio: error: "), HasSubstr("notes.txt"),
                             HasSubstr("not a ROS bag")));

  const auto bag = write_ouster_bag(dir);
  auto bytes = bt::read_bytes(bag);
  bytes.resize(bytes.size() / 2);
  bt::write_bytes(dir.file("cut.bag"), bytes);
  run = qlio({"inspect", "--bag", dir.file("cut.bag").string(), "--profile", write_profile(dir)});
  EXPECT_EQ(run.code, 2);
  EXPECT_THAT(run.err, HasSubstr("truncated"));

  run = qlio({"inspect", "--bag", bag, "--profile", "mcd-livox"});
  EXPECT_EQ(run.code, 2);
  EXPECT_THAT(run.err, HasSubstr("no bag has the lidar topic /livox/lidar"));

  run = qlio({"inspect", "--bag", dir.file("missing.bag").string(), "--profile", "mcd-ouster"});
  EXPECT_EQ(run.code, 2);
  EXPECT_THAT(run.err, HasSubstr("file not found"));

  run = qlio({"inspect", "--bag", bag, "--profile", "no-such-profile"});
  EXPECT_EQ(run.code, 2);
  EXPECT_THAT(run.err, AllOf(HasSubstr("no-such-profile"), HasSubstr("mcd-ouster")));
}

TEST(InspectCommand, MissingArgumentsAreUsageErrors) {
  const CommandResult run = qlio({"inspect", "--profile", "mcd-ouster"});
  EXPECT_NE(run.code, 0);
  EXPECT_NE(run.code, 2);
  EXPECT_THAT(run.err, HasSubstr("--bag"));
}

}  // namespace
}  // namespace qlio::cli
