// Bad bags: every one must give a common::InputError naming the problem, and never crash (this
// suite also runs under ASan/UBSan).

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rosbag/bag.h>

#include <algorithm>
#include <cstring>
#include <string>
#include <tuple>
#include <vector>

#include "bag_test_util.hpp"
#include "common/error.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/ros_messages.hpp"

namespace {

/// A message claiming to be a PointCloud2, but of another version (its MD5 differs).
struct OtherCloud {
  uint8_t value = 0;
};

}  // namespace

namespace ros::message_traits {
template <>
struct MD5Sum<OtherCloud> {
  static const char* value() { return "0123456789abcdef0123456789abcdef"; }
  static const char* value(const OtherCloud&) { return value(); }
};
template <>
struct DataType<OtherCloud> {
  static const char* value() { return "sensor_msgs/PointCloud2"; }
  static const char* value(const OtherCloud&) { return value(); }
};
template <>
struct Definition<OtherCloud> {
  static const char* value() { return "uint8 value\n"; }
  static const char* value(const OtherCloud&) { return value(); }
};
}  // namespace ros::message_traits

namespace ros::serialization {
template <>
struct Serializer<OtherCloud> {
  template <typename Stream>
  static void write(Stream& stream, const OtherCloud& m) {
    stream.next(m.value);
  }
  static uint32_t serializedLength(const OtherCloud&) { return 1; }
};
}  // namespace ros::serialization

