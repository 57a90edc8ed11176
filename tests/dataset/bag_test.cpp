// Round trips through ROS1 bags: BagWriter -> BagSource, and hand-written PointCloud2 layouts.

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rosbag/bag.h>

#include <algorithm>
#include <cstring>
#include <string>
#include <variant>
#include <vector>

#include "bag_test_util.hpp"
#include "common/error.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/ros_messages.hpp"

namespace qlio::dataset {
namespace {

using common::ImuSample;
using common::LidarScan;
using common::SensorEvent;
using testing::HasSubstr;
using namespace qlio::dataset::bag_test;  // NOLINT(google-build-using-namespace): test helpers

std::vector<SensorEvent> read_all(BagSource& source) {
  std::vector<SensorEvent> events;
  while (auto e = source.next()) events.push_back(std::move(*e));
  return events;
}

/// The order a source must produce: by available_at, IMU first at equal times.
std::vector<SensorEvent> merged(const std::vector<ImuSample>& imu,
                                const std::vector<LidarScan>& scans) {
  std::vector<SensorEvent> events(imu.begin(), imu.end());
  events.insert(events.end(), scans.begin(), scans.end());
  std::stable_sort(events.begin(), events.end(), [](const auto& a, const auto& b) {
    const auto ka = std::make_pair(common::available_at(a), a.index());
    const auto kb = std::make_pair(common::available_at(b), b.index());
    return ka < kb;
  });
  return events;
}

void expect_same_scan(const LidarScan& got, const LidarScan& want) {
  EXPECT_EQ(got.kind, want.kind);
  EXPECT_EQ(got.start, want.start);
  EXPECT_EQ(got.end, want.end);
  EXPECT_EQ(got.height, want.height);
  ASSERT_EQ(got.points.size(), want.points.size());
  for (size_t i = 0; i < got.points.size(); ++i) {
    ASSERT_EQ(got.points[i], want.points[i]) << "point " << i;
  }
}

void expect_same(const std::vector<SensorEvent>& got, const std::vector<SensorEvent>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < got.size(); ++i) {
    SCOPED_TRACE("event " + std::to_string(i));
    ASSERT_EQ(got[i].index(), want[i].index());
    if (const auto* imu = std::get_if<ImuSample>(&got[i])) {
      const auto& w = std::get<ImuSample>(want[i]);
      EXPECT_EQ(imu->stamp, w.stamp);
      EXPECT_EQ(imu->acc_mps2, w.acc_mps2);
      EXPECT_EQ(imu->gyro_radps, w.gyro_radps);
    } else {
      expect_same_scan(std::get<LidarScan>(got[i]), std::get<LidarScan>(want[i]));
    }
  }
}

class BagRoundTrip : public ::testing::TestWithParam<BagCompression> {};

TEST_P(BagRoundTrip, OusterAndImuInOneBag) {
  TempDir dir;
  const auto profile = small_ouster_profile();
  const auto imu = make_imu(3 * kPeriodNs + 5 * kImuStepNs);
  std::vector<LidarScan> scans;
  for (int k = 0; k < 3; ++k) scans.push_back(make_ouster_scan(k));
  {
    BagWriter writer(dir.file("ouster.bag"), profile, {GetParam()});
    for (const auto& s : imu) writer.write(s);
    for (const auto& s : scans) writer.write(s);
    writer.close();
    EXPECT_GT(writer.bytes(), 4096u);
  }
  BagSource source({dir.file("ouster.bag")}, profile);
  expect_same(read_all(source), merged(imu, scans));
  EXPECT_FALSE(source.next().has_value());
}

TEST_P(BagRoundTrip, LivoxAndImuInSeparateBags) {
  TempDir dir;
  const auto profile = livox_profile();
  const auto imu = make_imu(4 * kPeriodNs);
  std::vector<LidarScan> scans;
  for (int k = 0; k < 3; ++k) scans.push_back(make_livox_scan(k));
  {
    BagWriter lidar(dir.file("mid70.bag"), profile, {GetParam()});
    BagWriter inertial(dir.file("vn100.bag"), profile, {GetParam()});
    for (const auto& s : scans) lidar.write(s);
    for (const auto& s : imu) inertial.write(s);
  }  // the destructors close the bags
  BagSource source({dir.file("mid70.bag"), dir.file("vn100.bag")}, profile);
  expect_same(read_all(source), merged(imu, scans));
  ASSERT_EQ(source.topics().size(), 2u);
  EXPECT_EQ(source.topics()[0].topic, "/livox/lidar");
  EXPECT_EQ(source.topics()[0].datatype, "livox_ros_driver/CustomMsg");
  EXPECT_EQ(source.topics()[0].messages, 3u);
  EXPECT_EQ(source.topics()[1].messages, imu.size());
}

INSTANTIATE_TEST_SUITE_P(Compression, BagRoundTrip,
                         ::testing::Values(BagCompression::kNone, BagCompression::kLz4,
                                           BagCompression::kBz2),
                         [](const auto& info) { return std::string(to_string(info.param)); });

TEST(BagRoundTripSplit, LidarSplitOverTwoBagsMergesInTimeOrder) {
  TempDir dir;
  const auto profile = small_ouster_profile();
  const auto imu = make_imu(4 * kPeriodNs);
  std::vector<LidarScan> scans;
  for (int k = 0; k < 4; ++k) scans.push_back(make_ouster_scan(k));
  {
    BagWriter first(dir.file("os_0.bag"), profile);
    BagWriter second(dir.file("os_1.bag"), profile);
    BagWriter inertial(dir.file("imu.bag"), profile);
    for (int k = 0; k < 4; ++k) (k < 2 ? first : second).write(scans[k]);
    for (const auto& s : imu) inertial.write(s);
  }
  BagSource source({dir.file("os_1.bag"), dir.file("imu.bag"), dir.file("os_0.bag")}, profile);
  expect_same(read_all(source), merged(imu, scans));
  EXPECT_THAT(source.describe(), HasSubstr("os_1.bag"));
}

TEST(BagWriterTest, SaturatesLivoxEightBitFields) {
  TempDir dir;
  const auto profile = livox_profile();
  auto scan = make_livox_scan(0, 2);
  scan.points[0].reflectivity = 1000;
  scan.points[0].ring = 300;
  {
    BagWriter writer(dir.file("l.bag"), profile);
    writer.write(scan);
    writer.write(make_imu(0).front());
  }
  BagSource source({dir.file("l.bag")}, profile);
  std::optional<SensorEvent> e;
  while ((e = source.next()) && !std::holds_alternative<LidarScan>(*e)) {
  }
  ASSERT_TRUE(e.has_value());
  const auto& p = std::get<LidarScan>(*e).points[0];
  EXPECT_EQ(p.reflectivity, 255);
  EXPECT_EQ(p.ring, 255);
}

TEST(BagWriterTest, RejectsScansItCannotRepresent) {
  TempDir dir;
  BagWriter writer(dir.file("x.bag"), small_ouster_profile());
  EXPECT_THROW(writer.write(make_livox_scan(0)), std::invalid_argument);
  auto ragged = make_ouster_scan(0);
  ragged.points.pop_back();
  EXPECT_THROW(writer.write(ragged), std::invalid_argument);
  auto early = make_imu(0).front();
  early.stamp = common::Stamp::from_ns(-5);
  EXPECT_THROW(writer.write(early), std::invalid_argument);
  writer.close();
  EXPECT_THROW(writer.write(make_imu(0).front()), std::logic_error);
}

TEST(BagWriterTest, CompressionNames) {
  EXPECT_EQ(parse_bag_compression("bz2"), BagCompression::kBz2);
  EXPECT_EQ(parse_bag_compression("lz4"), BagCompression::kLz4);
  EXPECT_EQ(parse_bag_compression("none"), BagCompression::kNone);
  try {
    parse_bag_compression("zip");
    FAIL();
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("none, lz4, bz2"));
  }
}

