// The bags BagWriter produces, read by an independent peer: Debian's python3-rosbag with genpy
// dynamic classes built from the definitions stored in the bag (tests/dataset/read_bag.py).

#include <gtest/gtest.h>

#include <array>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <variant>
#include <vector>

#include "bag_test_util.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/ros_messages.hpp"

namespace qlio::dataset {
namespace {

using nlohmann::json;
using namespace qlio::dataset::bag_test;  // NOLINT(google-build-using-namespace): test helpers

// Debian's python, which has rosbag; `python3` on PATH may be another one without it.
constexpr const char* kPython = "/usr/bin/python3 -E";

/// Runs a script from tests/dataset/ and parses its stdout as JSON.
json run_python(const std::string& script, const std::string& args) {
  const std::string command =
      std::string(kPython) + " '" + QLIO_SOURCE_DIR + "/tests/dataset/" + script + "' " + args;
  FILE* pipe = ::popen(command.c_str(), "r");
  if (pipe == nullptr) throw std::runtime_error("cannot run " + command);
  std::string out;
  std::array<char, 4096> buffer;
  size_t n;
  while ((n = std::fread(buffer.data(), 1, buffer.size(), pipe)) > 0) out.append(buffer.data(), n);
  const int status = ::pclose(pipe);
  if (status != 0)
    throw std::runtime_error(command + " failed with status " + std::to_string(status));
  return json::parse(out);
}

std::string quoted(const std::filesystem::path& path) { return "'" + path.string() + "'"; }

const json& connection(const json& bag, const std::string& topic) {
  for (const auto& c : bag["connections"]) {
    if (c["topic"] == topic) return c;
  }
  throw std::runtime_error("no connection for " + topic);
}

std::vector<json> messages(const json& bag, const std::string& topic) {
  std::vector<json> out;
  for (const auto& m : bag["messages"]) {
    if (m["topic"] == topic) out.push_back(m);
  }
  return out;
}

void expect_connection(const json& bag, const std::string& topic, const ros_msg::TypeInfo& type) {
  SCOPED_TRACE(topic);
  const json& c = connection(bag, topic);
  EXPECT_EQ(c["type"], type.datatype);
  EXPECT_EQ(c["md5"], type.md5);
  EXPECT_EQ(c["dynamic_md5"], c["md5"]) << "md5 disagrees with genpy's md5 of the definition";
  if (!c["stock_md5"].is_null()) {  // python3-sensor-msgs is installed
    EXPECT_EQ(c["stock_md5"], c["md5"]);
    EXPECT_EQ(c["definition_is_stock"], true);
  }
}

void expect_header(const json& header, uint32_t seq, common::Stamp stamp,
                   const std::string& frame) {
  EXPECT_EQ(header["seq"], seq);
  EXPECT_EQ(header["stamp_ns"], stamp.ns);
  EXPECT_EQ(header["frame_id"], frame);
}

void expect_imu_messages(const json& bag, const std::vector<common::ImuSample>& imu,
                         const DatasetProfile& profile) {
  const auto got = messages(bag, profile.imu_topic);
  ASSERT_EQ(got.size(), imu.size());
  for (size_t i = 0; i < imu.size(); ++i) {
    const json& m = got[i]["message"];
    EXPECT_EQ(got[i]["record_time_ns"], imu[i].stamp.ns);
    expect_header(m["header"], static_cast<uint32_t>(i), imu[i].stamp, profile.imu_frame_id);
    EXPECT_EQ(m["orientation"], json({0.0, 0.0, 0.0, 1.0}));
    EXPECT_EQ(m["orientation_covariance"][0], -1.0);
    for (int a = 0; a < 3; ++a) {
      EXPECT_EQ(m["angular_velocity"][a].get<double>(), imu[i].gyro_radps[a]);
      EXPECT_EQ(m["linear_acceleration"][a].get<double>(), imu[i].acc_mps2[a]);
    }
    EXPECT_EQ(m["linear_acceleration_covariance"], json(std::vector<double>(9, 0.0)));
  }
}

json ouster_layout() {
  return json::parse(R"([
    {"name": "x", "offset": 0, "datatype": 7, "count": 1},
    {"name": "y", "offset": 4, "datatype": 7, "count": 1},
    {"name": "z", "offset": 8, "datatype": 7, "count": 1},
    {"name": "intensity", "offset": 16, "datatype": 7, "count": 1},
    {"name": "t", "offset": 20, "datatype": 6, "count": 1},
    {"name": "reflectivity", "offset": 24, "datatype": 4, "count": 1},
    {"name": "ambient", "offset": 26, "datatype": 4, "count": 1},
    {"name": "range", "offset": 28, "datatype": 6, "count": 1},
    {"name": "ring", "offset": 32, "datatype": 2, "count": 1}])");
}

void expect_ouster_point(const json& got, const common::LidarPoint& p) {
  EXPECT_EQ(got[0].get<float>(), p.p_lidar.x());
  EXPECT_EQ(got[1].get<float>(), p.p_lidar.y());
  EXPECT_EQ(got[2].get<float>(), p.p_lidar.z());
  EXPECT_EQ(got[3].get<float>(), p.intensity);
  EXPECT_EQ(got[4], p.offset_ns);
  EXPECT_EQ(got[5], p.reflectivity);
  EXPECT_EQ(got[6], p.ambient);
  EXPECT_EQ(got[7], p.range_mm);
  EXPECT_EQ(got[8], p.ring);
}

class BagPythonPeer : public ::testing::TestWithParam<bool> {
 protected:
  std::string flags() const { return GetParam() ? "" : "--no-sensor-msgs "; }
};

TEST_P(BagPythonPeer, ReadsOusterAndImuExactlyAsWritten) {
  TempDir dir;
  const auto profile = small_ouster_profile();
  const auto imu = make_imu(2 * kPeriodNs);
  const std::vector<common::LidarScan> scans = {make_ouster_scan(0), make_ouster_scan(1)};
  {
    BagWriter writer(dir.file("os.bag"), profile, {BagCompression::kBz2});
    for (const auto& s : imu) writer.write(s);
    for (const auto& s : scans) writer.write(s);
  }
  const json result = run_python("read_bag.py", flags() + quoted(dir.file("os.bag")));
  EXPECT_EQ(result["used_sensor_msgs"], GetParam());  // setup-deps.sh installs python3-sensor-msgs
  const json& bag = result["bags"][0];
  ASSERT_EQ(bag["connections"].size(), 2u);
  expect_connection(bag, "/os_cloud_node/points", ros_msg::kPointCloud2Type);
  expect_connection(bag, "/vn100/imu", ros_msg::kImuType);
  expect_imu_messages(bag, imu, profile);
  const auto clouds = messages(bag, profile.lidar_topic);
  ASSERT_EQ(clouds.size(), scans.size());
  for (size_t k = 0; k < scans.size(); ++k) {
    SCOPED_TRACE("scan " + std::to_string(k));
    const json& m = clouds[k]["message"];
    EXPECT_EQ(clouds[k]["record_time_ns"], scans[k].end.ns);
    expect_header(m["header"], static_cast<uint32_t>(k), scans[k].end, profile.lidar_frame_id);
    EXPECT_EQ(m["height"], 4);
    EXPECT_EQ(m["width"], 8);
    EXPECT_EQ(m["fields"], ouster_layout());
    EXPECT_EQ(m["point_step"], 48);
    EXPECT_EQ(m["row_step"], 8 * 48);
    EXPECT_EQ(m["data_bytes"], 4 * 8 * 48);
    EXPECT_EQ(m["is_dense"], false);
    EXPECT_EQ(m["is_bigendian"], false);
    ASSERT_EQ(m["points"].size(), scans[k].points.size());
    for (size_t i = 0; i < scans[k].points.size(); ++i) {
      SCOPED_TRACE("point " + std::to_string(i));
      expect_ouster_point(m["points"][i], scans[k].points[i]);
    }
  }
}

TEST_P(BagPythonPeer, ReadsLivoxExactlyAsWritten) {
  TempDir dir;
  const auto profile = livox_profile();
  const std::vector<common::LidarScan> scans = {make_livox_scan(0), make_livox_scan(1, 7)};
  const auto imu = make_imu(kPeriodNs);
  {
    BagWriter lidar(dir.file("mid70.bag"), profile, {BagCompression::kLz4});
    BagWriter inertial(dir.file("vn100.bag"), profile);
    for (const auto& s : scans) lidar.write(s);
    for (const auto& s : imu) inertial.write(s);
  }
  const json result = run_python(
      "read_bag.py", flags() + quoted(dir.file("mid70.bag")) + " " + quoted(dir.file("vn100.bag")));
  const json& bag = result["bags"][0];
  ASSERT_EQ(bag["connections"].size(), 1u);
  expect_connection(bag, "/livox/lidar", ros_msg::kCustomMsgType);
  expect_connection(result["bags"][1], "/vn100/imu", ros_msg::kImuType);
  expect_imu_messages(result["bags"][1], imu, profile);
  const auto got = messages(bag, profile.lidar_topic);
  ASSERT_EQ(got.size(), scans.size());
  for (size_t k = 0; k < scans.size(); ++k) {
    const json& m = got[k]["message"];
    EXPECT_EQ(got[k]["record_time_ns"], scans[k].end.ns);
    expect_header(m["header"], static_cast<uint32_t>(k), scans[k].start, "livox_frame");
    EXPECT_EQ(m["timebase"], scans[k].start.ns);
    EXPECT_EQ(m["point_num"], scans[k].points.size());
    EXPECT_EQ(m["lidar_id"], 0);
    EXPECT_EQ(m["rsvd"], json({0, 0, 0}));
    ASSERT_EQ(m["points"].size(), scans[k].points.size());
    for (size_t i = 0; i < scans[k].points.size(); ++i) {
      const auto& p = scans[k].points[i];
      const json& q = m["points"][i];
      EXPECT_EQ(q[0], p.offset_ns);
      EXPECT_EQ(q[1].get<float>(), p.p_lidar.x());
      EXPECT_EQ(q[2].get<float>(), p.p_lidar.y());
      EXPECT_EQ(q[3].get<float>(), p.p_lidar.z());
      EXPECT_EQ(q[4], p.reflectivity);
      EXPECT_EQ(q[5], p.tag);
      EXPECT_EQ(q[6], p.ring);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Decoder, BagPythonPeer, ::testing::Values(true, false),
                         [](const auto& info) { return info.param ? "point_cloud2" : "struct"; });

std::vector<common::SensorEvent> read_all(const std::vector<std::filesystem::path>& bags,
                                          const DatasetProfile& profile) {
  BagSource source(bags, profile);
  std::vector<common::SensorEvent> events;
  while (auto e = source.next()) events.push_back(std::move(*e));
  return events;
}

template <typename T>
std::vector<T> only(const std::vector<common::SensorEvent>& events) {
  std::vector<T> out;
  for (const auto& e : events) {
    if (const auto* x = std::get_if<T>(&e)) out.push_back(*x);
  }
  return out;
}

TEST(BagPythonWriter, OusterLayoutOfAnotherDriverAndImu) {
  TempDir dir;
  const json wrote = run_python("write_bag.py", quoted(dir.file("")));
  const auto events = read_all({dir.file("ouster.bag")}, small_ouster_profile());
  const auto scans = only<common::LidarScan>(events);
  ASSERT_EQ(scans.size(), wrote["clouds"].size());
  for (size_t k = 0; k < scans.size(); ++k) {
    const json& cloud = wrote["clouds"][k];
    EXPECT_EQ(scans[k].end.ns, cloud["stamp_ns"]);
    EXPECT_EQ(scans[k].start.ns, cloud["stamp_ns"].get<int64_t>() - kPeriodNs);
    ASSERT_EQ(scans[k].points.size(), cloud["points"].size());
    for (size_t i = 0; i < scans[k].points.size(); ++i) {
      const auto& p = scans[k].points[i];
      const json& q = cloud["points"][i];
      EXPECT_EQ(p.p_lidar,
                Eigen::Vector3f(q["x"].get<float>(), q["y"].get<float>(), q["z"].get<float>()));
      EXPECT_EQ(p.intensity, q["intensity"].get<float>());
      EXPECT_EQ(p.offset_ns, q["t"]);
      EXPECT_EQ(p.reflectivity, q["reflectivity"]);
      EXPECT_EQ(p.ring, q["ring"]);
      EXPECT_EQ(p.ambient, q["ambient"]);
      EXPECT_EQ(p.range_mm, q["range"]);
    }
  }
  const auto imu = only<common::ImuSample>(events);
  ASSERT_EQ(imu.size(), wrote["imu"].size());
  for (size_t i = 0; i < imu.size(); ++i) {
    EXPECT_EQ(imu[i].stamp.ns, wrote["imu"][i]["stamp_ns"]);
    for (int a = 0; a < 3; ++a) {
      EXPECT_EQ(imu[i].gyro_radps[a], wrote["imu"][i]["gyro"][a].get<double>());
      EXPECT_EQ(imu[i].acc_mps2[a], wrote["imu"][i]["acc"][a].get<double>());
    }
  }
  for (size_t i = 1; i < events.size(); ++i) {
    EXPECT_LE(common::available_at(events[i - 1]), common::available_at(events[i]));
  }
}

TEST(BagPythonWriter, LivoxCustomMsgFromGenpy) {
  TempDir dir;
  const json wrote = run_python("write_bag.py", quoted(dir.file("")));
  const auto events = read_all({dir.file("livox.bag"), dir.file("ouster.bag")}, livox_profile());
  const auto scans = only<common::LidarScan>(events);
  ASSERT_EQ(scans.size(), wrote["livox"].size());
  for (size_t k = 0; k < scans.size(); ++k) {
    const json& scan = wrote["livox"][k];
    EXPECT_EQ(scans[k].start.ns, scan["stamp_ns"]);
    EXPECT_EQ(scans[k].end.ns, scan["stamp_ns"].get<int64_t>() + kPeriodNs);
    ASSERT_EQ(scans[k].points.size(), scan["points"].size());
    for (size_t i = 0; i < scans[k].points.size(); ++i) {
      const auto& p = scans[k].points[i];
      const json& q = scan["points"][i];
      EXPECT_EQ(p.offset_ns, q[0]);
      EXPECT_EQ(p.p_lidar,
                Eigen::Vector3f(q[1].get<float>(), q[2].get<float>(), q[3].get<float>()));
      EXPECT_EQ(p.reflectivity, q[4]);
      EXPECT_EQ(p.intensity, q[4].get<float>());
      EXPECT_EQ(p.tag, q[5]);
      EXPECT_EQ(p.ring, q[6]);
      EXPECT_EQ(p.range_mm, range_mm_of(p.p_lidar));
    }
  }
}

TEST(BagLivoxDefinition, Md5AndTextAreGenmsgs) {
  const json ros = run_python("livox_md5.py", "");
  EXPECT_EQ(ros["md5"], ros_msg::kCustomMsgType.md5);
  EXPECT_EQ(ros["md5"], "e4d6829bdfe657cb6c21a746c86b21a6");
  EXPECT_EQ(ros["definition"], ros_msg::kCustomMsgType.definition);
}

}  // namespace
}  // namespace qlio::dataset
