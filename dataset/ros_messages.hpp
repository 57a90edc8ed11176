#pragma once
// Private header (ROS types): the ROS1 messages qlio writes, as plain structs with the ROS message
// traits (type name, MD5 sum, full definition) and ros::serialization Serializers, so that
// rosbag::Bag::write stores them exactly as gencpp-generated code would.
//
// Debian's gencpp headers (sensor_msgs/*.h, std_msgs/Header.h) do not compile as C++20: they use
// std::allocator<void>::rebind, which C++20 removed (so does ros::serialization's vector
// serializer). The structs below avoid both; their wire layout follows the .msg files.
// The sensor_msgs definitions are those of Debian's sensor_msgs 1.13 (checked against
// python3-sensor-msgs by tests/dataset/read_bag.py); the Livox ones follow livox_ros_driver's
// msg/CustomMsg.msg and msg/CustomPoint.msg (checked with genmsg by tests/dataset/livox_md5.py).
// Only dataset/*.cpp and tests include this header.

#include <ros/message_traits.h>
#include <ros/serialization.h>
#include <ros/time.h>

#include <array>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

namespace qlio::dataset::ros_msg {

/// A message type as a bag's connection record names it.
struct TypeInfo {
  const char* datatype;
  const char* md5;
  const char* definition;
};

/// std_msgs/Header.
struct Header {
  uint32_t seq = 0;
  ros::Time stamp;
  std::string frame_id;
};

/// sensor_msgs/PointField.
struct PointField {
  static constexpr uint8_t kInt8 = 1, kUInt8 = 2, kInt16 = 3, kUInt16 = 4, kInt32 = 5, kUInt32 = 6,
                           kFloat32 = 7, kFloat64 = 8;
  std::string name;
  uint32_t offset = 0;
  uint8_t datatype = 0;
  uint32_t count = 1;
};

/// sensor_msgs/PointCloud2.
struct PointCloud2 {
  Header header;
  uint32_t height = 0;
  uint32_t width = 0;
  std::vector<PointField> fields;
  uint8_t is_bigendian = 0;
  uint32_t point_step = 0;
  uint32_t row_step = 0;
  std::vector<uint8_t> data;
  uint8_t is_dense = 0;
};

/// sensor_msgs/Imu; quaternions as (x, y, z, w), covariances row-major.
struct Imu {
  Header header;
  std::array<double, 4> orientation{0.0, 0.0, 0.0, 1.0};
  std::array<double, 9> orientation_covariance{};
  std::array<double, 3> angular_velocity{};
  std::array<double, 9> angular_velocity_covariance{};
  std::array<double, 3> linear_acceleration{};
  std::array<double, 9> linear_acceleration_covariance{};
};

/// livox_ros_driver/CustomPoint: 19 bytes on the wire (no padding), in this field order.
struct CustomPoint {
  uint32_t offset_time = 0;  ///< [ns] since CustomMsg::timebase
  float x = 0.f;             ///< [m]
  float y = 0.f;             ///< [m]
  float z = 0.f;             ///< [m]
  uint8_t reflectivity = 0;  ///< 0..255
  uint8_t tag = 0;           ///< Livox point tag
  uint8_t line = 0;          ///< laser (line) number
};

/// livox_ros_driver/CustomMsg.
struct CustomMsg {
  Header header;
  uint64_t timebase = 0;   ///< [ns] time of the first point
  uint32_t point_num = 0;  ///< == points.size()
  uint8_t lidar_id = 0;
  std::array<uint8_t, 3> rsvd{};  ///< uint8[3]: a fixed array, no length prefix on the wire
  std::vector<CustomPoint> points;
};

// ---- Message types ----

// The std_msgs/Header definition as gencpp embeds it in every stamped message's full text.
#define QLIO_ROS_STD_MSGS_HEADER_DEFINITION                                                     \
  "================================================================================\n"          \
  "MSG: std_msgs/Header\n"                                                                      \
  "# Standard metadata for higher-level stamped data types.\n"                                  \
  "# This is generally used to communicate timestamped data \n"                                 \
  "# in a particular coordinate frame.\n"                                                       \
  "# \n"                                                                                        \
  "# sequence ID: consecutively increasing ID \n"                                               \
  "uint32 seq\n"                                                                                \
  "#Two-integer timestamp that is expressed as:\n"                                              \
  "# * stamp.sec: seconds (stamp_secs) since epoch (in Python the variable is called 'secs')\n" \
  "# * stamp.nsec: nanoseconds since stamp_secs (in Python the variable is called 'nsecs')\n"   \
  "# time-handling sugar is provided by the client library\n"                                   \
  "time stamp\n"                                                                                \
  "#Frame this data is associated with\n"                                                       \
  "string frame_id\n"

inline constexpr const char* kPointCloud2Definition =
    "# This message holds a collection of N-dimensional points, which may\n"
    "# contain additional information such as normals, intensity, etc. The\n"
    "# point data is stored as a binary blob, its layout described by the\n"
    "# contents of the \"fields\" array.\n"
    "\n"
    "# The point cloud data may be organized 2d (image-like) or 1d\n"
    "# (unordered). Point clouds organized as 2d images may be produced by\n"
    "# camera depth sensors such as stereo or time-of-flight.\n"
    "\n"
    "# Time of sensor data acquisition, and the coordinate frame ID (for 3d\n"
    "# points).\n"
    "Header header\n"
    "\n"
    "# 2D structure of the point cloud. If the cloud is unordered, height is\n"
    "# 1 and width is the length of the point cloud.\n"
    "uint32 height\n"
    "uint32 width\n"
    "\n"
    "# Describes the channels and their layout in the binary data blob.\n"
    "PointField[] fields\n"
    "\n"
    "bool    is_bigendian # Is this data bigendian?\n"
    "uint32  point_step   # Length of a point in bytes\n"
    "uint32  row_step     # Length of a row in bytes\n"
    "uint8[] data         # Actual point data, size is (row_step*height)\n"
    "\n"
    "bool is_dense        # True if there are no invalid points\n"
    "\n" QLIO_ROS_STD_MSGS_HEADER_DEFINITION
    "\n"
    "================================================================================\n"
    "MSG: sensor_msgs/PointField\n"
    "# This message holds the description of one point entry in the\n"
    "# PointCloud2 message format.\n"
    "uint8 INT8    = 1\n"
    "uint8 UINT8   = 2\n"
    "uint8 INT16   = 3\n"
    "uint8 UINT16  = 4\n"
    "uint8 INT32   = 5\n"
    "uint8 UINT32  = 6\n"
    "uint8 FLOAT32 = 7\n"
    "uint8 FLOAT64 = 8\n"
    "\n"
    "string name      # Name of field\n"
    "uint32 offset    # Offset from start of point struct\n"
    "uint8  datatype  # Datatype enumeration, see above\n"
    "uint32 count     # How many elements in the field\n";

inline constexpr const char* kImuDefinition =
    "# This is a message to hold data from an IMU (Inertial Measurement Unit)\n"
    "#\n"
    "# Accelerations should be in m/s^2 (not in g's), and rotational velocity should be in "
    "rad/sec\n"
    "#\n"
    "# If the covariance of the measurement is known, it should be filled in (if all you know is "
    "the \n"
    "# variance of each measurement, e.g. from the datasheet, just put those along the diagonal)\n"
    "# A covariance matrix of all zeros will be interpreted as \"covariance unknown\", and to use "
    "the\n"
    "# data a covariance will have to be assumed or gotten from some other source\n"
    "#\n"
    "# If you have no estimate for one of the data elements (e.g. your IMU doesn't produce an "
    "orientation \n"
    "# estimate), please set element 0 of the associated covariance matrix to -1\n"
    "# If you are interpreting this message, please check for a value of -1 in the first element "
    "of each \n"
    "# covariance matrix, and disregard the associated estimate.\n"
    "\n"
    "Header header\n"
    "\n"
    "geometry_msgs/Quaternion orientation\n"
    "float64[9] orientation_covariance # Row major about x, y, z axes\n"
    "\n"
    "geometry_msgs/Vector3 angular_velocity\n"
    "float64[9] angular_velocity_covariance # Row major about x, y, z axes\n"
    "\n"
    "geometry_msgs/Vector3 linear_acceleration\n"
    "float64[9] linear_acceleration_covariance # Row major x, y z \n"
    "\n" QLIO_ROS_STD_MSGS_HEADER_DEFINITION
    "\n"
    "================================================================================\n"
    "MSG: geometry_msgs/Quaternion\n"
    "# This represents an orientation in free space in quaternion form.\n"
    "\n"
    "float64 x\n"
    "float64 y\n"
    "float64 z\n"
    "float64 w\n"
    "\n"
    "================================================================================\n"
    "MSG: geometry_msgs/Vector3\n"
    "# This represents a vector in free space. \n"
    "# It is only meant to represent a direction. Therefore, it does not\n"
    "# make sense to apply a translation to it (e.g., when applying a \n"
    "# generic rigid transformation to a Vector3, tf2 will only apply the\n"
    "# rotation). If you want your data to be translatable too, use the\n"
    "# geometry_msgs/Point message instead.\n"
    "\n"
    "float64 x\n"
    "float64 y\n"
    "float64 z";

inline constexpr const char* kCustomMsgDefinition =
    "# Livox publish pointcloud msg format.\n"
    "\n"
    "Header header             # ROS standard message header\n"
    "uint64 timebase           # The time of first point\n"
    "uint32 point_num          # Total number of pointclouds\n"
    "uint8  lidar_id           # Lidar device id number\n"
    "uint8[3]  rsvd            # Reserved use\n"
    "CustomPoint[] points      # Pointcloud data\n"
    "\n"
    "\n" QLIO_ROS_STD_MSGS_HEADER_DEFINITION
    "\n"
    "================================================================================\n"
    "MSG: livox_ros_driver/CustomPoint\n"
    "# Livox costom pointcloud format.\n"
    "\n"
    "uint32 offset_time      # offset time relative to the base time\n"
    "float32 x               # X axis, unit:m\n"
    "float32 y               # Y axis, unit:m\n"
    "float32 z               # Z axis, unit:m\n"
    "uint8 reflectivity      # reflectivity, 0~255\n"
    "uint8 tag               # livox tag\n"
    "uint8 line              # laser number in lidar\n"
    "\n";

inline constexpr TypeInfo kPointCloud2Type{
    "sensor_msgs/PointCloud2", "1158d486dd51d683ce2f1be655c3c181", kPointCloud2Definition};
inline constexpr TypeInfo kImuType{"sensor_msgs/Imu", "6a62c6daae103f4ff57a132d6f95cec2",
                                   kImuDefinition};
/// The MD5 is genmsg.compute_md5 of the definition (checked by tests/dataset/livox_md5.py).
inline constexpr TypeInfo kCustomMsgType{"livox_ros_driver/CustomMsg",
                                         "e4d6829bdfe657cb6c21a746c86b21a6", kCustomMsgDefinition};

template <typename Msg>
struct TypeOf;
template <>
struct TypeOf<PointCloud2> {
  static constexpr const TypeInfo& kInfo = kPointCloud2Type;
};
template <>
struct TypeOf<Imu> {
  static constexpr const TypeInfo& kInfo = kImuType;
};
template <>
struct TypeOf<CustomMsg> {
  static constexpr const TypeInfo& kInfo = kCustomMsgType;
};

/// Writes (OStream) or measures (LStream) a std::vector as ROS does: uint32 length, elements.
template <typename Stream, typename T>
void next_vector(Stream& stream, const std::vector<T>& values) {
  stream.next(static_cast<uint32_t>(values.size()));
  if constexpr (std::is_same_v<T, uint8_t>) {
    if constexpr (std::is_same_v<Stream, ros::serialization::LStream>) {
      stream.advance(static_cast<uint32_t>(values.size()));
    } else if (!values.empty()) {
      std::memcpy(stream.advance(static_cast<uint32_t>(values.size())), values.data(),
                  values.size());
    }
  } else {
    for (const auto& v : values) stream.next(v);
  }
}

/// Writes a fixed-size array as ROS does: the elements, no length prefix.
template <typename Stream, typename T, size_t N>
void next_array(Stream& stream, const std::array<T, N>& values) {
  for (const auto& v : values) stream.next(v);
}

template <typename Stream>
void serialize_fields(Stream& s, const Header& m) {
  s.next(m.seq);
  s.next(m.stamp);
  s.next(m.frame_id);
}

template <typename Stream>
void serialize_fields(Stream& s, const PointField& m) {
  s.next(m.name);
  s.next(m.offset);
  s.next(m.datatype);
  s.next(m.count);
}

template <typename Stream>
void serialize_fields(Stream& s, const PointCloud2& m) {
  s.next(m.header);
  s.next(m.height);
  s.next(m.width);
  next_vector(s, m.fields);
  s.next(m.is_bigendian);
  s.next(m.point_step);
  s.next(m.row_step);
  next_vector(s, m.data);
  s.next(m.is_dense);
}

template <typename Stream>
void serialize_fields(Stream& s, const Imu& m) {
  s.next(m.header);
  next_array(s, m.orientation);
  next_array(s, m.orientation_covariance);
  next_array(s, m.angular_velocity);
  next_array(s, m.angular_velocity_covariance);
  next_array(s, m.linear_acceleration);
  next_array(s, m.linear_acceleration_covariance);
}

template <typename Stream>
void serialize_fields(Stream& s, const CustomPoint& m) {
  s.next(m.offset_time);
  s.next(m.x);
  s.next(m.y);
  s.next(m.z);
  s.next(m.reflectivity);
  s.next(m.tag);
  s.next(m.line);
}

template <typename Stream>
void serialize_fields(Stream& s, const CustomMsg& m) {
  s.next(m.header);
  s.next(m.timebase);
  s.next(m.point_num);
  s.next(m.lidar_id);
  next_array(s, m.rsvd);
  next_vector(s, m.points);
}

/// A write-only ros::serialization Serializer built on serialize_fields.
template <typename Msg>
struct WriteSerializer {
  template <typename Stream>
  static void write(Stream& stream, const Msg& m) {
    serialize_fields(stream, m);
  }
  static uint32_t serializedLength(const Msg& m) {
    ros::serialization::LStream length;
    serialize_fields(length, m);
    return length.getLength();
  }
};

/// The ros::message_traits of a top-level message, from its TypeInfo.
template <typename Msg>
struct Md5Trait {
  static const char* value() { return TypeOf<Msg>::kInfo.md5; }
  static const char* value(const Msg&) { return value(); }
};
template <typename Msg>
struct DataTypeTrait {
  static const char* value() { return TypeOf<Msg>::kInfo.datatype; }
  static const char* value(const Msg&) { return value(); }
};
template <typename Msg>
struct DefinitionTrait {
  static const char* value() { return TypeOf<Msg>::kInfo.definition; }
  static const char* value(const Msg&) { return value(); }
};

}  // namespace qlio::dataset::ros_msg

