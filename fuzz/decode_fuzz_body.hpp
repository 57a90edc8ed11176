#pragma once

// The decode fuzz property, shared by the libFuzzer target (fuzz/decode_fuzzer.cpp) and the
// deterministic gtest that runs it under any compiler (tests/protocol/fuzz_regression_test.cpp).

#include <cstddef>
#include <cstdint>
#include <exception>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "protocol/codec.hpp"

namespace qlio::protocol::fuzz {

/// The handshake agreements every input is decoded under.
inline std::vector<QuantizerParams> fuzz_params() {
  QuantizerParams defaults;  // l_p 12, l_n 3, l_z 2, kNormal, quantized
  QuantizerParams tiny;
  tiny.l_p = 1;
  tiny.l_n = 1;
  tiny.l_z = 1;
  tiny.r_thr_m = 0.05;
  tiny.mode = RqMode::kResidualVector;
  QuantizerParams saturating;  // a gate beyond the quantizer's range
  saturating.r_thr_m = 0.04;
  saturating.r_gate_m = 0.1;
  QuantizerParams wide;
  wide.l_p = 16;
  wide.l_n = 8;
  wide.l_z = 8;
  QuantizerParams floats;
  floats.encoding = MeasurementEncoding::kFloat32;
  return {defaults, tiny, wide, floats, saturating};
}

/// The fuzz property for one input under one params: decode never crashes; a failure carries an
/// error; a success re-encodes (no throw) to the very same bytes, except for the pose-carrying
/// types (a pose crosses as a quaternion, so its re-encoding may differ in the last bits), whose
/// re-encoding must decode to an equivalent message. Returns "" when the property holds, else what
/// broke. `decoded` (optional) counts successful decodes.
inline std::string check_input(std::span<const uint8_t> data, const QuantizerParams& params,
                               std::size_t* decoded = nullptr) {
  const DecodeResult result = decode(data, params);
  if (!result) return result.error.empty() ? "decode failed without an error" : "";
  if (decoded != nullptr) ++*decoded;
  std::vector<uint8_t> again;
  try {
    again = encode(*result.message, params);
  } catch (const std::exception& e) {
    return std::string("re-encoding a decoded message threw: ") + e.what();
  }
  const MessageType type = type_of(result.message->body);
  if (type != MessageType::kPoseResponse && type != MessageType::kStateUpdate) {
    if (!std::equal(again.begin(), again.end(), data.begin(), data.end())) {
      return "re-encoding differs from the input (" + std::string(to_string(type)) + ")";
    }
    return "";
  }
  const DecodeResult second = decode(again, params);
  if (!second) return "re-encoding does not decode: " + second.error;
  if (!equivalent(*result.message, *second.message)) return "re-encoding decodes differently";
  return "";
}

/// check_input under every fuzz_params(); the first failure, or "".
inline std::string check_input_all(std::span<const uint8_t> data, std::size_t* decoded = nullptr) {
  for (const QuantizerParams& params : fuzz_params()) {
    std::string failure = check_input(data, params, decoded);
    if (!failure.empty()) return failure;
  }
  return "";
}

/// Valid encoded messages of every type (the fuzz seed corpus and the gtest's mutation bases).
inline std::vector<std::vector<uint8_t>> seed_messages() {
  std::vector<std::vector<uint8_t>> seeds;
  const std::vector<QuantizerParams> all = fuzz_params();
  auto add = [&](Body body, const QuantizerParams& params, uint16_t seq) {
    Message m;
    m.header.type = type_of(body);
    m.header.seq = seq;
    m.header.scan_id = 42;
    m.body = std::move(body);
    seeds.push_back(encode(m, params));
  };
  QuantizerParams hs = all[1];
  add(Handshake{hs}, all[0], 1);
  add(Handshake{all[4]}, all[0], 7);  // with a residual gate beyond r_thr
  QuantizerParams dithered;           // HANDSHAKE byte 29 set (protocol v5)
  dithered.dither = true;
  add(Handshake{dithered}, all[0], 9);
  Handshake acknowledged{hs, 0x1234, 0x5678, Eigen::Isometry3d::Identity()};  // v6: the sessions
  acknowledged.T_body_lidar.translation() = Eigen::Vector3d(0.1, 0.0, -0.2);  // and the extrinsic
  acknowledged.data_fingerprint = 0x0123456789ABCDEF;                         // v7: the data
  add(acknowledged, all[0], 10);
  add(End{200, 199}, all[0], 11);
  add(PoseRequest{common::Stamp{1'700'000'000'123'456'789}}, all[0], 2);
  PoseResponse response;
  response.t_k = common::Stamp{2'000'000'000};
  response.t_prev = common::Stamp{1'900'000'000};
  response.T_prev_k.linear() =
      Eigen::AngleAxisd(0.1, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  response.T_prev_k.translation() = Eigen::Vector3d(0.5, -0.25, 0.125);
  response.T_world_body_prev.linear() =
      Eigen::AngleAxisd(2.5, Eigen::Vector3d(0, 0, 1)).toRotationMatrix();
  response.T_world_body_prev.translation() = Eigen::Vector3d(10, 20, -3);
  response.motion = {{50'000, {0.01f, 0.02f, -0.03f}, {-0.4f, 0.05f, 0.f}}};
  add(response, all[0], 3);
  Matrix6f L = Matrix6f::Zero();  // a prior spread: 2 cm and 1 mrad, some correlation
  L.diagonal() << 0.02f, 0.02f, 0.01f, 1e-3f, 1e-3f, 2e-3f;
  L(2, 0) = 0.005f;
  L(5, 1) = -1e-4f;
  response.prior_pose_sqrt_cov = L;
  add(response, all[0], 8);
  StateUpdate update;
  update.t_k = common::Stamp{2'000'000'000};
  update.T_world_body = response.T_world_body_prev;
  add(update, all[0], 4);
  add(Heartbeat{common::Stamp{-5}}, all[0], 5);
  ScanData scan;
  scan.start = common::Stamp{100};
  scan.end = common::Stamp{200};
  scan.codec = ScanCodec::kInt8MinMax;
  scan.payload = {1, 2, 3, 4, 5, 250};
  add(scan, all[0], 6);
  // Quantized measurements under each quantized params; codes chosen to fit the narrowest.
  for (std::size_t i = 0; i < 3; ++i) {
    const QuantizerParams& p = all[i];
    Measurements m;
    m.t_k = common::Stamp{3'000'000'000};
    const uint32_t key_mask = (uint32_t{1} << (3 * p.l_n)) - 1;
    const uint32_t p_mask = (uint32_t{1} << p.l_p) - 1;
    const uint32_t z_mask = (uint32_t{1} << p.l_z) - 1;
    const std::size_t sizes[] = {1, 2, 3, 7};
    for (std::size_t g = 0; g < 4; ++g) {
      MeasurementGroup group;
      group.key = static_cast<uint32_t>(g * 5 + 1) & key_mask;  // 1, 6, 3, 0 when l_n = 1
      for (std::size_t j = 0; j < sizes[g]; ++j) {
        QuantizedMember member;
        member.z_code = static_cast<uint32_t>(j + g) & z_mask;
        for (uint32_t k = 0; k < 3; ++k) {
          member.p_code[k] = static_cast<uint32_t>(j * 1009 + g * 97 + k * 31) & p_mask;
        }
        group.members.push_back(member);
      }
      m.groups.push_back(group);
    }
    add(m, p, static_cast<uint16_t>(10 + i));
  }
  Measurements empty;
  empty.t_k = common::Stamp{7};
  add(empty, all[0], 20);
  Measurements floats;
  floats.t_k = common::Stamp{4'000'000'000};
  for (int i = 0; i < 3; ++i) {
    FloatMeasurement f;
    f.p_lidar = Eigen::Vector3f(1.5f * i, -2.f, 0.25f);
    f.normal_world = Eigen::Vector3f(0.f, 0.6f, 0.8f);
    f.residual_m = 0.01f * i;
    floats.floats.push_back(f);
  }
  add(floats, all[3], 30);
  return seeds;
}

}  // namespace qlio::protocol::fuzz