namespace qlio::dataset {
namespace {

using testing::AllOf;
using testing::HasSubstr;
using namespace qlio::dataset::bag_test;  // NOLINT(google-build-using-namespace): test helpers

/// Opens the bags and reads every event; returns the InputError's message, "" if there was none.
/// Any other exception escapes and fails the test.
std::string read_error(const std::vector<std::filesystem::path>& bags,
                       const DatasetProfile& profile, const BagSourceConfig& config = {}) {
  try {
    BagSource source(bags, profile, config);
    while (source.next()) {
    }
  } catch (const common::InputError& e) {
    return e.what();
  }
  return "";
}

std::filesystem::path write_ouster_bag(const TempDir& dir, BagCompression compression,
                                       const std::string& name = "good.bag") {
  const auto path = dir.file(name);
  BagWriter writer(path, small_ouster_profile(), {compression});
  for (const auto& s : make_imu(3 * kPeriodNs)) writer.write(s);
  for (int k = 0; k < 3; ++k) writer.write(make_ouster_scan(k));
  return path;
}

size_t find(const std::vector<char>& bytes, const std::string& needle, size_t from = 0) {
  const auto it = std::search(bytes.begin() + static_cast<std::ptrdiff_t>(from), bytes.end(),
                              needle.begin(), needle.end());
  if (it == bytes.end()) throw std::runtime_error("pattern not found: " + needle);
  return static_cast<size_t>(it - bytes.begin());
}

template <typename T>
T get(const std::vector<char>& bytes, size_t at) {
  T v;
  std::memcpy(&v, bytes.data() + at, sizeof(T));
  return v;
}

template <typename T>
void set(std::vector<char>& bytes, size_t at, T v) {
  std::memcpy(bytes.data() + at, &v, sizeof(T));
}

uint64_t index_pos(const std::vector<char>& bytes) {
  return get<uint64_t>(bytes, find(bytes, "index_pos=") + 10);
}

constexpr size_t kHeaderEnd = 13 + 4096;  // magic + the bag header record rosbag pads to 4 KiB

TEST(BagErrors, MissingFile) {
  EXPECT_THAT(read_error({"/nonexistent/x.bag"}, small_ouster_profile()),
              AllOf(HasSubstr("/nonexistent/x.bag"), HasSubstr("file not found")));
}

TEST(BagErrors, TextFileAndEmptyFileAreNotBags) {
  TempDir dir;
  write_bytes(dir.file("notes.txt"), {'h', 'e', 'l', 'l', 'o', '\n'});
  EXPECT_THAT(read_error({dir.file("notes.txt")}, small_ouster_profile()),
              AllOf(HasSubstr("notes.txt"), HasSubstr("not a ROS bag")));
  write_bytes(dir.file("empty.bag"), {});
  EXPECT_THAT(read_error({dir.file("empty.bag")}, small_ouster_profile()),
              HasSubstr("not a ROS bag"));
  const std::string text(5000, 'x');
  write_bytes(dir.file("long.txt"), {text.begin(), text.end()});
  EXPECT_THAT(read_error({dir.file("long.txt")}, small_ouster_profile()),
              HasSubstr("no '#ROSBAG V2.0' magic"));
}

TEST(BagErrors, DirectoryAndOldBagVersion) {
  TempDir dir;
  std::filesystem::create_directories(dir.file("d.bag"));
  EXPECT_THAT(read_error({dir.file("d.bag")}, small_ouster_profile()),
              HasSubstr("not a regular file"));
  const std::string old = "#ROSBAG V1.2\n" + std::string(100, '\0');
  write_bytes(dir.file("old.bag"), {old.begin(), old.end()});
  EXPECT_THAT(read_error({dir.file("old.bag")}, small_ouster_profile()),
              HasSubstr("unsupported bag version '1.2'"));
}

class BagTruncated : public testing::TestWithParam<BagCompression> {};

TEST_P(BagTruncated, AtEveryInterestingPoint) {
  TempDir dir;
  const auto good = read_bytes(write_ouster_bag(dir, GetParam()));
  const uint64_t index = index_pos(good);
  const std::vector<size_t> cuts = {
      13,        100,   kHeaderEnd, kHeaderEnd + 30, (kHeaderEnd + index) / 2,
      index - 1, index, index + 20, good.size() - 1};
  for (const size_t cut : cuts) {
    SCOPED_TRACE("cut at " + std::to_string(cut) + " of " + std::to_string(good.size()));
    write_bytes(dir.file("cut.bag"), {good.begin(), good.begin() + static_cast<long>(cut)});
    EXPECT_THAT(read_error({dir.file("cut.bag")}, small_ouster_profile()),
                AllOf(HasSubstr("cut.bag"), HasSubstr("truncated")));
  }
}

INSTANTIATE_TEST_SUITE_P(Compression, BagTruncated,
                         testing::Values(BagCompression::kNone, BagCompression::kLz4,
                                         BagCompression::kBz2),
                         [](const auto& info) { return std::string(to_string(info.param)); });

class BagCorrupted : public testing::TestWithParam<std::tuple<BagCompression, bool>> {};

TEST_P(BagCorrupted, FlippingAnyByteNeverCrashes) {
  TempDir dir;
  const auto [compression, verify] = GetParam();
  const auto good = read_bytes(write_ouster_bag(dir, compression));
  const size_t step = good.size() / 211 + 1;
  int errors = 0;
  for (size_t at = 0; at < good.size(); at += step) {
    SCOPED_TRACE("flipped byte " + std::to_string(at));
    auto bad = good;
    bad[at] = static_cast<char>(~bad[at]);
    write_bytes(dir.file("flip.bag"), bad);
    const std::string error = read_error({dir.file("flip.bag")}, small_ouster_profile(), {verify});
    if (!error.empty()) {
      ++errors;
      EXPECT_THAT(error, HasSubstr("flip.bag"));
    }
  }
  EXPECT_GT(errors, 0);
}

INSTANTIATE_TEST_SUITE_P(Compression, BagCorrupted,
                         testing::Combine(testing::Values(BagCompression::kNone,
                                                          BagCompression::kLz4,
                                                          BagCompression::kBz2),
                                          testing::Bool()),
                         [](const auto& info) {
                           return std::string(to_string(std::get<0>(info.param))) +
                                  (std::get<1>(info.param) ? "_verified" : "");
                         });

class BagCompressedCorruption : public testing::TestWithParam<BagCompression> {};

TEST_P(BagCompressedCorruption, BytesFlippedInTheMiddleAreReported) {
  TempDir dir;
  const auto good = read_bytes(write_ouster_bag(dir, GetParam()));
  auto bad = good;
  const size_t middle = (kHeaderEnd + index_pos(good)) / 2;
  for (size_t i = middle; i < middle + 16; ++i) bad[i] = static_cast<char>(bad[i] ^ 0x5A);
  write_bytes(dir.file("flip.bag"), bad);
  EXPECT_THAT(read_error({dir.file("flip.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("flip.bag"), HasSubstr("cannot read it")));
}

INSTANTIATE_TEST_SUITE_P(Compression, BagCompressedCorruption,
                         testing::Values(BagCompression::kLz4, BagCompression::kBz2),
                         [](const auto& info) { return std::string(to_string(info.param)); });

TEST(BagErrors, CorruptRecordLengthInsideAChunk) {
  TempDir dir;
  auto bytes = read_bytes(write_ouster_bag(dir, BagCompression::kNone));
  // A message record's header holds conn, op, time (sorted): [header_len][8]["conn=" id]...
  const size_t op_at = find(bytes, std::string("op=\x02", 4), kHeaderEnd);
  const size_t record = op_at - 4 - 9 - 4 - 4;  // op's length, conn field, its length, header_len
  ASSERT_EQ(get<uint32_t>(bytes, record + 4), 9u);  // the conn field's length
  const uint32_t header_len = get<uint32_t>(bytes, record);
  set<uint32_t>(bytes, record + 4 + header_len, 0xFFFFFF00u);  // its data length
  write_bytes(dir.file("bad.bag"), bytes);
  EXPECT_THAT(
      read_error({dir.file("bad.bag")}, small_ouster_profile()),
      AllOf(HasSubstr("bad.bag"), HasSubstr("corrupt"), HasSubstr("past the end of the chunk")));
}

/// Sets the offset of the first entry of the first index record.
std::vector<char> with_index_offset(std::vector<char> bytes, uint32_t offset) {
  // An index data record's header: conn, count, op, ver; then data_len, then (time, offset)s.
  const size_t op_at = find(bytes, std::string("op=\x04", 4), kHeaderEnd);
  const size_t ver_at = find(bytes, "ver=", op_at);
  const size_t data = ver_at + 4 + 4 + 4;  // "ver=" + its value, then the data length
  set<uint32_t>(bytes, data + 8, offset);
  return bytes;
}

TEST(BagErrors, CorruptIndexOffsets) {
  for (const auto compression :
       {BagCompression::kNone, BagCompression::kLz4, BagCompression::kBz2}) {
    SCOPED_TRACE(std::string(to_string(compression)));
    TempDir dir;
    const auto good = read_bytes(write_ouster_bag(dir, compression));
    const auto error = AllOf(HasSubstr("corrupt index record"), HasSubstr("not at a message"));
    write_bytes(dir.file("far.bag"), with_index_offset(good, 0xFFFFFFF0u));
    EXPECT_THAT(read_error({dir.file("far.bag")}, small_ouster_profile()), error);
    write_bytes(dir.file("near.bag"), with_index_offset(good, 3));  // not at a record start
    EXPECT_THAT(read_error({dir.file("near.bag")}, small_ouster_profile(), {true}), error);
    if (compression == BagCompression::kNone) {
      EXPECT_THAT(read_error({dir.file("near.bag")}, small_ouster_profile()), error);
    }
  }
}

TEST(BagErrors, UnindexedBag) {
  TempDir dir;
  auto bytes = read_bytes(write_ouster_bag(dir, BagCompression::kNone));
  set<uint64_t>(bytes, find(bytes, "index_pos=") + 10, 0);
  write_bytes(dir.file("open.bag"), bytes);
  EXPECT_THAT(read_error({dir.file("open.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("not indexed"), HasSubstr("rosbag reindex")));
}

TEST(BagErrors, CorruptMessagePayload) {
  TempDir dir;
  auto bytes = read_bytes(write_ouster_bag(dir, BagCompression::kNone));
  // PointCloud2: header (seq, stamp, frame_id "os_sensor"), then height, width.
  const size_t height_at = find(bytes, "os_sensor", kHeaderEnd) + 9;
  ASSERT_EQ(get<uint32_t>(bytes, height_at), 4u);
  set<uint32_t>(bytes, height_at, 5u);
  write_bytes(dir.file("bad.bag"), bytes);
  EXPECT_THAT(
      read_error({dir.file("bad.bag")}, small_ouster_profile()),
      AllOf(HasSubstr("bad.bag"), HasSubstr("/os_cloud_node/points"), HasSubstr("message 1"),
            HasSubstr("data has 1536 bytes but height * row_step = 5 * 384")));
}

TEST(BagErrors, MissingTopicListsWhatTheBagsHave) {
  TempDir dir;
  {
    BagWriter writer(dir.file("imu.bag"), small_ouster_profile());
    for (const auto& s : make_imu(kPeriodNs)) writer.write(s);
  }
  EXPECT_THAT(read_error({dir.file("imu.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("lidar topic /os_cloud_node/points"), HasSubstr("imu.bag"),
                    HasSubstr("/vn100/imu [sensor_msgs/Imu]")));
  EXPECT_THAT(read_error({dir.file("imu.bag")}, livox_profile()), HasSubstr("/livox/lidar"));
  {
    BagWriter writer(dir.file("lidar.bag"), small_ouster_profile());
    writer.write(make_ouster_scan(0));
  }
  EXPECT_THAT(read_error({dir.file("lidar.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("IMU topic /vn100/imu"),
                    HasSubstr("/os_cloud_node/points [sensor_msgs/PointCloud2]")));
}

TEST(BagErrors, WrongTypeOnTheTopic) {
  TempDir dir;
  {
    rosbag::Bag bag(dir.file("wrong.bag").string(), rosbag::bagmode::Write);
    ros_msg::Imu imu;
    imu.header.stamp = ros::Time(1'700'000'000, 0);
    bag.write("/os_cloud_node/points", imu.header.stamp, imu);
    bag.write("/vn100/imu", imu.header.stamp, imu);
  }
  EXPECT_THAT(read_error({dir.file("wrong.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("wrong.bag"), HasSubstr("topic /os_cloud_node/points"),
                    HasSubstr("has type sensor_msgs/Imu, expected sensor_msgs/PointCloud2")));
}

TEST(BagErrors, OtherVersionOfTheMessage) {
  TempDir dir;
  {
    rosbag::Bag bag(dir.file("v2.bag").string(), rosbag::bagmode::Write);
    bag.write("/os_cloud_node/points", ros::Time(1'700'000'000, 0), OtherCloud{});
  }
  EXPECT_THAT(read_error({dir.file("v2.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("md5 0123456789abcdef0123456789abcdef"),
                    HasSubstr(ros_msg::kPointCloud2Type.md5)));
}

TEST(BagErrors, TimeGoingBackwardsOnATopic) {
  TempDir dir;
  {
    rosbag::Bag bag(dir.file("back.bag").string(), rosbag::bagmode::Write);
    for (int i = 0; i < 3; ++i) {
      ros_msg::Imu imu;
      imu.header.stamp = ros::Time(1'700'000'010 - i, 0);             // stamps decrease ...
      bag.write("/vn100/imu", ros::Time(1'700'000'000 + i, 0), imu);  // ... record times increase
    }
  }
  BagWriter extra(dir.file("lidar.bag"), small_ouster_profile());
  extra.write(make_ouster_scan(0));
  extra.close();
  EXPECT_THAT(read_error({dir.file("back.bag"), dir.file("lidar.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("back.bag"), HasSubstr("/vn100/imu"), HasSubstr("message 2"),
                    HasSubstr("time goes backwards")));
}

TEST(BagErrors, TheSameRecordingTwiceIsRefused) {
  TempDir dir;
  const auto bag = write_ouster_bag(dir, BagCompression::kNone);
  EXPECT_THAT(read_error({bag, bag}, small_ouster_profile()),
              AllOf(HasSubstr("good.bag"), HasSubstr("given twice")));
  const auto copy = dir.file("copy.bag");
  std::filesystem::copy_file(bag, copy);
  EXPECT_THAT(read_error({bag, copy}, small_ouster_profile()),
              AllOf(HasSubstr("good.bag"), HasSubstr("copy.bag"),
                    HasSubstr("/os_cloud_node/points"), HasSubstr("over the same time")));
  // A topic of one message spans one instant: a copy of it is the same span.
  {
    BagWriter writer(dir.file("one.bag"), small_ouster_profile());
    for (const auto& s : make_imu(kPeriodNs)) writer.write(s);
    writer.write(make_ouster_scan(0));
  }
  std::filesystem::copy_file(dir.file("one.bag"), dir.file("one_copy.bag"));
  EXPECT_THAT(read_error({dir.file("one.bag"), dir.file("one_copy.bag")}, small_ouster_profile()),
              AllOf(HasSubstr("one_copy.bag"), HasSubstr("over the same time")));
}

TEST(BagErrors, NoBagsGiven) {
  EXPECT_THROW(BagSource({}, small_ouster_profile()), common::InputError);
}

}  // namespace
}  // namespace qlio::dataset
