#include "dataset/ros_decode.hpp"

#include <fmt/format.h>

#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <string_view>
#include <type_traits>

#include "common/error.hpp"

namespace qlio::dataset {
namespace {

using common::InputError;

using common::kNsPerSec;
constexpr size_t kImuOrientationDoubles = 4 + 9;  // quaternion + covariance
constexpr size_t kImuCovarianceDoubles = 9;
constexpr double kMmPerM = 1000.0;

/// Bounds-checked little-endian reader over one serialized message.
class WireReader {
 public:
  WireReader(std::span<const uint8_t> bytes, std::string_view what) : bytes_(bytes), what_(what) {}

  template <typename T>
  T read(std::string_view field) {
    static_assert(std::is_trivially_copyable_v<T>);
    T value;
    std::memcpy(&value, take(sizeof(T), field).data(), sizeof(T));
    return value;
  }

  std::span<const uint8_t> take(size_t n, std::string_view field) {
    if (n > remaining()) {
      fail(fmt::format("message ends inside {} (needs {} bytes at offset {}, {} left)", field, n,
                       pos_, remaining()));
    }
    const auto out = bytes_.subspan(pos_, n);
    pos_ += n;
    return out;
  }

  /// Reads an array length prefix and checks that `count * element_bytes` bytes can follow.
  uint32_t read_count(std::string_view field, size_t min_element_bytes) {
    const auto count = read<uint32_t>(field);
    if (static_cast<uint64_t>(count) * min_element_bytes > remaining()) {
      fail(fmt::format("{} claims {} elements but only {} bytes are left", field, count,
                       remaining()));
    }
    return count;
  }

  std::string read_string(std::string_view field) {
    const auto bytes = take(read_count(field, 1), field);
    return std::string(bytes.begin(), bytes.end());
  }

  void skip_doubles(size_t n, std::string_view field) { take(n * sizeof(double), field); }

  void expect_end() const {
    if (remaining() != 0) fail(fmt::format("{} unexpected bytes after the message", remaining()));
  }

  size_t remaining() const { return bytes_.size() - pos_; }

  [[noreturn]] void fail(const std::string& problem) const {
    throw InputError(fmt::format("{}: {}", what_, problem));
  }

