#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "protocol/messages.hpp"

namespace qlio::protocol {

/// One point of a preprocessed scan as the scan codecs carry it (the caller converts from
/// coprocessor::TimedPoint; the protocol library does not depend on the co-processor).
struct ScanPoint {
  Eigen::Vector3f p_m = Eigen::Vector3f::Zero();  ///< LiDAR frame [m]
  float t_rel_end_s = 0.f;                        ///< point time - scan end time [s]
  bool operator==(const ScanPoint&) const = default;
};

/// The most points a Draco scan may declare (decode rejects more; an OS1-128 scan at 2048 x 128
/// with two returns has 524288).
inline constexpr uint32_t kMaxScanPoints = 1u << 22;

struct ScanCodecConfig {
  ScanCodec codec = ScanCodec::kFloat32;
  int draco_quantization_bits = 8;        ///< Draco position quantization, 1..30 bits
  int draco_speed = 5;                    ///< Draco encode and decode speed, 0 (best) .. 10
  int draco_time_quantization_bits = 16;  ///< Draco time quantization, 1..30; 0 = raw float32
};

/// Encodes a preprocessed scan into the payload of SCAN_DATA for `config.codec`. All multi-byte
/// fields are little endian; IEEE 754 binary32 floats are sent as their bit pattern.
///
/// kFloat32 (4 + 16 n bytes, lossless):
///   u32 n | n x { f32 x, f32 y, f32 z, f32 t }
///
/// kInt8MinMax (4 bytes when n = 0, else 36 + 4 n bytes), deterministic per-scan min-max INT8:
///   u32 n | f32 min[4] | f32 max[4] | n x { u8 x, u8 y, u8 z, u8 t }
///   with min/max over the scan for x, y, z, t; code = round((v - min) / (max - min) * 255)
///   (0 when max == min); decoded v = min + code * (max - min) / 255, so |error| <= (max-min)/510.
///   The paper's Mid-INT(8) counts 24 bits/point (xyz); we add 8 bits for the per-point time,
///   i.e. 32 bits/point plus the 36-byte header.
///
/// kDraco (4 bytes when n = 0, else 4 + Draco bytes):
///   u32 n | Draco point-cloud buffer (draco::Encoder) with POSITION (f32 x3, quantized to
///   draco_quantization_bits over the scan's bounding cube: |error| <= cube side / (2 (2^b - 1))
///   per axis) and one GENERIC f32 attribute for t (quantized to draco_time_quantization_bits
///   over the scan's time span, or raw when 0). Draco picks the method: its kd-tree encoder for
///   speed < 10 when every attribute is quantized (raw time: sequential at any speed), its
///   sequential encoder at 10 (on a time-sorted ~36k-point OS1-128 sweep at 8 bits
///   the sequential one was both smaller and faster, bench/scan_codec_bench.cpp). The decoded
///   point order need not match the encoded one (kd-tree reorders); each point keeps its time, but
///   callers must not rely on the order. At most kMaxScanPoints; the decoder checks n against the
///   Draco header's point count before Draco allocates for it. Draco has no checksum: a corrupted
///   payload may decode into wrong points (integrity is the link's job).
///
/// Throws std::invalid_argument for out-of-range Draco options, more than kMaxScanPoints Draco
/// points or a non-finite point (kInt8MinMax and kDraco), and std::runtime_error if Draco fails to
/// encode.
std::vector<uint8_t> encode_scan(const std::vector<ScanPoint>& points,
                                 const ScanCodecConfig& config);

struct ScanDecodeResult {
  std::vector<ScanPoint> points;
  std::string error;  ///< empty on success
  bool ok() const { return error.empty(); }
};

/// Decodes a payload of `codec`. Never throws on bad bytes and never reads past `bytes`: a
/// truncated, oversized or inconsistent buffer (counts are checked against the byte length and,
/// for Draco, against the decoded cloud) yields an empty cloud and an error message.
ScanDecodeResult decode_scan(std::span<const uint8_t> bytes, ScanCodec codec);

}  // namespace qlio::protocol
