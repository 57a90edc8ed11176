#include "protocol/codec.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <bit>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "protocol/bitstream.hpp"

namespace qlio::protocol {
namespace {

using ::testing::AnyOf;
using ::testing::HasSubstr;
using Bytes = std::vector<uint8_t>;

Message make(Body body, uint16_t seq = 0x0102, uint32_t scan_id = 7) {
  Message m;
  m.header.type = type_of(body);
  m.header.seq = seq;
  m.header.scan_id = scan_id;
  m.body = std::move(body);
  return m;
}

/// The README's worked example: l_p 4, l_n 2, l_z 2.
QuantizerParams tiny_params() {
  QuantizerParams p;
  p.l_p = 4;
  p.l_n = 2;
  p.l_z = 2;
  return p;
}

Measurements tiny_measurements() {
  Measurements m;
  m.t_k = common::Stamp{1000};
  m.groups.push_back({0x2D, {{1, {3, 15, 8}}, {2, {0, 1, 2}}}});
  m.groups.push_back({0x07, {{3, {10, 5, 12}}}});
  return m;
}

// Hand-packed: key 101101, gamma(2) 010, [01 0011 1111 1000], [10 0000 0001 0010],
// key 000111, gamma(1) 1, [11 1010 0101 1100]: 58 bits, 6 zero pad bits.
const Bytes kTinyMeasurements = {
    0x07, 0x04, 0x01, 0x02, 0x00, 0x00, 0x00, 0x07,  // header: v7, MEASUREMENTS, seq, scan 7
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x03, 0xE8,  // t_k = 1000 ns
    0x00, 0x02,                                      // 2 groups
    0xB5, 0x27, 0xF1, 0x00, 0x90, 0xFE, 0x97, 0x00,  // the bit-packed groups
};

std::string decode_error(const Bytes& bytes, const QuantizerParams& params) {
  const DecodeResult r = decode(bytes, params);
  EXPECT_FALSE(r) << "decoded although invalid";
  EXPECT_FALSE(r.error.empty());
  return r.error;
}

TEST(Codec, TinyMeasurementsMatchTheHandPackedBytes) {
  const Bytes bytes = encode(make(tiny_measurements()), tiny_params());
  EXPECT_EQ(bytes, kTinyMeasurements);
  const DecodeResult r = decode(kTinyMeasurements, tiny_params());
  ASSERT_TRUE(r) << r.error;
  EXPECT_EQ(r.message->header, make(tiny_measurements()).header);
  EXPECT_EQ(std::get<Measurements>(r.message->body), tiny_measurements());
  EXPECT_EQ(measurement_count(tiny_measurements()), 3u);
  EXPECT_EQ(quantized_stream_bits(tiny_measurements(), tiny_params()), 58u);
}

TEST(Codec, HeartbeatBytes) {
  const Bytes bytes = encode(make(Heartbeat{common::Stamp{-2}}, 5, 9), {});
  EXPECT_EQ(bytes, (Bytes{0x07, 0x06, 0x00, 0x05, 0x00, 0x00, 0x00, 0x09, 0xFF, 0xFF, 0xFF, 0xFF,
                          0xFF, 0xFF, 0xFF, 0xFE}));
}

TEST(Codec, HandshakeBytesAndRoundTrip) {
  QuantizerParams p;  // l_p 12, l_n 3, l_z 2, r_max 200, r_thr 0.08
  p.mode = RqMode::kResidualVector;
  p.encoding = MeasurementEncoding::kFloat32;
  p.r_gate_m = 0.1;
  Handshake hs{p, 0x01020304, 0xA0B0C0D0, Eigen::Isometry3d::Identity(), 0x0102030405060708};
  hs.T_body_lidar.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).matrix();
  hs.T_body_lidar.translation() = Eigen::Vector3d(0.05, -0.5, 0.125);
  const Bytes bytes = encode(make(hs, 1, 0), {});
  ASSERT_EQ(bytes.size(), 8u + 30u + 8u + 96u + 8u);
  EXPECT_EQ(Bytes(bytes.begin(), bytes.begin() + 46),
            (Bytes{0x07, 0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00,  // header
                   0x0C, 0x03, 0x02,                                // l_p l_n l_z
                   0x40, 0x69, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,  // 200.0
                   0x3F, 0xB4, 0x7A, 0xE1, 0x47, 0xAE, 0x14, 0x7B,  // 0.08
                   0x3F, 0xB9, 0x99, 0x99, 0x99, 0x99, 0x99, 0x9A,  // gate 0.1
                   0x01, 0x01, 0x00,                                // mode, encoding, dither
                   0x01, 0x02, 0x03, 0x04,                          // co-processor session
                   0xA0, 0xB0, 0xC0, 0xD0}));                       // host session
  // T_body_lidar: 12 f64, row-major [R | t].
  BitReader extrinsic(std::span<const uint8_t>(bytes).subspan(46));
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 4; ++col) {
      EXPECT_EQ(*extrinsic.read_f64(), hs.T_body_lidar.matrix()(row, col)) << row << col;
    }
  }
  EXPECT_EQ(Bytes(bytes.end() - 8, bytes.end()),
            (Bytes{0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08}))
      << "the data fingerprint, u64 big-endian";
  const DecodeResult r = decode(bytes, QuantizerParams{});
  ASSERT_TRUE(r) << r.error;
  EXPECT_EQ(std::get<Handshake>(r.message->body), hs) << "exact, the extrinsic included";

  QuantizerParams dithered;  // kNormal
  dithered.dither = true;
  Bytes with_dither = encode(make(Handshake{dithered}, 1, 0), {});
  ASSERT_EQ(with_dither.size(), 8u + 30u + 8u + 96u + 8u);
  EXPECT_EQ(with_dither[8 + 29], 0x01);
  const DecodeResult d = decode(with_dither, QuantizerParams{});
  ASSERT_TRUE(d) << d.error;
  EXPECT_EQ(std::get<Handshake>(d.message->body).params, dithered);
  with_dither[8 + 29] = 2;
  EXPECT_EQ(decode_error(with_dither, {}), "HANDSHAKE: dither flag 2 is not 0 or 1");
  dithered.mode = RqMode::kResidualVector;  // the dither needs the signed residual
  EXPECT_THROW(encode(make(Handshake{dithered}, 1, 0), {}), std::invalid_argument);
}

