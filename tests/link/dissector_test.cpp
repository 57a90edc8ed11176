// captures/qlio.lua under tshark: captures written by link/capture.hpp carrying messages encoded by
// protocol::encode, dissected field by field. The expected values are the ones put into the
// messages (and the worked example of protocol/README.md), not the dissector's own arithmetic.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "link/capture.hpp"
#include "link/spi_framing.hpp"
#include "protocol/codec.hpp"
#include "tests/link/capture_test_util.hpp"

namespace qlio::link {
namespace {

using test::hex;
using test::ScratchDir;

constexpr int64_t kDissectT0Ns = 1'700'000'000'000'000'000;
constexpr int64_t kDissectTkNs = 1'700'000'000'100'000'000;

using Record = std::map<std::string, std::string>;

std::string lua_script() { return std::string(QLIO_SOURCE_DIR) + "/captures/qlio.lua"; }

/// tshark with the dissector loaded: one map field -> value per displayed packet.
std::vector<Record> dissect(const ScratchDir& scratch, const std::string& file,
                            const std::vector<std::string>& fields, const std::string& args) {
  const std::string all_args = "-X lua_script:" + lua_script() + " " + args;
  const auto rows = test::tshark_fields(scratch, file, fields, all_args);
  std::vector<Record> records;
  for (const auto& row : rows) {
    EXPECT_EQ(row.size(), fields.size());
    Record record;
    for (std::size_t i = 0; i < fields.size() && i < row.size(); ++i) record[fields[i]] = row[i];
    records.push_back(record);
  }
  return records;
}

double number(const Record& record, const std::string& field) {
  const auto it = record.find(field);
  if (it == record.end() || it->second.empty()) return std::nan("");
  return std::stod(it->second);
}

// ---- The messages ----

protocol::QuantizerParams example_params() {
  protocol::QuantizerParams params;
  params.l_p = 4;
  params.l_n = 2;
  params.l_z = 2;
  params.r_max_m = 50.0;
  params.r_thr_m = 0.125;
  params.r_gate_m = 0.25;
  params.mode = protocol::RqMode::kResidualVector;
  return params;
}

/// protocol/README.md's worked example: keys 0x2D (2 members) and 0x07 (1 member), 58 bits.
protocol::Measurements example_measurements() {
  protocol::Measurements m;
  m.t_k = common::Stamp::from_ns(1000);
  m.groups = {{0x2D, {{1, {3, 15, 8}}, {2, {0, 1, 2}}}}, {0x07, {{3, {10, 5, 12}}}}};
  return m;
}

constexpr double kYawRad = 0.3;

Eigen::Isometry3d yaw_pose(double yaw_rad, const Eigen::Vector3d& t) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = t;
  return T;
}

struct Sent {
  std::vector<uint8_t> bytes;
  bool from_coprocessor;
};

/// HANDSHAKE, POSE_REQUEST, POSE_RESPONSE, MEASUREMENTS (worked example), STATE_UPDATE,
/// HEARTBEAT, SCAN_DATA, END, in the order a split run sends them.
std::vector<Sent> conversation() {
  const protocol::QuantizerParams params = example_params();
  auto encode = [&](protocol::Body body, uint16_t seq, uint32_t scan_id) {
    return protocol::encode(protocol::make_message(std::move(body), seq, scan_id), params);
  };
  protocol::PoseResponse response;
  response.t_k = common::Stamp::from_ns(kDissectTkNs);
  response.t_prev = common::Stamp::from_ns(kDissectTkNs - 100'000'000);
  response.T_prev_k = yaw_pose(kYawRad, {0.5, -0.25, 0.125});
  response.T_world_body_prev = yaw_pose(0.0, {10.0, 20.0, -5.0});
  response.motion = {{60'000, {0.f, 0.f, 0.25f}, {-0.5f, 0.f, 0.f}},
                     {30'000, {0.f, 0.f, 0.125f}, {-0.25f, 0.f, 0.f}}};
  protocol::Matrix6f L = protocol::Matrix6f::Zero();  // i + 1 on the diagonal, j / 4 - 1/2 below
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j <= i; ++j) {
      L(i, j) = i == j ? static_cast<float>(i + 1) : 0.25f * static_cast<float>(j) - 0.5f;
    }
  }
  response.prior_pose_sqrt_cov = L;
  protocol::StateUpdate state;
  state.t_k = common::Stamp::from_ns(kDissectTkNs);
  state.T_world_body = yaw_pose(-kYawRad, {1.5, 2.5, 3.5});
  protocol::ScanData scan;
  scan.start = common::Stamp::from_ns(kDissectTkNs - 100'000'000);
  scan.end = common::Stamp::from_ns(kDissectTkNs);
  scan.codec = protocol::ScanCodec::kInt8MinMax;
  scan.payload = {0xCA, 0xFE, 0x00, 0x01};
  return {
      {encode(protocol::Handshake{params, 0xC0DE0001, 0, yaw_pose(kYawRad, {0.25, 0.0, -0.5}),
                                  0xFEEDFACE01234567},
              1, 0),
       true},
      {encode(protocol::PoseRequest{common::Stamp::from_ns(kDissectTkNs)}, 2, 7), true},
      {encode(response, 11, 7), false},
      {encode(example_measurements(), 0x0102, 7), true},
      {encode(state, 12, 7), false},
      {encode(protocol::Heartbeat{common::Stamp::from_ns(kDissectTkNs + 5)}, 3, 0), true},
      {encode(scan, 4, 8), true},
      {encode(protocol::End{200, 198}, 5, 0), true},
  };
}

const std::vector<std::string> kFields = {
    "qlio.version",
    "qlio.type",
    "qlio.seq",
    "qlio.scan_id",
    "qlio.t_k",
    "qlio.t_prev",
    "qlio.t",
    "qlio.handshake.l_p",
    "qlio.handshake.l_n",
    "qlio.handshake.l_z",
    "qlio.handshake.r_max_m",
    "qlio.handshake.r_thr_m",
    "qlio.handshake.r_gate_m",
    "qlio.handshake.mode",
    "qlio.handshake.encoding",
    "qlio.handshake.coprocessor_session",
    "qlio.handshake.host_session",
    "qlio.handshake.T_body_lidar",
    "qlio.handshake.data_fingerprint",
    "qlio.end.scans_replayed",
    "qlio.end.scans_fused",
    "qlio.pose.q_w",
    "qlio.pose.q_x",
    "qlio.pose.q_y",
    "qlio.pose.q_z",
    "qlio.pose.t_x",
    "qlio.pose.t_y",
    "qlio.pose.t_z",
    "qlio.motion.count",
    "qlio.motion.before_us",
    "qlio.motion.r_z",
    "qlio.motion.t_x",
    "qlio.prior.present",
    "qlio.prior.l",
    "qlio.meas.group_count",
    "qlio.meas.group.key",
    "qlio.meas.group.members",
    "qlio.meas.stream_bits",
    "qlio.meas.padding_bits",
    "qlio.meas.measurements",
    "qlio.meas.params_frame",
    "qlio.meas.member.z_code",
    "qlio.meas.member.p_x_code",
    "qlio.meas.member.p_y_code",
    "qlio.meas.member.p_z_code",
    "qlio.scan.start",
    "qlio.scan.end",
    "qlio.scan.codec",
    "qlio.scan.payload_length",
    "qlio.scan.payload",
    "_ws.col.Info",
    "_ws.expert.message",
    "frame.number",
};

/// Every field of the conversation's eight messages, in order.
void expect_conversation(const std::vector<Record>& r, bool members_shown) {
  ASSERT_EQ(r.size(), 8u);
  const char* types[] = {"1", "2", "3", "4", "5", "6", "7", "8"};
  const char* seqs[] = {"1", "2", "11", "258", "12", "3", "4", "5"};
  const char* scans[] = {"0", "7", "7", "7", "7", "0", "8", "0"};
  const char* names[] = {"HANDSHAKE",    "POSE_REQUEST", "POSE_RESPONSE", "MEASUREMENTS",
                         "STATE_UPDATE", "HEARTBEAT",    "SCAN_DATA",     "END"};
  for (std::size_t i = 0; i < r.size(); ++i) {
    SCOPED_TRACE(names[i]);
    EXPECT_EQ(r[i].at("qlio.version"), std::to_string(protocol::kProtocolVersion));
    EXPECT_EQ(r[i].at("qlio.type"), types[i]);
    EXPECT_EQ(r[i].at("qlio.seq"), seqs[i]);
    EXPECT_EQ(r[i].at("qlio.scan_id"), scans[i]);
    EXPECT_EQ(r[i].at("_ws.col.Info"),
              std::string(names[i]) + " seq=" + seqs[i] + " scan=" + scans[i]);
    EXPECT_EQ(r[i].at("_ws.expert.message"), "");
  }
  // HANDSHAKE
  EXPECT_EQ(r[0].at("qlio.handshake.l_p"), "4");
  EXPECT_EQ(r[0].at("qlio.handshake.l_n"), "2");
  EXPECT_EQ(r[0].at("qlio.handshake.l_z"), "2");
  EXPECT_EQ(number(r[0], "qlio.handshake.r_max_m"), 50.0);
  EXPECT_EQ(number(r[0], "qlio.handshake.r_thr_m"), 0.125);
  EXPECT_EQ(number(r[0], "qlio.handshake.r_gate_m"), 0.25);
  EXPECT_EQ(r[0].at("qlio.handshake.mode"), "1");
  EXPECT_EQ(r[0].at("qlio.handshake.encoding"), "0");
  EXPECT_EQ(r[0].at("qlio.handshake.coprocessor_session"), "0xc0de0001");
  EXPECT_EQ(r[0].at("qlio.handshake.host_session"), "0x00000000");
  EXPECT_EQ(r[0].at("qlio.handshake.data_fingerprint"), "0xfeedface01234567");
  // [R | t] row-major of a yaw of 0.3 rad: cos, -sin, 0, t_x, sin, cos, 0, t_y, 0, 0, 1, t_z.
  const std::string extrinsic = r[0].at("qlio.handshake.T_body_lidar");
  std::vector<double> entries;
  for (std::size_t at = 0; at < extrinsic.size();) {
    const std::size_t comma = std::min(extrinsic.find(',', at), extrinsic.size());
    entries.push_back(std::stod(extrinsic.substr(at, comma - at)));
    at = comma + 1;
  }
  const double c = std::cos(kYawRad), sn = std::sin(kYawRad);
  const std::vector<double> expected = {c, -sn, 0, 0.25, sn, c, 0, 0, 0, 0, 1, -0.5};
  ASSERT_EQ(entries.size(), expected.size()) << extrinsic;
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(entries[i], expected[i], 1e-12);
  // POSE_REQUEST
  EXPECT_EQ(r[1].at("qlio.t_k"), std::to_string(kDissectTkNs));
  // POSE_RESPONSE: a yaw of 0.3 rad is q = (cos 0.15, 0, 0, sin 0.15); the second pose identity.
  EXPECT_EQ(r[2].at("qlio.t_k"), std::to_string(kDissectTkNs));
  EXPECT_EQ(r[2].at("qlio.t_prev"), std::to_string(kDissectTkNs - 100'000'000));
  const std::string qw = r[2].at("qlio.pose.q_w");
  ASSERT_NE(qw.find(','), std::string::npos) << qw;
  EXPECT_NEAR(std::stod(qw.substr(0, qw.find(','))), std::cos(kYawRad / 2), 1e-12);
  EXPECT_NEAR(std::stod(qw.substr(qw.find(',') + 1)), 1.0, 1e-12);
  const std::string qz = r[2].at("qlio.pose.q_z");
  EXPECT_NEAR(std::stod(qz.substr(0, qz.find(','))), std::sin(kYawRad / 2), 1e-12);
  EXPECT_EQ(r[2].at("qlio.pose.t_x"), "0.5,10");
  EXPECT_EQ(r[2].at("qlio.pose.t_y"), "-0.25,20");
  EXPECT_EQ(r[2].at("qlio.pose.t_z"), "0.125,-5");
  EXPECT_EQ(r[2].at("qlio.motion.count"), "2");
  EXPECT_EQ(r[2].at("qlio.motion.before_us"), "60000,30000");
  EXPECT_EQ(r[2].at("qlio.motion.r_z"), "0.25,0.125");
  EXPECT_EQ(r[2].at("qlio.motion.t_x"), "-0.5,-0.25");
  EXPECT_EQ(r[2].at("qlio.prior.present"), "1");
  EXPECT_EQ(r[2].at("qlio.prior.l"),
            "1,-0.5,2,-0.5,-0.25,3,-0.5,-0.25,0,4,-0.5,-0.25,0,0.25,5,-0.5,-0.25,0,0.25,0.5,6");
  // MEASUREMENTS: decoded with the HANDSHAKE's widths (frame of the handshake named).
  EXPECT_EQ(r[3].at("qlio.t_k"), "1000");
  EXPECT_EQ(r[3].at("qlio.meas.group_count"), "2");
  EXPECT_EQ(r[3].at("qlio.meas.group.key"), "0x0000002d,0x00000007");
  EXPECT_EQ(r[3].at("qlio.meas.group.members"), "2,1");
  EXPECT_EQ(r[3].at("qlio.meas.stream_bits"), "58");
  EXPECT_EQ(r[3].at("qlio.meas.padding_bits"), "6");
  EXPECT_EQ(r[3].at("qlio.meas.measurements"), "3");
  EXPECT_EQ(r[3].at("qlio.meas.params_frame"), r[0].at("frame.number"));
  EXPECT_EQ(r[3].at("qlio.meas.member.z_code"), members_shown ? "1,2,3" : "");
  EXPECT_EQ(r[3].at("qlio.meas.member.p_x_code"), members_shown ? "3,0,10" : "");
  EXPECT_EQ(r[3].at("qlio.meas.member.p_y_code"), members_shown ? "15,1,5" : "");
  EXPECT_EQ(r[3].at("qlio.meas.member.p_z_code"), members_shown ? "8,2,12" : "");
  // STATE_UPDATE: yaw -0.3 rad.
  EXPECT_EQ(r[4].at("qlio.t_k"), std::to_string(kDissectTkNs));
  EXPECT_NEAR(number(r[4], "qlio.pose.q_w"), std::cos(kYawRad / 2), 1e-12);
  EXPECT_NEAR(number(r[4], "qlio.pose.q_z"), -std::sin(kYawRad / 2), 1e-12);
  EXPECT_EQ(number(r[4], "qlio.pose.q_x"), 0.0);
  EXPECT_EQ(r[4].at("qlio.pose.t_x"), "1.5");
  EXPECT_EQ(r[4].at("qlio.pose.t_z"), "3.5");
  // HEARTBEAT, SCAN_DATA
  EXPECT_EQ(r[5].at("qlio.t"), std::to_string(kDissectTkNs + 5));
  EXPECT_EQ(r[6].at("qlio.scan.start"), std::to_string(kDissectTkNs - 100'000'000));
  EXPECT_EQ(r[6].at("qlio.scan.end"), std::to_string(kDissectTkNs));
  EXPECT_EQ(r[6].at("qlio.scan.codec"), "1");
  EXPECT_EQ(r[6].at("qlio.scan.payload_length"), "4");
  EXPECT_EQ(r[6].at("qlio.scan.payload"), "cafe0001");
  // END
  EXPECT_EQ(r[7].at("qlio.end.scans_replayed"), "200");
  EXPECT_EQ(r[7].at("qlio.end.scans_fused"), "198");
}

/// The conversation over classic ISO-TP (co-processor 0x7E0, host 0x7E8) with flow control.
std::string write_isotp_capture(const ScratchDir& scratch) {
  const std::string path = scratch.file("qlio-can.pcap");
  CanPcapWriter writer(path);
  int64_t t_ns = kDissectT0Ns;
  for (const Sent& sent : conversation()) {
    const uint32_t tx = sent.from_coprocessor ? 0x7E0 : 0x7E8;
    const uint32_t rx = sent.from_coprocessor ? 0x7E8 : 0x7E0;
    const std::vector<CanFrame> frames = test::isotp_frames(sent.bytes, tx, false, false);
    for (std::size_t i = 0; i < frames.size(); ++i) {
      writer.write_ns(t_ns += 250'000, frames[i]);
      if (i == 0 && frames.size() > 1)
        writer.write_ns(t_ns += 250'000, test::flow_control_frame(rx, false, false));
    }
  }
  writer.close();
  return path;
}

constexpr const char* kIsoTpArgs =
    "-o iso15765.can.ids:0x7E0,0x7E8 -d iso15765.subdissector,qlio -Y qlio";

TEST(DissectorIsoTp, ReassembledMessagesShowTheirFields) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const std::string path = write_isotp_capture(scratch);
  const std::vector<Record> records =
      dissect(scratch, path, kFields, std::string(test::kTsharkPlainCan) + " " + kIsoTpArgs);
  expect_conversation(records, false);
}

TEST(DissectorIsoTp, VerboseTreeShowsTypeScanKeysAndMemberCounts) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const std::string path = write_isotp_capture(scratch);
  const std::string config = scratch.file("wireshark-config");
  std::filesystem::create_directories(config);
  const test::CommandResult result = test::run_command(
      "WIRESHARK_CONFIG_DIR=" + config + " " + test::kTshark + " -r " + path +
          " -X lua_script:" + lua_script() + " " + test::kTsharkPlainCan + " " + kIsoTpArgs + " -V",
      scratch);
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const std::string& tree = result.out;
  // The MEASUREMENTS message of the conversation: scan 7, the worked example's two groups.
  for (const char* line :
       {"QLIO co-processor/host protocol", "Type: MEASUREMENTS (4)", "Scan id: 7",
        "Group count G: 2", "Group 0: key 0x2D, 2 members", "Group 1: key 0x7, 1 members",
        "Key: 0x0000002d", "Members: 2", "Key: 0x00000007", "Members: 1", "Measurements: 3",
        "Type: POSE_RESPONSE (3)", "Type: STATE_UPDATE (5)"}) {
    EXPECT_NE(tree.find(line), std::string::npos) << "missing '" << line << "' in\n" << tree;
  }
}

TEST(DissectorIsoTp, ShowsMeasurementMembersWhenAsked) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const std::string path = write_isotp_capture(scratch);
  const std::vector<Record> records =
      dissect(scratch, path, kFields,
              std::string(test::kTsharkPlainCan) + " " + kIsoTpArgs + " -o qlio.show_members:TRUE");
  expect_conversation(records, true);
}

/// Without a HANDSHAKE in the capture the preferences apply (defaults 12, 3, 2). A larger
/// message over CAN FD with 29-bit ids; stream bits per README: sum of 3 l_n + gamma + n (l_z +
/// 3 l_p).
TEST(DissectorIsoTp, MeasurementsOverCanFdUseThePreferenceWidths) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  protocol::Measurements m;
  m.t_k = common::Stamp::from_ns(kDissectTkNs);
  std::size_t expected_bits = 0, expected_members = 0;
  std::string keys, members;
  for (uint32_t g = 0; g < 20; ++g) {
    protocol::MeasurementGroup group{g * 25, {}};
    const uint32_t n = 1 + (g * 7) % 13;
    for (uint32_t j = 0; j < n; ++j) group.members.push_back({j % 4, {j, 4095 - j, g * 100}});
    const int log2n = static_cast<int>(std::floor(std::log2(n)));
    expected_bits += 9 + 2 * log2n + 1 + n * (2 + 36);
    expected_members += n;
    char key[16];
    std::snprintf(key, sizeof(key), "0x%08x", group.key);
    keys += (g ? "," : "") + std::string(key);
    members += (g ? "," : "") + std::to_string(n);
    m.groups.push_back(group);
  }
  const std::vector<uint8_t> bytes =
      protocol::encode(protocol::make_message(m, 9, 70), protocol::QuantizerParams{});
  const std::string path = scratch.file("qlio-canfd.pcap");
  {
    CanPcapWriter writer(path);
    std::vector<CanFrame> frames = test::isotp_frames(bytes, 0x18DA00F1, true, true);
    frames.insert(frames.begin() + 1, test::flow_control_frame(0x18DAF100, true, true));
    for (std::size_t i = 0; i < frames.size(); ++i)
      writer.write_ns(kDissectT0Ns + 1000 * i, frames[i]);
  }
  const std::vector<Record> r = dissect(scratch, path, kFields,
                                        std::string(test::kTsharkPlainCan) +
                                            " -o iso15765.can.extended_ids:0x18DA00F1,0x18DAF100 "
                                            "-d iso15765.subdissector,qlio -Y qlio");
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].at("qlio.type"), "4");
  EXPECT_EQ(r[0].at("qlio.seq"), "9");
  EXPECT_EQ(r[0].at("qlio.scan_id"), "70");
  EXPECT_EQ(r[0].at("qlio.t_k"), std::to_string(kDissectTkNs));
  EXPECT_EQ(r[0].at("qlio.meas.group_count"), "20");
  EXPECT_EQ(r[0].at("qlio.meas.group.key"), keys);
  EXPECT_EQ(r[0].at("qlio.meas.group.members"), members);
  EXPECT_EQ(r[0].at("qlio.meas.stream_bits"), std::to_string(expected_bits));
  EXPECT_EQ(r[0].at("qlio.meas.measurements"), std::to_string(expected_members));
  EXPECT_EQ(r[0].at("qlio.meas.params_frame"), "");
  EXPECT_EQ(r[0].at("_ws.expert.message"), "");
  EXPECT_EQ(bytes.size(), 18 + (expected_bits + 7) / 8);  // README's size formula, as a check
}