 private:
  std::span<const uint8_t> bytes_;
  std::string_view what_;
  size_t pos_ = 0;
};

RosHeader read_header(WireReader& in) {
  RosHeader header;
  header.seq = in.read<uint32_t>("header.seq");
  const auto sec = in.read<uint32_t>("header.stamp.sec");
  const auto nsec = in.read<uint32_t>("header.stamp.nsec");
  if (nsec >= kNsPerSec) in.fail(fmt::format("header.stamp.nsec {} is not below 1e9", nsec));
  header.stamp = common::Stamp::from_ns(static_cast<int64_t>(sec) * kNsPerSec + nsec);
  header.frame_id = in.read_string("header.frame_id");
  return header;
}

// ---- PointCloud2 -------------------------------------------------------------------------------

enum FieldId { kX, kY, kZ, kIntensity, kT, kReflectivity, kAmbient, kRange, kRing, kFieldCount };

struct FieldSpec {
  std::string_view name;
  bool required;
  bool integer;       ///< the target is an integer: integer datatypes only
  int64_t max_value;  ///< largest value the LidarPoint member holds (integers)
};

constexpr std::array<FieldSpec, kFieldCount> kFields{{
    {"x", true, false, 0},
    {"y", true, false, 0},
    {"z", true, false, 0},
    {"intensity", false, false, 0},
    {"t", true, true, std::numeric_limits<uint32_t>::max()},
    {"reflectivity", false, true, std::numeric_limits<uint16_t>::max()},
    {"ambient", false, true, std::numeric_limits<uint16_t>::max()},
    {"range", false, true, std::numeric_limits<uint32_t>::max()},
    {"ring", false, true, std::numeric_limits<uint16_t>::max()},
}};

struct FieldLayout {
  bool present = false;
  uint32_t offset = 0;
  PointFieldType type = PointFieldType::kFloat32;
};

using Layout = std::array<FieldLayout, kFieldCount>;

size_t type_bytes(PointFieldType type) {
  switch (type) {
    case PointFieldType::kInt8:
    case PointFieldType::kUInt8:
      return 1;
    case PointFieldType::kInt16:
    case PointFieldType::kUInt16:
      return 2;
    case PointFieldType::kInt32:
    case PointFieldType::kUInt32:
    case PointFieldType::kFloat32:
      return 4;
    case PointFieldType::kFloat64:
      return 8;
  }
  return 0;
}

bool is_float_type(PointFieldType type) {
  return type == PointFieldType::kFloat32 || type == PointFieldType::kFloat64;
}

template <typename T>
T load(const uint8_t* p) {
  T value;
  std::memcpy(&value, p, sizeof(T));
  return value;
}

/// Reads an integer datatype as int64 (the layout check guarantees the type is an integer).
int64_t load_integer(const uint8_t* p, PointFieldType type) {
  switch (type) {
    case PointFieldType::kInt8:
      return load<int8_t>(p);
    case PointFieldType::kUInt8:
      return load<uint8_t>(p);
    case PointFieldType::kInt16:
      return load<int16_t>(p);
    case PointFieldType::kUInt16:
      return load<uint16_t>(p);
    case PointFieldType::kInt32:
      return load<int32_t>(p);
    case PointFieldType::kUInt32:
      return load<uint32_t>(p);
    default:
      return 0;
  }
}

float load_real(const uint8_t* p, PointFieldType type) {
  if (type == PointFieldType::kFloat32) return load<float>(p);
  if (type == PointFieldType::kFloat64) return static_cast<float>(load<double>(p));
  return static_cast<float>(load_integer(p, type));
}

struct CloudShape {
  uint32_t height = 0;
  uint32_t width = 0;
  uint32_t point_step = 0;
  uint32_t row_step = 0;
};

void check_field(const WireReader& in, const FieldSpec& spec, const FieldLayout& f, uint32_t count,
                 uint32_t point_step) {
  if (count != 1) in.fail(fmt::format("field '{}' has count {} (expected 1)", spec.name, count));
  if (spec.integer && is_float_type(f.type)) {
    in.fail(fmt::format("field '{}' has floating-point datatype {} (expected an integer type)",
                        spec.name, static_cast<int>(f.type)));
  }
  if (static_cast<uint64_t>(f.offset) + type_bytes(f.type) > point_step) {
    in.fail(fmt::format("field '{}' (offset {}, {} bytes) does not fit in point_step {}", spec.name,
                        f.offset, type_bytes(f.type), point_step));
  }
}

struct RawField {
  std::string name;
  FieldLayout layout;
  uint32_t count = 0;
};

std::vector<RawField> read_fields(WireReader& in) {
  constexpr size_t kMinFieldBytes = 4 + 4 + 1 + 4;  // name length, offset, datatype, count
  const auto n = in.read_count("fields", kMinFieldBytes);
  std::vector<RawField> fields(n);
  for (auto& f : fields) {
    f.name = in.read_string("fields[].name");
    f.layout.present = true;
    f.layout.offset = in.read<uint32_t>("fields[].offset");
    const auto type = in.read<uint8_t>("fields[].datatype");
    f.count = in.read<uint32_t>("fields[].count");
    if (type < 1 || type > 8) {
      in.fail(fmt::format("field '{}' has unknown datatype {}", f.name, type));
    }
    f.layout.type = static_cast<PointFieldType>(type);
  }
  return fields;
}

Layout resolve_layout(const WireReader& in, const std::vector<RawField>& fields,
                      uint32_t point_step) {
  Layout layout;
  for (const auto& f : fields) {
    for (size_t id = 0; id < kFieldCount; ++id) {
      if (f.name != kFields[id].name) continue;
      if (layout[id].present) in.fail(fmt::format("field '{}' appears twice", f.name));
      check_field(in, kFields[id], f.layout, f.count, point_step);
      layout[id] = f.layout;
    }
  }
  for (size_t id = 0; id < kFieldCount; ++id) {
    if (kFields[id].required && !layout[id].present) {
      in.fail(fmt::format("required field '{}' is missing", kFields[id].name));
    }
  }
  return layout;
}

void check_shape(const WireReader& in, const CloudShape& s, size_t data_bytes) {
  const uint64_t packed_row = static_cast<uint64_t>(s.width) * s.point_step;
  if (s.point_step == 0) in.fail("point_step is 0");
  if (s.row_step < packed_row) {
    in.fail(fmt::format("row_step {} is smaller than width * point_step = {} * {}", s.row_step,
                        s.width, s.point_step));
  }
  if (static_cast<uint64_t>(s.row_step) * s.height != data_bytes) {
    in.fail(
        fmt::format("data has {} bytes but height * row_step = {} * {} (width {}, point_step "
                    "{})",
                    data_bytes, s.height, s.row_step, s.width, s.point_step));
  }
}

int64_t integer_field(const WireReader& in, const uint8_t* point, const FieldLayout& f, FieldId id,
                      size_t index) {
  if (!f.present) return 0;
  const int64_t value = load_integer(point + f.offset, f.type);
  if (value < 0 || value > kFields[id].max_value) {
    in.fail(fmt::format("point {}: field '{}' value {} is out of range [0, {}]", index,
                        kFields[id].name, value, kFields[id].max_value));
  }
  return value;
}

common::LidarPoint decode_point(const WireReader& in, const uint8_t* p, const Layout& l,
                                size_t index) {
  common::LidarPoint out;
  out.p_lidar = {load_real(p + l[kX].offset, l[kX].type), load_real(p + l[kY].offset, l[kY].type),
                 load_real(p + l[kZ].offset, l[kZ].type)};
  if (l[kIntensity].present)
    out.intensity = load_real(p + l[kIntensity].offset, l[kIntensity].type);
  out.offset_ns = static_cast<uint32_t>(integer_field(in, p, l[kT], kT, index));
  out.reflectivity =
      static_cast<uint16_t>(integer_field(in, p, l[kReflectivity], kReflectivity, index));
  out.ambient = static_cast<uint16_t>(integer_field(in, p, l[kAmbient], kAmbient, index));
  out.range_mm = static_cast<uint32_t>(integer_field(in, p, l[kRange], kRange, index));
  out.ring = static_cast<uint16_t>(integer_field(in, p, l[kRing], kRing, index));
  return out;
}

std::vector<common::LidarPoint> decode_points(const WireReader& in, std::span<const uint8_t> data,
                                              const CloudShape& s, const Layout& layout) {
  std::vector<common::LidarPoint> points;
  if (s.width == 0 || s.height == 0) return points;
  points.reserve(static_cast<size_t>(s.width) * s.height);
  for (uint32_t row = 0; row < s.height; ++row) {
    const uint8_t* row_data = data.data() + static_cast<size_t>(row) * s.row_step;
    for (uint32_t col = 0; col < s.width; ++col) {
      const uint8_t* point = row_data + static_cast<size_t>(col) * s.point_step;
      points.push_back(decode_point(in, point, layout, points.size()));
    }
  }
  return points;
}

}  // namespace

uint32_t range_mm_of(const Eigen::Vector3f& p_lidar) {
  const double range_mm = p_lidar.cast<double>().norm() * kMmPerM;
  if (!std::isfinite(range_mm) || range_mm > std::numeric_limits<uint32_t>::max()) return 0;
  return static_cast<uint32_t>(std::llround(range_mm));
}

DecodedLidar decode_point_cloud2(std::span<const uint8_t> bytes) {
  WireReader in(bytes, "sensor_msgs/PointCloud2");
  DecodedLidar out;
  out.header = read_header(in);
  CloudShape shape;
  shape.height = in.read<uint32_t>("height");
  shape.width = in.read<uint32_t>("width");
  const auto fields = read_fields(in);
  const auto big_endian = in.read<uint8_t>("is_bigendian");
  shape.point_step = in.read<uint32_t>("point_step");
  shape.row_step = in.read<uint32_t>("row_step");
  const auto data = in.take(in.read_count("data", 1), "data");
  in.read<uint8_t>("is_dense");
  in.expect_end();
  if (big_endian != 0) in.fail("big-endian point data is not supported");
  check_shape(in, shape, data.size());
  const Layout layout = resolve_layout(in, fields, shape.point_step);
  out.scan.kind = common::LidarKind::kOuster;
  out.scan.height = shape.height;
  out.width = shape.width;
  out.scan.points = decode_points(in, data, shape, layout);
  return out;
}

DecodedLidar decode_livox_custom_msg(std::span<const uint8_t> bytes) {
  constexpr size_t kPointBytes = 19;  // uint32 + 3 float32 + 3 uint8, packed
  WireReader in(bytes, "livox_ros_driver/CustomMsg");
  DecodedLidar out;
  out.header = read_header(in);
  in.read<uint64_t>("timebase");
  const auto point_num = in.read<uint32_t>("point_num");
  in.read<uint8_t>("lidar_id");
  in.take(3, "rsvd");
  const auto n = in.read_count("points", kPointBytes);
  if (n != point_num)
    in.fail(fmt::format("point_num {} but the message has {} points", point_num, n));
  out.scan.kind = common::LidarKind::kLivox;
  out.scan.height = 1;
  out.width = n;
  out.scan.points.reserve(n);
  for (uint32_t i = 0; i < n; ++i) {
    common::LidarPoint p;
    p.offset_ns = in.read<uint32_t>("points[].offset_time");
    p.p_lidar.x() = in.read<float>("points[].x");
    p.p_lidar.y() = in.read<float>("points[].y");
    p.p_lidar.z() = in.read<float>("points[].z");
    p.reflectivity = in.read<uint8_t>("points[].reflectivity");
    p.tag = in.read<uint8_t>("points[].tag");
    p.ring = in.read<uint8_t>("points[].line");
    p.intensity = static_cast<float>(p.reflectivity);
    p.range_mm = range_mm_of(p.p_lidar);
    out.scan.points.push_back(p);
  }
  in.expect_end();
  return out;
}

DecodedImu decode_imu(std::span<const uint8_t> bytes) {
  WireReader in(bytes, "sensor_msgs/Imu");
  DecodedImu out;
  out.header = read_header(in);
  in.skip_doubles(kImuOrientationDoubles, "orientation");
  for (int i = 0; i < 3; ++i) out.imu.gyro_radps[i] = in.read<double>("angular_velocity");
  in.skip_doubles(kImuCovarianceDoubles, "angular_velocity_covariance");
  for (int i = 0; i < 3; ++i) out.imu.acc_mps2[i] = in.read<double>("linear_acceleration");
  in.skip_doubles(kImuCovarianceDoubles, "linear_acceleration_covariance");
  in.expect_end();
  out.imu.stamp = out.header.stamp;
  return out;
}

}  // namespace qlio::dataset