Eigen::Isometry3d pose(double angle, const Eigen::Vector3d& axis, const Eigen::Vector3d& t) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
  T.translation() = t;
  return T;
}

void expect_same_pose(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  EXPECT_EQ(a.translation(), b.translation());
  EXPECT_LE((a.linear() - b.linear()).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_EQ(b.matrix().row(3), Eigen::RowVector4d(0, 0, 0, 1));
}

TEST(Codec, EveryTypeRoundTripsWithItsExactSize) {
  PoseResponse response;
  response.t_k = common::Stamp{2'000'000'000};
  response.t_prev = common::Stamp{1'900'000'000};
  response.T_prev_k = pose(0.1, {1, 2, 3}, {0.5, -0.25, 0.125});
  response.T_world_body_prev = pose(3.0, {0, -1, 0.2}, {10, 20, -3});  // w < 0 case
  response.motion = {{75'000, {0.01f, -0.02f, 0.003f}, {-0.9f, 0.01f, 0.f}},
                     {25'000, {0.001f, 0.f, -1e-4f}, {-0.3f, 0.f, 1e-3f}}};
  Matrix6f L = Matrix6f::Zero();
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j <= i; ++j) L(i, j) = i == j ? 1e-3f * static_cast<float>(i + 1) : -1e-5f * j;
  }
  response.prior_pose_sqrt_cov = L;
  StateUpdate update{common::Stamp{5}, pose(-2.0, {1, 0, 0}, {1e5, -1e-7, 0})};
  ScanData scan{common::Stamp{100}, common::Stamp{200}, ScanCodec::kDraco, {9, 8, 7}};
  Measurements floats;
  floats.t_k = common::Stamp{77};
  floats.floats.push_back({{1.5f, -2.f, 0.25f}, {0.f, 0.6f, 0.8f}, -0.01f});
  floats.floats.push_back({{100.f, 0.f, -3.f}, {1.f, 0.f, 0.f}, 0.07f});
  QuantizerParams float_params;
  float_params.encoding = MeasurementEncoding::kFloat32;

  struct Case {
    Message message;
    QuantizerParams params;
    std::size_t size;
  };
  const Case cases[] = {
      {make(Handshake{tiny_params()}), {}, 8 + 3 + 24 + 3 + 8 + 96 + 8},
      {make(End{200, 198}), {}, 8 + 8},
      {make(PoseRequest{common::Stamp{1'700'000'000'123'456'789}}), {}, 16},
      {make(response), {}, 8 + 16 + 2 * 56 + 1 + 2 * 28 + 1 + 21 * 4},
      {make(PoseResponse{}), {}, 8 + 16 + 2 * 56 + 1 + 1},
      {make(tiny_measurements()), tiny_params(), 26},
      {make(floats), float_params, 8 + 12 + 2 * 28},
      {make(Measurements{common::Stamp{3}, {}, {}}), {}, 8 + 10},
      {make(update), {}, 8 + 8 + 56},
      {make(Heartbeat{common::Stamp{123}}), {}, 16},
      {make(scan), {}, 8 + 21 + 3},
  };
  for (const Case& c : cases) {
    const Bytes bytes = encode(c.message, c.params);
    EXPECT_EQ(bytes.size(), c.size) << to_string(c.message.header.type);
    const DecodeResult r = decode(bytes, c.params);
    ASSERT_TRUE(r) << r.error;
    EXPECT_TRUE(equivalent(c.message, *r.message)) << to_string(c.message.header.type);
  }
  const Bytes bytes = encode(make(response), {});
  const DecodeResult decoded = decode(bytes, {});
  ASSERT_TRUE(decoded) << decoded.error;
  const auto& got = std::get<PoseResponse>(decoded.message->body);
  EXPECT_EQ(got.t_k, response.t_k);
  EXPECT_EQ(got.t_prev, response.t_prev);
  expect_same_pose(response.T_prev_k, got.T_prev_k);
  expect_same_pose(response.T_world_body_prev, got.T_world_body_prev);
  EXPECT_EQ(got.motion, response.motion);  // f32 both ways: exact
  ASSERT_TRUE(got.prior_pose_sqrt_cov);
  EXPECT_EQ(*got.prior_pose_sqrt_cov, L);  // f32 both ways, the zero upper part implied
  EXPECT_FALSE(std::get<PoseResponse>(decode(encode(make(PoseResponse{}), {}), {}).message->body)
                   .prior_pose_sqrt_cov);
  // the quaternion goes out with w >= 0
  BitReader r(std::span<const uint8_t>(bytes).subspan(24 + 56));
  EXPECT_GE(*r.read_f64(), 0.0);
}

TEST(Codec, EveryTruncationAndEveryAppendedByteIsRejected) {
  QuantizerParams float_params;
  float_params.encoding = MeasurementEncoding::kFloat32;
  Measurements floats;
  floats.floats.push_back({});
  PoseResponse with_motion;
  with_motion.t_k = common::Stamp{100'000'000};
  with_motion.motion = {{60'000, {0.1f, 0.f, 0.f}, {1.f, 2.f, 3.f}}};
  with_motion.prior_pose_sqrt_cov = Matrix6f::Identity();
  const std::pair<Message, QuantizerParams> cases[] = {
      {make(Handshake{}), {}},
      {make(End{7, 7}), {}},
      {make(PoseRequest{common::Stamp{1}}), {}},
      {make(PoseResponse{}), {}},
      {make(with_motion), {}},
      {make(tiny_measurements()), tiny_params()},
      {make(Measurements{}), {}},
      {make(floats), float_params},
      {make(StateUpdate{}), {}},
      {make(Heartbeat{}), {}},
      {make(ScanData{common::Stamp{1}, common::Stamp{2}, ScanCodec::kFloat32, {1, 2, 3}}), {}},
  };
  for (const auto& [message, params] : cases) {
    const Bytes bytes = encode(message, params);
    ASSERT_TRUE(decode(bytes, params)) << to_string(message.header.type);
    for (std::size_t n = 0; n < bytes.size(); ++n) {
      const Bytes prefix(bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(n));
      EXPECT_FALSE(decode(prefix, params).error.empty())
          << to_string(message.header.type) << " prefix " << n;
    }
    for (uint8_t extra : {0x00, 0x5A}) {
      Bytes longer = bytes;
      longer.push_back(extra);
      EXPECT_THAT(decode_error(longer, params),
                  AnyOf(HasSubstr("trailing"), HasSubstr("bytes present")))
          << to_string(message.header.type);
    }
  }
}

TEST(Codec, TruncationErrorsNameTheField) {
  Bytes cut(kTinyMeasurements.begin(), kTinyMeasurements.begin() + 18 + 6);  // 48 stream bits
  EXPECT_EQ(decode_error(cut, tiny_params()), "MEASUREMENTS: group 1 truncated in member 0");
  cut.resize(18 + 4);  // 32 bits: group 0's member 1 ends at bit 37
  EXPECT_EQ(decode_error(cut, tiny_params()), "MEASUREMENTS: group 0 truncated in member 1");
  cut.resize(18);
  EXPECT_EQ(decode_error(cut, tiny_params()), "MEASUREMENTS: group 0 truncated in key");
  cut.resize(12);
  EXPECT_EQ(decode_error(cut, tiny_params()), "MEASUREMENTS: truncated in t_k");
  cut.resize(5);
  EXPECT_EQ(decode_error(cut, tiny_params()), "header truncated: 5 of 8 bytes");
}

TEST(Codec, RejectsBadVersionAndType) {
  Bytes bytes = kTinyMeasurements;
  bytes[0] = 1;  // version 1 had no motion samples in POSE_RESPONSE
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 1 (expected 7)");
  bytes[0] = 2;  // version 2 had no residual gate in HANDSHAKE
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 2 (expected 7)");
  bytes[0] = 3;  // version 3 had no prior spread in POSE_RESPONSE
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 3 (expected 7)");
  bytes[0] = 4;  // version 4 had no dither flag in HANDSHAKE
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 4 (expected 7)");
  bytes[0] = 5;  // version 5 had no sessions nor extrinsic in HANDSHAKE, and no END
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 5 (expected 7)");
  bytes[0] = 6;  // version 6 had no data fingerprint in HANDSHAKE
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 6 (expected 7)");
  bytes[0] = 8;
  EXPECT_EQ(decode_error(bytes, tiny_params()), "unsupported protocol version 8 (expected 7)");
  for (uint8_t type : {0, 9, 255}) {
    bytes = kTinyMeasurements;
    bytes[1] = type;
    EXPECT_EQ(decode_error(bytes, tiny_params()), "unknown message type " + std::to_string(type));
  }
}

TEST(Codec, RejectsNonZeroPadding) {
  for (uint8_t bit = 0; bit < 6; ++bit) {
    Bytes bytes = kTinyMeasurements;
    bytes.back() = static_cast<uint8_t>(bytes.back() | (1u << bit));
    EXPECT_THAT(decode_error(bytes, tiny_params()), HasSubstr("padding"));
  }
}

/// A MEASUREMENTS message with a hand-written stream (l_p 4, l_n 2, l_z 2).
Bytes with_stream(uint16_t groups, const BitWriter& stream) {
  Bytes bytes(kTinyMeasurements.begin(), kTinyMeasurements.begin() + 16);
  bytes.push_back(static_cast<uint8_t>(groups >> 8));
  bytes.push_back(static_cast<uint8_t>(groups & 0xFF));
  bytes.insert(bytes.end(), stream.bytes().begin(), stream.bytes().end());
  return bytes;
}

TEST(Codec, RejectsDuplicateKeys) {
  BitWriter w;
  for (int g = 0; g < 2; ++g) {
    w.write_bits(0x2D, 6);
    w.write_elias_gamma(1);
    w.write_bits(0, 14);
  }
  w.align_to_byte();
  EXPECT_EQ(decode_error(with_stream(2, w), tiny_params()),
            "MEASUREMENTS: group 1 duplicates key 45");
}

TEST(Codec, RejectsGammaPrefixOfTwentyZeros) {
  BitWriter w;
  w.write_bits(0x2D, 6);
  w.write_bits(0, 20);  // the 20th zero is rejected before anything else is read
  w.align_to_byte();
  EXPECT_THAT(decode_error(with_stream(1, w), tiny_params()),
              HasSubstr("group 0 member count: Elias-gamma prefix of 20 zeros"));
  // 19 zeros is a legal prefix (count 2^19): here the members are simply missing.
  BitWriter v;
  v.write_bits(0x2D, 6);
  v.write_elias_gamma(uint64_t{1} << 19);
  v.write_bits(0, 14);
  v.align_to_byte();
  EXPECT_EQ(decode_error(with_stream(1, v), tiny_params()),
            "MEASUREMENTS: group 0 truncated in member 1");
}

TEST(Codec, RejectsInconsistentCounts) {
  // zero groups with trailing bytes
  Bytes bytes(kTinyMeasurements.begin(), kTinyMeasurements.begin() + 16);
  bytes.insert(bytes.end(), {0x00, 0x00, 0x00});
  EXPECT_EQ(decode_error(bytes, tiny_params()), "MEASUREMENTS: zero groups but 1 trailing bytes");
  // 65535 groups announced, two present
  bytes = kTinyMeasurements;
  bytes[16] = bytes[17] = 0xFF;
  EXPECT_THAT(decode_error(bytes, tiny_params()), HasSubstr("group 2 truncated in member count"));
  // float32: a huge count with one measurement's bytes
  QuantizerParams fp;
  fp.encoding = MeasurementEncoding::kFloat32;
  Measurements floats;
  floats.floats.push_back({});
  Bytes f = encode(make(floats), fp);
  f[16] = f[17] = f[18] = f[19] = 0xFF;
  EXPECT_EQ(decode_error(f, fp),
            "MEASUREMENTS: float32 count 4294967295 needs 120259084260 bytes, 28 bytes present");
  f = encode(make(floats), fp);
  f.insert(f.end(), 28, 0);  // two measurements' bytes, count 1
  EXPECT_THAT(decode_error(f, fp), HasSubstr("count 1 needs 28 bytes, 56 bytes present"));
}

TEST(Codec, RejectsNonFiniteFloatsAndBadQuaternions) {
  QuantizerParams fp;
  fp.encoding = MeasurementEncoding::kFloat32;
  Measurements floats;
  floats.floats.push_back({});
  Bytes f = encode(make(floats), fp);
  f[20 + 24] = 0x7F;  // residual f32 -> 0x7F800000 = +inf
  f[20 + 25] = 0x80;
  EXPECT_EQ(decode_error(f, fp), "MEASUREMENTS: measurement 0 has a non-finite value");

  Bytes s = encode(make(StateUpdate{}), {});
  // qw = 1.0 (0x3FF0...) -> 1.0 + 2^-19 > 1 + 1e-6
  s[16 + 2] = 0x00;
  s[16 + 3] = 0x02;
  EXPECT_THAT(decode_error(s, {}),
              HasSubstr("STATE_UPDATE: T_world_body quaternion norm 1.0000019073486328"));
  // within 1e-6 (1 + 2^-21 ~ 1 + 4.8e-7) is accepted and normalized
  s[16 + 3] = 0x00;
  s[16 + 4] = 0x80;
  const DecodeResult ok = decode(s, {});
  ASSERT_TRUE(ok) << ok.error;
  EXPECT_EQ(std::get<StateUpdate>(ok.message->body).T_world_body.linear(),
            Eigen::Matrix3d::Identity());
  s = encode(make(StateUpdate{}), {});
  s[16 + 32] = 0x7F;  // tx -> NaN
  s[16 + 33] = 0xF8;
  EXPECT_EQ(decode_error(s, {}), "STATE_UPDATE: T_world_body has a non-finite value");
}

/// `bytes` with the big-endian u32 (or f32 bit pattern) `v` written at `offset`.
Bytes with_u32_at(Bytes bytes, std::size_t offset, uint32_t v) {
  for (int i = 0; i < 4; ++i) bytes.at(offset + i) = static_cast<uint8_t>(v >> (24 - 8 * i));
  return bytes;
}

TEST(Codec, RejectsMotionSamplesOutsideTheSweepOutOfOrderOrNotFinite) {
  PoseResponse response;
  response.t_k = common::Stamp{1'000'000'000};
  response.t_prev = common::Stamp{900'000'000};  // a 100 ms sweep
  response.motion = {{80'000, {0.01f, 0.f, 0.f}, {0.5f, 0.f, 0.f}},
                     {40'000, {0.005f, 0.f, 0.f}, {0.2f, 0.f, 0.f}}};
  const Bytes good = encode(make(response), {});
  ASSERT_TRUE(decode(good, {}));
  constexpr std::size_t kFirst = 8 + 16 + 2 * 56 + 1;  // sample 0's before_us
  const auto with_u32 = [&](std::size_t offset, uint32_t v) {
    return with_u32_at(good, offset, v);
  };
  EXPECT_EQ(decode_error(with_u32(kFirst, 100'000), {}),
            "POSE_RESPONSE: motion sample 0 is not inside (t_prev, t_k)");
  EXPECT_EQ(decode_error(with_u32(kFirst, 0), {}),
            "POSE_RESPONSE: motion sample 0 is not inside (t_prev, t_k)");
  EXPECT_EQ(decode_error(with_u32(kFirst + 28, 80'000), {}),
            "POSE_RESPONSE: motion sample 1 is out of time order");
  EXPECT_EQ(decode_error(with_u32(kFirst + 4, 0x7FC00000), {}),  // rotation x = NaN
            "POSE_RESPONSE: motion sample 0 has a non-finite value");
  EXPECT_EQ(decode_error(with_u32(kFirst + 4, 0x40800000), {}),  // rotation x = 4 rad
            "POSE_RESPONSE: motion sample 0 rotates by more than pi");
  // Extreme stamps: the sweep's span is taken without overflow (UBSan checks it).
  Bytes wide = good;
  wide[16] = 0x80;  // t_prev = INT64_MIN: a sweep of 9.2e18 ns holds the samples
  for (int i = 17; i < 24; ++i) wide[i] = 0x00;
  EXPECT_TRUE(decode(wide, {}));
  wide[16] = 0x7F;  // t_prev = INT64_MAX > t_k: no sweep
  for (int i = 17; i < 24; ++i) wide[i] = 0xFF;
  EXPECT_EQ(decode_error(wide, {}), "POSE_RESPONSE: motion sample 0 is not inside (t_prev, t_k)");
  Bytes many = good;
  many[kFirst - 1] = 17;
  EXPECT_EQ(decode_error(many, {}), "POSE_RESPONSE: 17 motion samples exceed 16");
  // The encoder refuses what the decoder rejects.
  PoseResponse bad = response;
  std::swap(bad.motion[0], bad.motion[1]);
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
  bad = response;
  bad.motion.assign(17, {});
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
  bad = PoseResponse{};  // t_prev = t_k: no room for a sample
  bad.motion = {{1, {}, {}}};
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
}

TEST(Codec, RejectsAPriorSpreadThatIsNotACholeskyFactor) {
  PoseResponse response;
  response.prior_pose_sqrt_cov = 0.01f * Matrix6f::Identity();
  const Bytes good = encode(make(response), {});
  ASSERT_TRUE(decode(good, {}));
  constexpr std::size_t kFlag = 8 + 16 + 2 * 56 + 1;  // after an empty motion list
  ASSERT_EQ(good.size(), kFlag + 1 + 21 * 4);
  // L's lower triangle row by row: L(i, i) is entry i (i + 3) / 2.
  const auto with_f32 = [&](int entry, uint32_t bits) {
    return with_u32_at(good, kFlag + 1 + 4 * entry, bits);
  };
  EXPECT_EQ(decode_error(with_f32(0, 0x00000000), {}),  // L(0, 0) = 0
            "POSE_RESPONSE: prior_pose_sqrt_cov diagonal 0 is not positive");
  EXPECT_EQ(decode_error(with_f32(20, 0xBC23D70A), {}),  // L(5, 5) = -0.01
            "POSE_RESPONSE: prior_pose_sqrt_cov diagonal 5 is not positive");
  EXPECT_EQ(decode_error(with_f32(7, 0x7FC00000), {}),  // L(3, 1) = NaN
            "POSE_RESPONSE: prior_pose_sqrt_cov has a non-finite value");
  EXPECT_TRUE(decode(with_f32(7, 0x3F800000), {}));  // L(3, 1) = 1: any off-diagonal value
  Bytes flag = good;
  flag[kFlag] = 2;
  EXPECT_EQ(decode_error(flag, {}), "POSE_RESPONSE: prior flag 2 is not 0 or 1");
  flag[kFlag] = 0;  // absent, but 84 bytes follow
  EXPECT_THAT(decode_error(flag, {}), HasSubstr("trailing"));
  // The encoder refuses what the decoder rejects, and an upper-triangle entry.
  PoseResponse bad = response;
  (*bad.prior_pose_sqrt_cov)(2, 2) = 0.f;
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
  bad = response;
  (*bad.prior_pose_sqrt_cov)(0, 4) = 1e-6f;
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
  bad = response;
  (*bad.prior_pose_sqrt_cov)(4, 0) = std::numeric_limits<float>::infinity();
  EXPECT_THROW(encode(make(bad), {}), std::invalid_argument);
}

TEST(Codec, RejectsBadScanDataAndHandshake) {
  const Bytes scan = encode(make(ScanData{{}, {}, ScanCodec::kFloat32, {1, 2, 3}}), {});
  Bytes b = scan;
  b[24] = 3;  // codec
  EXPECT_EQ(decode_error(b, {}), "SCAN_DATA: unknown codec 3");
  b = scan;
  b[28] = 4;  // length 4, 3 present
  EXPECT_EQ(decode_error(b, {}), "SCAN_DATA: payload length 4 but 3 bytes present");
  b = scan;
  b[25] = 0x80;  // length 2^31 + 3
  EXPECT_THAT(decode_error(b, {}), HasSubstr("payload length 2147483651 but 3 bytes"));

  const Bytes hs = encode(make(Handshake{}), {});
  struct Patch {
    std::size_t at;
    uint8_t value;
    const char* field;
  };
  for (const Patch& p :
       {Patch{8, 0, "l_p = 0"}, Patch{8, 17, "l_p = 17"}, Patch{9, 9, "l_n = 9"},
        Patch{10, 0, "l_z"}, Patch{11, 0xC0, "r_max_m"}, Patch{19, 0xFF, "r_thr_m"},
        Patch{27, 0x3F, "r_gate_m"},  // 2^-15 m: below r_thr
        Patch{27, 0xBF, "r_gate_m"},  // negative
        Patch{27, 0xFF, "r_gate_m"},  // NaN
        Patch{35, 2, "mode"}, Patch{36, 2, "encoding"}}) {
    b = hs;
    b[p.at] = p.value;
    EXPECT_THAT(decode_error(b, {}), HasSubstr(p.field));
  }
  // T_body_lidar at byte 46: R(0,0) 1.0 -> 2.0 is no rotation; t_x NaN.
  b = hs;
  b[46] = 0x40;
  b[47] = 0x00;
  EXPECT_THAT(decode_error(b, {}),
              HasSubstr("HANDSHAKE: T_body_lidar rotation is not orthonormal"));
  b = hs;
  for (int i = 0; i < 8; ++i) b[46 + 3 * 8 + i] = 0xFF;
  EXPECT_EQ(decode_error(b, {}), "HANDSHAKE: T_body_lidar has a non-finite value");
  Handshake bad_extrinsic;
  bad_extrinsic.T_body_lidar.linear() *= 1.01;
  EXPECT_THROW(encode(make(bad_extrinsic), {}), std::invalid_argument);

  EXPECT_THROW(encode(make(End{3, 4}), {}), std::invalid_argument);
  b = encode(make(End{3, 3}), {});
  b[15] = 4;  // scans_fused 4 of 3
  EXPECT_EQ(decode_error(b, {}), "END: 4 scans fused of 3 replayed");
}

TEST(Codec, DecodeRejectsInvalidParamsForMeasurements) {
  QuantizerParams bad;
  bad.l_p = 0;
  EXPECT_THAT(decode_error(kTinyMeasurements, bad), HasSubstr("QuantizerParams.l_p"));
}

TEST(Codec, EncodeRejectsWhatTheDecoderWould) {
  const QuantizerParams p = tiny_params();
  auto throws = [&](Measurements m) {
    EXPECT_THROW(encode(make(std::move(m)), p), std::invalid_argument);
  };
  Measurements m = tiny_measurements();
  m.groups[0].key = 64;  // 6-bit key
  throws(m);
  m = tiny_measurements();
  m.groups[1].key = m.groups[0].key;
  throws(m);
  m = tiny_measurements();
  m.groups[1].members.clear();
  throws(m);
  m = tiny_measurements();
  m.groups[0].members[0].p_code[2] = 16;
  throws(m);
  m = tiny_measurements();
  m.groups[0].members[0].z_code = 4;
  throws(m);
  m = tiny_measurements();
  m.floats.push_back({});
  throws(m);
  Message wrong = make(Heartbeat{});
  wrong.header.type = MessageType::kPoseRequest;
  EXPECT_THROW(encode(wrong, p), std::invalid_argument);
  wrong = make(Heartbeat{});
  wrong.header.version = 1;
  EXPECT_THROW(encode(wrong, p), std::invalid_argument);
  StateUpdate scaled;
  scaled.T_world_body.linear() *= 2.0;
  EXPECT_THROW(encode(make(scaled), p), std::invalid_argument);
  QuantizerParams fp;
  fp.encoding = MeasurementEncoding::kFloat32;
  Measurements nan;
  nan.floats.push_back({});
  nan.floats[0].residual_m = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THROW(encode(make(nan), fp), std::invalid_argument);
  EXPECT_THROW(encode(make(tiny_measurements()), fp), std::invalid_argument);
}

TEST(Codec, BitAccounting) {
  QuantizerParams p;                                               // l_p 12, l_z 2
  EXPECT_DOUBLE_EQ(paper_bits_per_measurement(p, 10, 100), 14.4);  // (100 * 14 + 40) / 100
  EXPECT_EQ(paper_bits_per_measurement(p, 0, 0), 0.0);
  EXPECT_DOUBLE_EQ(wire_bits_per_measurement(100, 50), 16.0);
  // the worked example: 26 bytes, 3 measurements
  EXPECT_NEAR(wire_bits_per_measurement(kTinyMeasurements.size(), 3), 208.0 / 3.0, 1e-12);
  EXPECT_NEAR(paper_bits_per_measurement(tiny_params(), 2, 3), (3 * 6 + 8) / 3.0, 1e-12);
}

}  // namespace
}  // namespace qlio::protocol