// ---- UART and SPI (pcapng, pseudo-header) ----

TEST(DissectorUart, ReferenceFramingMatchesThePublishedVectors) {
  // The test's own CRC-32C and COBS (capture_test_util.hpp) against published values: the
  // CRC-32C check value (links.md) and Cheshire & Baker's / Wikipedia's COBS examples.
  const std::string check = "123456789";
  EXPECT_EQ(test::reference_crc32c({reinterpret_cast<const uint8_t*>(check.data()), check.size()}),
            0xE3069283u);
  EXPECT_EQ(hex(test::reference_cobs(std::vector<uint8_t>{0x00})), "0101");
  EXPECT_EQ(hex(test::reference_cobs(std::vector<uint8_t>{0x00, 0x00})), "010101");
  EXPECT_EQ(hex(test::reference_cobs(std::vector<uint8_t>{0x11, 0x22, 0x00, 0x33})),
            "03112202"
            "33");
  EXPECT_EQ(hex(test::reference_cobs(std::vector<uint8_t>{0x11, 0x00, 0x00, 0x00})), "0211010101");
  std::vector<uint8_t> run(254);
  for (std::size_t i = 0; i < run.size(); ++i) run[i] = static_cast<uint8_t>(i + 1);
  const std::vector<uint8_t> encoded = test::reference_cobs(run);
  ASSERT_EQ(encoded.size(), 255u);  // FF + 254 bytes, no trailing empty block
  EXPECT_EQ(encoded[0], 0xFF);
  run.push_back(0xFF);  // 01 02 .. FE FF -> FF 01 .. FE 02 FF (Wikipedia's example)
  const std::vector<uint8_t> split = test::reference_cobs(run);
  ASSERT_EQ(split.size(), 257u);
  EXPECT_EQ(split[0], 0xFF);
  EXPECT_EQ(hex(std::span(split).last(2)), "02ff");
}

