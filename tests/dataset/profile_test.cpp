#include "dataset/profile.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <string>

#include "bag_test_util.hpp"
#include "common/error.hpp"

namespace qlio::dataset {
namespace {

using testing::AllOf;
using testing::HasSubstr;

constexpr const char* kMinimal = R"(
dataset:
  lidar: ouster
  lidar_topic: /os_cloud_node/points
  imu_topic: /vn100/imu
  lidar_stamp: sweep_end
  T_body_lidar:
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_m: [0.1, 0.2, 0.3]
)";

std::string parse_error(const std::string& text) {
  try {
    parse_dataset_profile(text, "test.yaml", "test");
  } catch (const common::InputError& e) {
    return e.what();
  }
  return "";
}

/// kMinimal with `from` replaced by `to`.
std::string variant(const std::string& from, const std::string& to) {
  std::string text = kMinimal;
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  return text.replace(at, from.size(), to);
}

TEST(DatasetProfile, McdOusterByName) {
  const DatasetProfile p = load_dataset_profile("mcd-ouster");
  EXPECT_EQ(p.name, "mcd-ouster");
  EXPECT_EQ(p.lidar, common::LidarKind::kOuster);
  EXPECT_EQ(p.lidar_topic, "/os_cloud_node/points");
  EXPECT_EQ(p.imu_topic, "/vn100/imu");
  EXPECT_EQ(p.lidar_stamp, LidarStamp::kSweepEnd);
  EXPECT_EQ(p.scan_period_ns(), 100'000'000);
  EXPECT_EQ(p.ouster_columns, 1024u);
  EXPECT_EQ(p.ouster_rings, 128u);
  const Eigen::Matrix3d R = p.T_body_lidar.linear();
  EXPECT_NEAR((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
  EXPECT_NEAR(R(0, 0), 0.99993466, 1e-6);
  EXPECT_NEAR(R(1, 1), -0.99994303, 1e-6);
  EXPECT_NEAR(R(2, 0), -0.01085439, 1e-6);
  EXPECT_EQ(p.T_body_lidar.translation(), Eigen::Vector3d(-0.060649, -0.012838, -0.020493));
}

TEST(DatasetProfile, McdLivoxByName) {
  const DatasetProfile p = load_dataset_profile("mcd-livox");
  EXPECT_EQ(p.lidar, common::LidarKind::kLivox);
  EXPECT_EQ(p.lidar_topic, "/livox/lidar");
  EXPECT_EQ(p.lidar_stamp, LidarStamp::kSweepStart);
  EXPECT_NEAR(p.T_body_lidar.linear()(0, 2), -0.01684238, 1e-6);
  EXPECT_EQ(p.T_body_lidar.translation(), Eigen::Vector3d(-0.010515, -0.008990, 0.037356));
}

TEST(DatasetProfile, DefaultsForOptionalKeysAndUnknownSectionsIgnored) {
  const auto p = parse_dataset_profile(std::string(kMinimal) + "estimator:\n  anything: [1, 2]\n",
                                       "x.yaml", "fallback-name");
  EXPECT_EQ(p.name, "fallback-name");
  EXPECT_EQ(p.lidar_frame_id, DatasetProfile{}.lidar_frame_id);
  EXPECT_EQ(p.scan_period_s, 0.1);
  EXPECT_EQ(p.T_body_lidar.translation(), Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_EQ(
      parse_dataset_profile(variant("lidar: ouster", "name: mine\n  lidar: ouster"), "x", "y").name,
      "mine");
}

TEST(DatasetProfile, UnknownKeyInsideDatasetIsAnError) {
  EXPECT_THAT(parse_error(variant("imu_topic:", "imu_topc: /x\n  imu_topic:")),
              AllOf(HasSubstr("test.yaml"), HasSubstr("dataset.imu_topc"), HasSubstr("unknown key"),
                    HasSubstr("imu_topic")));
  EXPECT_THAT(parse_error(variant("translation_m", "offset: 3\n    translation_m")),
              HasSubstr("dataset.T_body_lidar.offset: unknown key"));
}

TEST(DatasetProfile, BadEnumNamesListTheValidOnes) {
  EXPECT_THAT(parse_error(variant("lidar: ouster", "lidar: velodyne")),
              AllOf(HasSubstr("dataset.lidar"), HasSubstr("'velodyne'"),
                    HasSubstr("valid: ouster, livox")));
  EXPECT_THAT(parse_error(variant("lidar_stamp: sweep_end", "lidar_stamp: 1")),
              HasSubstr("valid: sweep_end, sweep_start"));
}

TEST(DatasetProfile, BadValues) {
  EXPECT_THAT(parse_error(variant("lidar_topic: /os_cloud_node/points", "")),
              HasSubstr("dataset.lidar_topic: missing"));
  EXPECT_THAT(parse_error(variant("[0, 1, 0]", "[0, 2, 0]")), HasSubstr("not a rotation"));
  EXPECT_THAT(parse_error(variant("[0, 0, 1]]", "[0, 0, -1]]")), HasSubstr("not a rotation"));
  EXPECT_THAT(parse_error(variant("[0.1, 0.2, 0.3]", "[0.1, 0.2]")),
              HasSubstr("translation_m: expected a list of 3 numbers"));
  EXPECT_THAT(parse_error(variant("0.1, 0.2, 0.3", "0.1, abc, 0.3")), HasSubstr("'abc'"));
  EXPECT_THAT(parse_error(variant("lidar: ouster", "lidar: ouster\n  scan_period_s: 0")),
              HasSubstr("scan_period_s"));
  EXPECT_THAT(parse_error(variant("lidar: ouster", "lidar: ouster\n  ouster_rings: -4")),
              HasSubstr("ouster_rings"));
  EXPECT_THAT(parse_error(variant("lidar: ouster", "lidar: livox\n  ouster_columns: 512")),
              HasSubstr("only applies to lidar: ouster"));
  EXPECT_THAT(parse_error("dataset: [1, 2"), HasSubstr("invalid YAML"));
  EXPECT_THAT(parse_error("estimator: {}\n"), HasSubstr("no top-level 'dataset:' section"));
}

TEST(DatasetProfile, SlightlyRoundedRotationIsOrthonormalized) {
  const auto p = parse_dataset_profile(variant("[0, 1, 0]", "[0, 1.00004, 0]"), "x", "y");
  const Eigen::Matrix3d R = p.T_body_lidar.linear();
  EXPECT_NEAR((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
}

TEST(DatasetProfile, PathsAndConfigDirectory) {
  bag_test::TempDir dir;
  { std::ofstream(dir.file("site.yaml")) << kMinimal; }
  EXPECT_EQ(load_dataset_profile(dir.file("site.yaml").string()).name, "site");
  ASSERT_EQ(::setenv("QLIO_CONFIG_DIR", dir.file("").c_str(), 1), 0);
  EXPECT_EQ(load_dataset_profile("site").name, "site");
  EXPECT_THAT(parse_error(""), HasSubstr("no top-level"));
  try {
    load_dataset_profile("mcd-ouster");
    ADD_FAILURE() << "mcd-ouster should not be in the overridden config directory";
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), AllOf(HasSubstr("mcd-ouster.yaml"), HasSubstr("site")));
  }
  ::unsetenv("QLIO_CONFIG_DIR");
  EXPECT_THAT(
      [] {
        try {
          load_dataset_profile("/nonexistent/p.yaml");
        } catch (const common::InputError& e) {
          return std::string(e.what());
        }
        return std::string();
      }(),
      HasSubstr("/nonexistent/p.yaml: profile file not found"));
}

}  // namespace
}  // namespace qlio::dataset