namespace ros::message_traits {

template <>
struct MD5Sum<qlio::dataset::ros_msg::PointCloud2>
    : qlio::dataset::ros_msg::Md5Trait<qlio::dataset::ros_msg::PointCloud2> {};
template <>
struct DataType<qlio::dataset::ros_msg::PointCloud2>
    : qlio::dataset::ros_msg::DataTypeTrait<qlio::dataset::ros_msg::PointCloud2> {};
template <>
struct Definition<qlio::dataset::ros_msg::PointCloud2>
    : qlio::dataset::ros_msg::DefinitionTrait<qlio::dataset::ros_msg::PointCloud2> {};
template <>
struct MD5Sum<qlio::dataset::ros_msg::Imu>
    : qlio::dataset::ros_msg::Md5Trait<qlio::dataset::ros_msg::Imu> {};
template <>
struct DataType<qlio::dataset::ros_msg::Imu>
    : qlio::dataset::ros_msg::DataTypeTrait<qlio::dataset::ros_msg::Imu> {};
template <>
struct Definition<qlio::dataset::ros_msg::Imu>
    : qlio::dataset::ros_msg::DefinitionTrait<qlio::dataset::ros_msg::Imu> {};
template <>
struct MD5Sum<qlio::dataset::ros_msg::CustomMsg>
    : qlio::dataset::ros_msg::Md5Trait<qlio::dataset::ros_msg::CustomMsg> {};
template <>
struct DataType<qlio::dataset::ros_msg::CustomMsg>
    : qlio::dataset::ros_msg::DataTypeTrait<qlio::dataset::ros_msg::CustomMsg> {};
template <>
struct Definition<qlio::dataset::ros_msg::CustomMsg>
    : qlio::dataset::ros_msg::DefinitionTrait<qlio::dataset::ros_msg::CustomMsg> {};

}  // namespace ros::message_traits

namespace ros::serialization {

template <>
struct Serializer<qlio::dataset::ros_msg::Header>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::Header> {};
template <>
struct Serializer<qlio::dataset::ros_msg::PointField>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::PointField> {};
template <>
struct Serializer<qlio::dataset::ros_msg::PointCloud2>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::PointCloud2> {};
template <>
struct Serializer<qlio::dataset::ros_msg::Imu>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::Imu> {};
template <>
struct Serializer<qlio::dataset::ros_msg::CustomPoint>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::CustomPoint> {};
template <>
struct Serializer<qlio::dataset::ros_msg::CustomMsg>
    : qlio::dataset::ros_msg::WriteSerializer<qlio::dataset::ros_msg::CustomMsg> {};

}  // namespace ros::serialization