struct UartCapture {
  std::string path;
  std::vector<bool> crc_ok;
};

/// The conversation as UART frames, plus (last) a MEASUREMENTS frame whose CRC is wrong.
UartCapture write_uart_capture(const ScratchDir& scratch) {
  UartCapture capture{scratch.file("qlio-uart.pcapng"), {}};
  PcapngWriter writer(capture.path);
  const uint32_t iface = writer.add_interface(kLinkTypeUart, "uart0");
  int64_t t_ns = kDissectT0Ns;
  std::vector<Sent> sent = conversation();
  sent.push_back({sent[3].bytes, true});
  for (std::size_t i = 0; i < sent.size(); ++i) {
    const bool corrupt = i + 1 == sent.size();
    LinkCapturePacket packet;
    packet.kind = CaptureLinkKind::kUart;
    packet.direction = sent[i].from_coprocessor ? CaptureDirection::kCoprocessorToHost
                                                : CaptureDirection::kHostToCoprocessor;
    packet.flags = corrupt ? kCaptureFlagAltered : kCaptureFlagCrcOk;
    packet.wire = test::reference_uart_frame(sent[i].bytes, corrupt ? 0x100 : 0);
    writer.write_packet(iface, t_ns += 1'000'000, encode_link_packet(packet));
    capture.crc_ok.push_back(!corrupt);
  }
  writer.close();
  return capture;
}