TEST(BagWriterTest, UnwritablePathIsAnInputError) {
  EXPECT_THROW(BagWriter("/nonexistent-dir/x.bag", small_ouster_profile()), common::InputError);
}

// ---- Hand-written PointCloud2 layouts ---------------------------------------------------------

struct FieldSpec {
  std::string name;
  uint32_t offset;
  uint8_t datatype;
};

template <typename T>
void put(std::vector<uint8_t>& data, size_t at, T value) {
  std::memcpy(data.data() + at, &value, sizeof(T));
}

/// A cloud whose fields come in a shuffled order, with a wider point_step, padded rows, an extra
/// field the reader does not know, and other integer widths than the writer uses.
ros_msg::PointCloud2 shuffled_cloud(const LidarScan& scan, uint32_t width) {
  using F = ros_msg::PointField;
  const std::vector<FieldSpec> specs = {
      {"ring", 0, F::kUInt16},         {"t", 2, F::kUInt32},   {"near_ir", 6, F::kUInt16},
      {"reflectivity", 8, F::kUInt32}, {"z", 12, F::kFloat32}, {"range", 16, F::kUInt32},
      {"y", 20, F::kFloat64},          {"x", 28, F::kFloat32}, {"intensity", 32, F::kFloat64},
      {"ambient", 40, F::kUInt16}};
  ros_msg::PointCloud2 msg;
  msg.header.stamp = ros::Time().fromNSec(static_cast<uint64_t>(scan.end.ns));
  msg.header.frame_id = "os_sensor";
  msg.height = scan.height;
  msg.width = width;
  for (const auto& s : specs) msg.fields.push_back({s.name, s.offset, s.datatype, 1});
  msg.point_step = 44;
  msg.row_step = width * msg.point_step + 12;  // padded rows
  msg.data.assign(static_cast<size_t>(msg.row_step) * msg.height, 0xAB);
  for (size_t i = 0; i < scan.points.size(); ++i) {
    const auto& p = scan.points[i];
    const size_t at = (i / width) * msg.row_step + (i % width) * msg.point_step;
    put<uint16_t>(msg.data, at + 0, p.ring);
    put<uint32_t>(msg.data, at + 2, p.offset_ns);
    put<uint16_t>(msg.data, at + 6, 777);
    put<uint32_t>(msg.data, at + 8, p.reflectivity);
    put<float>(msg.data, at + 12, p.p_lidar.z());
    put<uint32_t>(msg.data, at + 16, p.range_mm);
    put<double>(msg.data, at + 20, p.p_lidar.y());
    put<float>(msg.data, at + 28, p.p_lidar.x());
    put<double>(msg.data, at + 32, p.intensity);
    put<uint16_t>(msg.data, at + 40, p.ambient);
  }
  return msg;
}

