#include "dataset/bag_writer.hpp"

#include <fmt/format.h>
#include <rosbag/bag.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "common/error.hpp"
#include "dataset/ros_messages.hpp"

namespace qlio::dataset {
namespace {

using common::kNsPerSec;

/// The Ouster point layout written (docs/bag-format.md): driver-like, padded to 48 bytes.
namespace ouster_offset {
constexpr uint32_t kX = 0, kY = 4, kZ = 8, kIntensity = 16, kT = 20, kReflectivity = 24,
                   kAmbient = 26, kRange = 28, kRing = 32;
}  // namespace ouster_offset
constexpr uint32_t kOusterPointStep = 48;

struct OusterField {
  const char* name;
  uint32_t offset;
  uint8_t datatype;
};
constexpr std::array<OusterField, 9> kOusterFields{{
    {"x", ouster_offset::kX, ros_msg::PointField::kFloat32},
    {"y", ouster_offset::kY, ros_msg::PointField::kFloat32},
    {"z", ouster_offset::kZ, ros_msg::PointField::kFloat32},
    {"intensity", ouster_offset::kIntensity, ros_msg::PointField::kFloat32},
    {"t", ouster_offset::kT, ros_msg::PointField::kUInt32},
    {"reflectivity", ouster_offset::kReflectivity, ros_msg::PointField::kUInt16},
    {"ambient", ouster_offset::kAmbient, ros_msg::PointField::kUInt16},
    {"range", ouster_offset::kRange, ros_msg::PointField::kUInt32},
    {"ring", ouster_offset::kRing, ros_msg::PointField::kUInt8},
}};

ros::Time to_ros_time(common::Stamp stamp) {
  const int64_t sec = stamp.ns / kNsPerSec;
  if (stamp.ns < kNsPerSec || sec > std::numeric_limits<uint32_t>::max()) {
    throw std::invalid_argument(
        fmt::format("BagWriter: stamp {} ns is outside what a ROS1 bag holds", stamp.ns));
  }
  return ros::Time(static_cast<uint32_t>(sec), static_cast<uint32_t>(stamp.ns % kNsPerSec));
}

uint8_t saturate_u8(uint32_t value) {
  return static_cast<uint8_t>(std::min<uint32_t>(value, std::numeric_limits<uint8_t>::max()));
}

template <typename T>
void store(uint8_t* dst, T value) {
  std::memcpy(dst, &value, sizeof(T));
}

void store_ouster_point(uint8_t* dst, const common::LidarPoint& p) {
  namespace o = ouster_offset;
  store(dst + o::kX, p.p_lidar.x());
  store(dst + o::kY, p.p_lidar.y());
  store(dst + o::kZ, p.p_lidar.z());
  store(dst + o::kIntensity, p.intensity);
  store(dst + o::kT, p.offset_ns);
  store(dst + o::kReflectivity, p.reflectivity);
  store(dst + o::kAmbient, p.ambient);
  store(dst + o::kRange, p.range_mm);
  store(dst + o::kRing, saturate_u8(p.ring));
}

std::vector<ros_msg::PointField> ouster_fields() {
  std::vector<ros_msg::PointField> fields;
  for (const auto& f : kOusterFields) {
    ros_msg::PointField field;
    field.name = f.name;
    field.offset = f.offset;
    field.datatype = f.datatype;
    field.count = 1;
    fields.push_back(field);
  }
  return fields;
}

ros_msg::PointCloud2 to_point_cloud2(const common::LidarScan& scan) {
  if (scan.height == 0 || scan.points.size() % scan.height != 0) {
    throw std::invalid_argument(
        fmt::format("BagWriter: an Ouster scan of {} points cannot have height {}",
                    scan.points.size(), scan.height));
  }
  ros_msg::PointCloud2 msg;
  msg.height = scan.height;
  msg.width = static_cast<uint32_t>(scan.points.size() / scan.height);
  msg.fields = ouster_fields();
  msg.is_bigendian = 0;
  msg.point_step = kOusterPointStep;
  msg.row_step = msg.width * kOusterPointStep;
  msg.data.assign(scan.points.size() * kOusterPointStep, 0);
  for (size_t i = 0; i < scan.points.size(); ++i) {
    store_ouster_point(msg.data.data() + i * kOusterPointStep, scan.points[i]);
  }
  msg.is_dense = 0;
  return msg;
}

ros_msg::CustomMsg to_custom_msg(const common::LidarScan& scan) {
  ros_msg::CustomMsg msg;
  msg.timebase = static_cast<uint64_t>(scan.start.ns);
  msg.point_num = static_cast<uint32_t>(scan.points.size());
  msg.points.reserve(scan.points.size());
  for (const auto& p : scan.points) {
    ros_msg::CustomPoint out;
    out.offset_time = p.offset_ns;
    out.x = p.p_lidar.x();
    out.y = p.p_lidar.y();
    out.z = p.p_lidar.z();
    out.reflectivity = saturate_u8(p.reflectivity);
    out.tag = p.tag;
    out.line = saturate_u8(p.ring);
    msg.points.push_back(out);
  }
  return msg;
}

ros_msg::Imu to_imu_msg(const common::ImuSample& imu) {
  ros_msg::Imu msg;
  msg.orientation = {0.0, 0.0, 0.0, 1.0};  // unknown: flagged by orientation_covariance[0] = -1
  msg.orientation_covariance[0] = -1.0;
  for (int i = 0; i < 3; ++i) {
    msg.angular_velocity[i] = imu.gyro_radps[i];
    msg.linear_acceleration[i] = imu.acc_mps2[i];
  }
  return msg;
}

rosbag::CompressionType to_rosbag(BagCompression compression) {
  switch (compression) {
    case BagCompression::kLz4:
      return rosbag::compression::LZ4;
    case BagCompression::kBz2:
      return rosbag::compression::BZ2;
    case BagCompression::kNone:
      break;
  }
  return rosbag::compression::Uncompressed;
}

}  // namespace

std::string_view to_string(BagCompression compression) {
  switch (compression) {
    case BagCompression::kLz4:
      return "lz4";
    case BagCompression::kBz2:
      return "bz2";
    case BagCompression::kNone:
      break;
  }
  return "none";
}

BagCompression parse_bag_compression(std::string_view name) {
  for (auto c : {BagCompression::kNone, BagCompression::kLz4, BagCompression::kBz2}) {
    if (name == to_string(c)) return c;
  }
  throw common::InputError(
      fmt::format("bag compression '{}' is unknown (valid: none, lz4, bz2)", name));
}

struct BagWriter::Impl {
  std::string path;
  DatasetProfile profile;
  rosbag::Bag bag;
  bool open = false;
  uint64_t closed_bytes = 0;
  uint32_t lidar_seq = 0;
  uint32_t imu_seq = 0;