TEST(DissectorUart, DecodesCobsChecksCrcAndShowsTheMessages) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const UartCapture capture = write_uart_capture(scratch);
  std::vector<std::string> fields = kFields;
  for (const char* f : {"qlio_link.version", "qlio_link.kind", "qlio_link.direction",
                        "qlio_link.flags.crc_ok", "qlio_link.flags.altered", "qlio_link.crc_valid",
                        "qlio_link.payload_length", "qlio_link.length"}) {
    fields.push_back(f);
  }
  std::vector<Record> r = dissect(scratch, capture.path, fields, "");
  const std::vector<Sent> sent = conversation();
  const std::size_t n = sent.size();  // the conversation, then a corrupt copy of MEASUREMENTS
  ASSERT_EQ(r.size(), n + 1);
  for (std::size_t i = 0; i < r.size(); ++i) {
    SCOPED_TRACE("packet " + std::to_string(i));
    EXPECT_EQ(r[i].at("qlio_link.version"), "1");
    EXPECT_EQ(r[i].at("qlio_link.kind"), "1");
    EXPECT_EQ(r[i].at("qlio_link.crc_valid"), capture.crc_ok[i] ? "1" : "0");
    EXPECT_EQ(r[i].at("qlio_link.flags.crc_ok"), capture.crc_ok[i] ? "1" : "0");
    EXPECT_EQ(r[i].at("qlio_link.flags.altered"), capture.crc_ok[i] ? "0" : "1");
  }
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_EQ(r[i].at("qlio_link.direction"), sent[i].from_coprocessor ? "0" : "1") << i;
    EXPECT_EQ(r[i].at("qlio_link.payload_length"), std::to_string(sent[i].bytes.size())) << i;
    EXPECT_EQ(r[i].at("qlio_link.length"),
              std::to_string(test::reference_uart_frame(sent[i].bytes).size()))
        << i;
  }
  EXPECT_EQ(r[n].at("_ws.expert.message"), "CRC-32C mismatch");
  EXPECT_EQ(r[n].at("qlio.type"), "4");  // still dissected, flagged
  r.pop_back();
  expect_conversation(r, false);
}