void write_cloud_bag(const std::filesystem::path& path, const ros_msg::PointCloud2& cloud,
                     const DatasetProfile& profile) {
  rosbag::Bag bag(path.string(), rosbag::bagmode::Write);
  bag.write(profile.lidar_topic, cloud.header.stamp, cloud);
  ros_msg::Imu imu;
  imu.header.stamp = cloud.header.stamp;
  bag.write(profile.imu_topic, imu.header.stamp, imu);
  bag.close();
}

LidarScan read_first_scan(const std::filesystem::path& path, const DatasetProfile& profile) {
  BagSource source({path}, profile);
  while (auto e = source.next()) {
    if (auto* scan = std::get_if<LidarScan>(&*e)) return std::move(*scan);
  }
  throw std::runtime_error("no scan");
}

TEST(BagPointCloud2, ShuffledFieldOrderWiderStepAndPaddedRowsDecode) {
  TempDir dir;
  const auto profile = small_ouster_profile();
  const auto scan = make_ouster_scan(1);
  write_cloud_bag(dir.file("shuffled.bag"), shuffled_cloud(scan, 8), profile);
  expect_same_scan(read_first_scan(dir.file("shuffled.bag"), profile), scan);
}

TEST(BagPointCloud2, OptionalFieldsDefaultToZero) {
  TempDir dir;
  const auto profile = small_ouster_profile(1, 3);
  ros_msg::PointCloud2 msg;
  msg.header.stamp = ros::Time(1'700'000'000, 500);
  msg.height = 1;
  msg.width = 3;
  using F = ros_msg::PointField;
  msg.fields = {{"t", 0, F::kUInt32, 1},
                {"x", 4, F::kFloat32, 1},
                {"y", 8, F::kFloat32, 1},
                {"z", 12, F::kFloat32, 1}};
  msg.point_step = 16;
  msg.row_step = 48;
  msg.data.assign(48, 0);
  for (uint32_t i = 0; i < 3; ++i) {
    put<uint32_t>(msg.data, i * 16, 1000 * i);
    put<float>(msg.data, i * 16 + 4, 1.0f + static_cast<float>(i));
  }
  write_cloud_bag(dir.file("xyzt.bag"), msg, profile);
  const auto scan = read_first_scan(dir.file("xyzt.bag"), profile);
  ASSERT_EQ(scan.points.size(), 3u);
  EXPECT_EQ(scan.end.ns, 1'700'000'000'000'000'500);
  EXPECT_EQ(scan.start.ns, scan.end.ns - kPeriodNs);
  EXPECT_EQ(scan.points[2].p_lidar.x(), 3.0f);
  EXPECT_EQ(scan.points[2].offset_ns, 2000u);
  EXPECT_EQ(scan.points[2].intensity, 0.0f);
  EXPECT_EQ(scan.points[2].ring, 0);
  EXPECT_EQ(scan.points[2].range_mm, 0u);
}

/// Writes a cloud, reads it back, and returns the InputError's message ("" if none).
std::string cloud_error(const ros_msg::PointCloud2& cloud, const DatasetProfile& profile) {
  TempDir dir;
  write_cloud_bag(dir.file("bad.bag"), cloud, profile);
  try {
    read_first_scan(dir.file("bad.bag"), profile);
  } catch (const common::InputError& e) {
    return e.what();
  }
  return "";
}

TEST(BagPointCloud2, MissingRequiredFieldIsNamed) {
  const auto profile = small_ouster_profile();
  for (const std::string missing : {"x", "y", "z", "t"}) {
    auto cloud = shuffled_cloud(make_ouster_scan(0), 8);
    std::erase_if(cloud.fields, [&](const auto& f) { return f.name == missing; });
    EXPECT_THAT(cloud_error(cloud, profile),
                HasSubstr("required field '" + missing + "' is missing"));
  }
}

TEST(BagPointCloud2, DataLengthMustMatchTheShape) {
  const auto profile = small_ouster_profile();
  auto short_data = shuffled_cloud(make_ouster_scan(0), 8);
  short_data.data.pop_back();
  EXPECT_THAT(cloud_error(short_data, profile), HasSubstr("data has"));
  auto wide = shuffled_cloud(make_ouster_scan(0), 8);
  wide.width = 9;  // row_step now too small for width * point_step
  EXPECT_THAT(cloud_error(wide, profile), HasSubstr("row_step"));
  auto tall = shuffled_cloud(make_ouster_scan(0), 8);
  tall.height = 1u << 30;
  EXPECT_THAT(cloud_error(tall, profile), HasSubstr("data has"));
}

TEST(BagPointCloud2, BadFieldLayoutsAreErrors) {
  const auto profile = small_ouster_profile();
  auto outside = shuffled_cloud(make_ouster_scan(0), 8);
  outside.fields[0].offset = 43;  // ring (2 bytes) past point_step 44
  EXPECT_THAT(cloud_error(outside, profile), HasSubstr("does not fit in point_step"));
  auto float_time = shuffled_cloud(make_ouster_scan(0), 8);
  float_time.fields[1].datatype = ros_msg::PointField::kFloat32;
  EXPECT_THAT(cloud_error(float_time, profile), HasSubstr("'t' has floating-point datatype"));
  auto unknown_type = shuffled_cloud(make_ouster_scan(0), 8);
  unknown_type.fields[2].datatype = 9;
  EXPECT_THAT(cloud_error(unknown_type, profile), HasSubstr("unknown datatype 9"));
  auto twice = shuffled_cloud(make_ouster_scan(0), 8);
  twice.fields.push_back(twice.fields[4]);
  EXPECT_THAT(cloud_error(twice, profile), HasSubstr("'z' appears twice"));
  auto big_endian = shuffled_cloud(make_ouster_scan(0), 8);
  big_endian.is_bigendian = 1;
  EXPECT_THAT(cloud_error(big_endian, profile), HasSubstr("big-endian"));
}

TEST(BagPointCloud2, OtherColumnCountsThanTheProfileRead) {
  // An OS1 runs at 512, 1024 or 2048 columns; ouster_columns in the profile does not restrict it.
  TempDir dir;
  const auto scan = make_ouster_scan(0, 4, 8);
  {
    BagWriter writer(dir.file("os.bag"), small_ouster_profile());
    writer.write(scan);
    writer.write(make_imu(0).front());
  }
  expect_same_scan(read_first_scan(dir.file("os.bag"), small_ouster_profile(128, 1024)), scan);
}

}  // namespace
}  // namespace qlio::dataset