  template <typename Msg>
  void write(const std::string& topic, ros::Time time, const Msg& msg) {
    if (!open) throw std::logic_error("BagWriter: write after close()");
    try {
      bag.write(topic, time, msg);
    } catch (const rosbag::BagException& e) {
      throw common::InputError(fmt::format("bag {}: cannot write {}: {}", path, topic, e.what()));
    }
  }

  ros_msg::Header header(uint32_t& seq, common::Stamp stamp, const std::string& frame_id) {
    ros_msg::Header h;
    h.seq = seq++;
    h.stamp = to_ros_time(stamp);
    h.frame_id = frame_id;
    return h;
  }
};

BagWriter::BagWriter(const std::filesystem::path& path, const DatasetProfile& profile,
                     const BagWriterConfig& config)
    : impl_(std::make_unique<Impl>()) {
  impl_->path = path.string();
  impl_->profile = profile;
  try {
    impl_->bag.open(impl_->path, rosbag::bagmode::Write);
    impl_->bag.setCompression(to_rosbag(config.compression));
    impl_->bag.setChunkThreshold(config.chunk_threshold_bytes);
  } catch (const rosbag::BagException& e) {
    throw common::InputError(fmt::format("bag {}: cannot create: {}", impl_->path, e.what()));
  }
  impl_->open = true;
}

BagWriter::~BagWriter() {
  if (!impl_) return;
  try {
    close();
  } catch (...) {  // NOLINT(bugprone-empty-catch): a destructor must not throw
  }
}

BagWriter::BagWriter(BagWriter&&) noexcept = default;
BagWriter& BagWriter::operator=(BagWriter&&) noexcept = default;

void BagWriter::write(const common::ImuSample& imu) {
  ros_msg::Imu msg = to_imu_msg(imu);
  msg.header = impl_->header(impl_->imu_seq, imu.stamp, impl_->profile.imu_frame_id);
  impl_->write(impl_->profile.imu_topic, to_ros_time(imu.stamp), msg);
}

void BagWriter::write(const common::LidarScan& scan) {
  const DatasetProfile& profile = impl_->profile;
  if (scan.kind != profile.lidar) {
    throw std::invalid_argument(fmt::format("BagWriter: a {} scan for a {} profile ({})",
                                            common::to_string(scan.kind),
                                            common::to_string(profile.lidar), profile.name));
  }
  const common::Stamp stamp = profile.lidar_stamp == LidarStamp::kSweepEnd ? scan.end : scan.start;
  const auto header = impl_->header(impl_->lidar_seq, stamp, profile.lidar_frame_id);
  const ros::Time record_time = to_ros_time(scan.end);
  if (scan.kind == common::LidarKind::kOuster) {
    ros_msg::PointCloud2 msg = to_point_cloud2(scan);
    msg.header = header;
    impl_->write(profile.lidar_topic, record_time, msg);
  } else {
    ros_msg::CustomMsg msg = to_custom_msg(scan);
    msg.header = header;
    impl_->write(profile.lidar_topic, record_time, msg);
  }
}

void BagWriter::close() {
  if (!impl_->open) return;
  impl_->open = false;
  try {
    impl_->bag.close();
  } catch (const rosbag::BagException& e) {
    throw common::InputError(fmt::format("bag {}: cannot finish: {}", impl_->path, e.what()));
  }
  std::error_code ec;
  impl_->closed_bytes = std::filesystem::file_size(impl_->path, ec);
}

uint64_t BagWriter::bytes() const {
  return impl_->open ? impl_->bag.getSize() : impl_->closed_bytes;
}

}  // namespace qlio::dataset