/// A MEASUREMENTS body above 254 bytes needs several COBS blocks; the float32 encoding is chosen
/// by the HANDSHAKE before it.
TEST(DissectorUart, Float32MeasurementsAfterAFloatHandshake) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  protocol::QuantizerParams params;
  params.encoding = protocol::MeasurementEncoding::kFloat32;
  protocol::Measurements m;
  m.t_k = common::Stamp::from_ns(kDissectTkNs);
  for (int i = 0; i < 12; ++i) {
    protocol::FloatMeasurement f;
    f.p_lidar = Eigen::Vector3f(1.5f * i, -0.25f * i, 8.0f);
    f.normal_world = Eigen::Vector3f(0.f, 0.6f, 0.8f);
    f.residual_m = 0.03125f * i;
    m.floats.push_back(f);
  }
  const std::vector<uint8_t> handshake =
      protocol::encode(protocol::make_message(protocol::Handshake{params}, 1, 0), params);
  const std::vector<uint8_t> measurements =
      protocol::encode(protocol::make_message(m, 2, 5), params);
  ASSERT_GT(measurements.size(), 254u);
  const std::string path = scratch.file("float.pcapng");
  {
    PcapngWriter writer(path);
    const uint32_t iface = writer.add_interface(kLinkTypeUart, "uart0");
    for (const auto* bytes : {&handshake, &measurements}) {
      LinkCapturePacket packet{CaptureLinkKind::kUart,
                               CaptureDirection::kCoprocessorToHost,
                               kCaptureFlagCrcOk,
                               test::reference_uart_frame(*bytes),
                               {}};
      writer.write_packet(iface, kDissectT0Ns, encode_link_packet(packet));
    }
  }
  const std::vector<Record> r =
      dissect(scratch, path,
              {"qlio.type", "qlio.meas.count", "qlio.meas.p_x", "qlio.meas.p_y", "qlio.meas.n_z",
               "qlio.meas.residual_m", "qlio.meas.measurements", "qlio_link.crc_valid",
               "_ws.expert.message"},
              "");
  ASSERT_EQ(r.size(), 2u);
  EXPECT_EQ(r[1].at("qlio.type"), "4");
  EXPECT_EQ(r[1].at("qlio.meas.count"), "12");
  EXPECT_EQ(r[1].at("qlio.meas.measurements"), "12");
  EXPECT_EQ(r[1].at("qlio_link.crc_valid"), "1");
  EXPECT_EQ(r[1].at("_ws.expert.message"), "");
  std::string p_x, residual;
  for (int i = 0; i < 12; ++i) {
    char buffer[32];
    std::snprintf(buffer, sizeof(buffer), "%s%g", i ? "," : "", 1.5 * i);
    p_x += buffer;
    std::snprintf(buffer, sizeof(buffer), "%s%g", i ? "," : "", 0.03125 * i);
    residual += buffer;
  }
  EXPECT_EQ(r[1].at("qlio.meas.p_x"), p_x);
  EXPECT_EQ(r[1].at("qlio.meas.residual_m"), residual);
}

