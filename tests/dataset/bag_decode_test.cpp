// The wire decoders on raw message bytes: every prefix of a valid message and every length field
// set to a huge value must give an InputError, never a read out of bounds or a huge allocation.

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <ros/serialization.h>

#include <cmath>
#include <cstring>
#include <functional>
#include <vector>

#include "bag_test_util.hpp"
#include "common/error.hpp"
#include "dataset/ros_decode.hpp"
#include "dataset/ros_messages.hpp"

namespace qlio::dataset {
namespace {

using testing::HasSubstr;

template <typename Msg>
std::vector<uint8_t> serialize(const Msg& msg) {
  const uint32_t n = ros::serialization::serializationLength(msg);
  std::vector<uint8_t> bytes(n);
  ros::serialization::OStream out(bytes.data(), n);
  ros::serialization::serialize(out, msg);
  return bytes;
}

ros_msg::PointCloud2 small_cloud() {
  using F = ros_msg::PointField;
  ros_msg::PointCloud2 msg;
  msg.header.stamp = ros::Time(1'700'000'000, 25);
  msg.header.frame_id = "os";
  msg.height = 2;
  msg.width = 2;
  msg.fields = {{"x", 0, F::kFloat32, 1},
                {"y", 4, F::kFloat32, 1},
                {"z", 8, F::kFloat32, 1},
                {"t", 12, F::kUInt32, 1},
                {"ring", 16, F::kUInt8, 1}};
  msg.point_step = 17;
  msg.row_step = 34;
  msg.data.assign(68, 1);
  return msg;
}

ros_msg::CustomMsg small_livox() {
  ros_msg::CustomMsg msg;
  msg.header.stamp = ros::Time(1'700'000'000, 0);
  msg.points = {{1, 1.f, 2.f, 3.f, 4, 5, 6}, {2, 0.f, 0.f, 0.f, 0, 0, 0}};
  msg.point_num = 2;
  return msg;
}

using Decoder = std::function<void(std::span<const uint8_t>)>;

void expect_every_prefix_fails(const std::vector<uint8_t>& bytes, const Decoder& decode) {
  EXPECT_NO_THROW(decode(bytes));
  for (size_t n = 0; n < bytes.size(); ++n) {
    // A copy of exactly n bytes, so that ASan sees any read past them.
    const std::vector<uint8_t> prefix(bytes.begin(), bytes.begin() + static_cast<long>(n));
    EXPECT_THROW(decode(prefix), common::InputError) << "prefix of " << n << " bytes";
  }
  auto longer = bytes;
  longer.push_back(0);
  EXPECT_THROW(decode(longer), common::InputError);
}

/// Sets every 4-byte window to 0xFFFFFFFF in turn: lengths, counts and sizes all get tried.
void expect_huge_words_are_safe(const std::vector<uint8_t>& bytes, const Decoder& decode) {
  for (size_t at = 0; at + 4 <= bytes.size(); ++at) {
    auto bad = bytes;
    std::memset(bad.data() + at, 0xFF, 4);
    try {
      decode(bad);
    } catch (const common::InputError&) {
    }
  }
}

const Decoder kCloud = [](std::span<const uint8_t> b) { decode_point_cloud2(b); };
const Decoder kLivox = [](std::span<const uint8_t> b) { decode_livox_custom_msg(b); };
const Decoder kImu = [](std::span<const uint8_t> b) { decode_imu(b); };

TEST(BagDecode, TruncatedMessagesAreErrors) {
  expect_every_prefix_fails(serialize(small_cloud()), kCloud);
  expect_every_prefix_fails(serialize(small_livox()), kLivox);
  expect_every_prefix_fails(serialize(ros_msg::Imu{}), kImu);
}

TEST(BagDecode, HugeLengthFieldsAreSafe) {
  expect_huge_words_are_safe(serialize(small_cloud()), kCloud);
  expect_huge_words_are_safe(serialize(small_livox()), kLivox);
  expect_huge_words_are_safe(serialize(ros_msg::Imu{}), kImu);
}

TEST(BagDecode, LivoxPointNumMustMatch) {
  auto msg = small_livox();
  msg.point_num = 3;
  EXPECT_THAT(
      [&] {
        try {
          decode_livox_custom_msg(serialize(msg));
        } catch (const common::InputError& e) {
          return std::string(e.what());
        }
        return std::string();
      }(),
      HasSubstr("point_num 3 but the message has 2 points"));
}

TEST(BagDecode, LivoxDerivedFields) {
  const auto decoded = decode_livox_custom_msg(serialize(small_livox()));
  ASSERT_EQ(decoded.scan.points.size(), 2u);
  const auto& p = decoded.scan.points[0];
  EXPECT_EQ(p.offset_ns, 1u);
  EXPECT_EQ(p.intensity, 4.0f);
  EXPECT_EQ(p.reflectivity, 4);
  EXPECT_EQ(p.tag, 5);
  EXPECT_EQ(p.ring, 6);
  EXPECT_EQ(p.range_mm, 3742u);  // |(1, 2, 3)| = 3.7417 m
  EXPECT_EQ(decoded.scan.points[1].range_mm, 0u);
  EXPECT_EQ(range_mm_of({std::nanf(""), 0.f, 0.f}), 0u);
}

TEST(BagDecode, ImuValuesAndStamp) {
  ros_msg::Imu msg;
  msg.header.stamp = ros::Time(1'700'000'000, 999'999'999);
  msg.angular_velocity = {0.1, 0.2, 0.3};
  msg.linear_acceleration = {1.0, 2.0, 9.81};
  const auto decoded = decode_imu(serialize(msg));
  EXPECT_EQ(decoded.imu.stamp.ns, 1'700'000'000'999'999'999);
  EXPECT_EQ(decoded.imu.gyro_radps, Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_EQ(decoded.imu.acc_mps2, Eigen::Vector3d(1.0, 2.0, 9.81));
}

TEST(BagDecode, HeaderNanosecondsMustBeBelowOneSecond) {
  auto bytes = serialize(ros_msg::Imu{});
  const uint32_t bad_nsec = 1'000'000'000;
  std::memcpy(bytes.data() + 8, &bad_nsec, 4);
  EXPECT_THROW(decode_imu(bytes), common::InputError);
}

TEST(BagDecode, EmptyCloudIsFine) {
  auto msg = small_cloud();
  msg.width = 0;
  msg.height = 1u << 31;
  msg.row_step = 0;
  msg.data.clear();
  EXPECT_TRUE(decode_point_cloud2(serialize(msg)).scan.points.empty());
}

TEST(BagDecode, SignedAndOutOfRangeIntegerFields) {
  auto msg = small_cloud();
  msg.fields[4].datatype = ros_msg::PointField::kInt8;
  msg.data.assign(68, 0);
  msg.data[16] = 0xFF;  // ring = -1
  EXPECT_THROW(decode_point_cloud2(serialize(msg)), common::InputError);
  msg.data[16] = 5;
  EXPECT_EQ(decode_point_cloud2(serialize(msg)).scan.points[0].ring, 5);
}

}  // namespace
}  // namespace qlio::dataset