TEST(DissectorUart, ReportsTruncatedAndTrailingMessagesAndBadCobs) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const std::vector<Sent> sent = conversation();
  std::vector<uint8_t> truncated = sent[3].bytes;  // worked example: 26 bytes
  truncated.resize(23);                            // the stream keeps 40 bits: group 1's key cut
  std::vector<uint8_t> trailing = sent[1].bytes;
  trailing.push_back(0xAA);
  trailing.push_back(0xBB);
  std::vector<uint8_t> bad_prior = sent[2].bytes;  // POSE_RESPONSE with two motion samples
  const std::size_t l22 = 8 + 16 + 2 * 56 + 1 + 2 * 28 + 1 + 4 * 5;  // L(2, 2), the 6th entry
  ASSERT_LT(l22, bad_prior.size());
  bad_prior[l22] |= 0x80;                              // 3 -> -3
  std::vector<uint8_t> bad_extrinsic = sent[0].bytes;  // HANDSHAKE, T_body_lidar at byte 46
  bad_extrinsic[8 + 38] ^= 0x40;                       // R(0, 0): cos 0.3 -> about 9e307
  std::vector<uint8_t> bad_end = sent[7].bytes;        // END 200 replayed, 198 fused
  bad_end[8 + 7] = 201;                                // 201 fused
  const std::string path = scratch.file("bad.pcapng");
  {
    PcapngWriter writer(path);
    const uint32_t iface = writer.add_interface(kLinkTypeUart, "uart0");
    auto put = [&](std::vector<uint8_t> wire) {
      LinkCapturePacket packet{
          CaptureLinkKind::kUart, CaptureDirection::kCoprocessorToHost, 0, std::move(wire), {}};
      writer.write_packet(iface, kDissectT0Ns, encode_link_packet(packet));
    };
    put(test::reference_uart_frame(sent[0].bytes));  // HANDSHAKE: l_p 4, l_n 2, l_z 2
    put(test::reference_uart_frame(truncated));
    put(test::reference_uart_frame(trailing));
    put({0x05, 0x11, 0x22, 0x00});  // code 5 needs 4 more bytes
    writer.write_packet(iface, kDissectT0Ns,
                        std::vector<uint8_t>{1, 1, 0, 0, 0, 0, 0, 9});  // length
    put(test::reference_uart_frame(bad_prior));
    put(test::reference_uart_frame(bad_extrinsic));
    put(test::reference_uart_frame(bad_end));
  }
  const std::vector<Record> r =
      dissect(scratch, path, {"qlio.type", "_ws.expert.message", "qlio.trailing"}, "");
  ASSERT_EQ(r.size(), 8u);
  // The messages the C++ decoder gives for the same bytes.
  EXPECT_EQ(r[6].at("_ws.expert.message"), "T_body_lidar rotation is not orthonormal with det +1");
  EXPECT_THAT(protocol::decode(bad_extrinsic, {}).error,
              ::testing::HasSubstr("HANDSHAKE: T_body_lidar rotation is not orthonormal"));
  EXPECT_EQ(r[7].at("_ws.expert.message"), "201 scans fused of 200 replayed");
  EXPECT_EQ(protocol::decode(bad_end, {}).error, "END: 201 scans fused of 200 replayed");
  EXPECT_EQ(r[5].at("_ws.expert.message"), "prior_pose_sqrt_cov diagonal 2 is not positive");
  EXPECT_EQ(r[0].at("_ws.expert.message"), "");
  EXPECT_EQ(r[1].at("_ws.expert.message"), "MEASUREMENTS: group 1 truncated in the key");
  EXPECT_EQ(r[2].at("_ws.expert.message"), "2 trailing bytes");
  EXPECT_EQ(r[2].at("qlio.trailing"), "aabb");
  EXPECT_EQ(r[3].at("_ws.expert.message"), "code 0x05 at byte 0 points past the end");
  EXPECT_EQ(r[3].at("qlio.type"), "");
  EXPECT_EQ(r[4].at("_ws.expert.message"), "unknown version or kind, or length mismatch");
}

TEST(DissectorSpi, ParsesSegmentsAndReassemblesMessagesPerDirection) {
  QLIO_SKIP_WITHOUT_TSHARK("it runs the dissector under test");
  ScratchDir scratch;
  const std::string path = scratch.file("spi.pcapng");
  // 64-byte transfers carry 56 payload bytes. MISO (co-processor -> host: the host masters)
  // carries the HANDSHAKE (its widths decode the MEASUREMENTS) and the MEASUREMENTS message;
  // MOSI (host -> co-processor) the POSE_RESPONSE and the STATE_UPDATE. One
  // transfer carries a segment each way. A HEARTBEAT on UART in between checks that the
  // interfaces keep their own dissection.
  constexpr std::size_t kTransferBytes = 64;
  const std::vector<Sent> sent = conversation();
  struct Side {
    std::vector<std::vector<uint8_t>> transfers;
    std::vector<std::size_t> ends;  ///< message index ending in each transfer, or -1
    uint8_t seq = 0;
  };
  auto add = [&](Side& side, const std::vector<uint8_t>& message, std::size_t index) {
    const std::size_t capacity = spi_payload_capacity(kTransferBytes);
    const std::size_t n = spi_segment_count(message.size(), kTransferBytes);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t from = i * capacity;
      const std::size_t to = std::min(message.size(), from + capacity);
      const uint8_t flags = (i == 0 ? kSpiStatusStart : 0) | (i + 1 == n ? kSpiStatusEnd : 0);
      side.transfers.push_back(encode_spi_segment(
          flags, side.seq++, std::span<const uint8_t>(message.data() + from, to - from),
          kTransferBytes));
      side.ends.push_back(i + 1 == n ? index : std::size_t(-1));
    }
  };
  Side miso, mosi;
  add(miso, sent[0].bytes, 0);  // HANDSHAKE
  add(miso, sent[3].bytes, 3);  // MEASUREMENTS
  add(mosi, sent[2].bytes, 2);  // POSE_RESPONSE
  add(mosi, sent[4].bytes, 4);  // STATE_UPDATE
  for (std::size_t index : {2, 4}) {
    ASSERT_GE(spi_segment_count(sent[index].bytes.size(), kTransferBytes), 2u)
        << "message " << index << " should need more than one 56-byte segment";
  }
  const std::size_t transfers = std::max(miso.transfers.size(), mosi.transfers.size());
  {
    PcapngWriter writer(path);
    const uint32_t spi = writer.add_interface(kLinkTypeSpi, "spi0");
    const uint32_t uart = writer.add_interface(kLinkTypeUart, "uart0");
    for (std::size_t i = 0; i < transfers; ++i) {
      LinkCapturePacket packet;
      packet.kind = CaptureLinkKind::kSpi;
      packet.direction = CaptureDirection::kHostToCoprocessor;
      packet.wire =
          i < mosi.transfers.size() ? mosi.transfers[i] : spi_idle_transfer(kTransferBytes);
      packet.miso =
          i < miso.transfers.size() ? miso.transfers[i] : spi_idle_transfer(kTransferBytes);
      writer.write_packet(spi, kDissectT0Ns + 1000 * static_cast<int64_t>(i),
                          encode_link_packet(packet));
    }
    writer.write_packet(uart, kDissectT0Ns + 1'000'000,
                        encode_link_packet({CaptureLinkKind::kUart,
                                            CaptureDirection::kCoprocessorToHost,
                                            kCaptureFlagCrcOk,
                                            test::reference_uart_frame(sent[5].bytes),
                                            {}}));
    // A transfer whose MISO segment has a flipped payload bit: CRC mismatch, nothing decoded.
    LinkCapturePacket bad;
    bad.kind = CaptureLinkKind::kSpi;
    bad.direction = CaptureDirection::kHostToCoprocessor;
    bad.wire = spi_idle_transfer(kTransferBytes);
    bad.miso = encode_spi_segment(kSpiStatusStart | kSpiStatusEnd, miso.seq, sent[5].bytes,
                                  kTransferBytes);
    bad.miso[kSpiHeaderBytes + 3] ^= 0x10;
    writer.write_packet(spi, kDissectT0Ns + 2'000'000, encode_link_packet(bad));
  }
  const std::vector<Record> r =
      dissect(scratch, path,
              {"qlio_link.kind", "qlio_link.direction", "qlio_link.length", "qlio_link.spi.side",
               "qlio_link.spi.seq", "qlio_link.spi.crc_valid", "qlio_link.spi.message_length",
               "qlio_link.spi.message_segments", "qlio.type", "qlio.scan_id", "qlio.meas.group.key",
               "qlio.meas.group.members", "_ws.expert.message"},
              "");
  ASSERT_EQ(r.size(), transfers + 2);
  auto join = [](const std::vector<std::string>& parts) {
    std::string out;
    for (const auto& p : parts) out += (out.empty() ? "" : ",") + p;
    return out;
  };
  for (std::size_t i = 0; i < transfers; ++i) {
    SCOPED_TRACE("transfer " + std::to_string(i));
    EXPECT_EQ(r[i].at("qlio_link.kind"), "2");
    EXPECT_EQ(r[i].at("qlio_link.direction"), "1");
    EXPECT_EQ(r[i].at("qlio_link.length"), std::to_string(kTransferBytes));
    EXPECT_EQ(r[i].at("qlio_link.spi.side"), "MOSI,MISO");
    EXPECT_EQ(r[i].at("_ws.expert.message"), "");
    std::vector<std::string> seqs, lengths, segments, types;
    std::size_t ended_measurements = 0;
    for (const Side* side : {&mosi, &miso}) {
      if (i >= side->transfers.size()) continue;
      seqs.push_back(std::to_string(i));
      const std::size_t index = side->ends[i];
      if (index == std::size_t(-1)) continue;
      lengths.push_back(std::to_string(sent[index].bytes.size()));
      segments.push_back(
          std::to_string(spi_segment_count(sent[index].bytes.size(), kTransferBytes)));
      types.push_back(
          std::to_string(static_cast<int>(protocol::decode_header(sent[index].bytes)->type)));
      if (index == 3) ++ended_measurements;
    }
    EXPECT_EQ(r[i].at("qlio_link.spi.seq"), join(seqs));
    EXPECT_EQ(r[i].at("qlio_link.spi.message_length"), join(lengths));
    EXPECT_EQ(r[i].at("qlio_link.spi.message_segments"), join(segments));
    EXPECT_EQ(r[i].at("qlio.type"), join(types));
    if (ended_measurements) {
      EXPECT_EQ(r[i].at("qlio.meas.group.key"), "0x0000002d,0x00000007");
      EXPECT_EQ(r[i].at("qlio.meas.group.members"), "2,1");
    }
  }
  EXPECT_EQ(r[transfers].at("qlio_link.kind"), "1");
  EXPECT_EQ(r[transfers].at("qlio.type"), "6");
  const Record& corrupted = r[transfers + 1];
  EXPECT_EQ(corrupted.at("qlio_link.spi.crc_valid"), "0");
  EXPECT_EQ(corrupted.at("qlio.type"), "");
  EXPECT_EQ(corrupted.at("_ws.expert.message"), "CRC-32C mismatch");
}

}  // namespace
}  // namespace qlio::link
