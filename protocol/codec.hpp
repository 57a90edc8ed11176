#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "protocol/messages.hpp"

namespace qlio::protocol {

/// Bytes of the common header (version u8, type u8, seq u16, scan_id u32; protocol/README.md).
inline constexpr std::size_t kHeaderBytes = 8;
/// Bytes of one float32 measurement: p_lidar 3 f32, normal_world 3 f32, residual f32.
inline constexpr std::size_t kFloatMeasurementBytes = 28;
/// Largest member count of one group: the decoder rejects Elias-gamma prefixes of 20 zeros.
inline constexpr uint32_t kMaxGroupMembers = (uint32_t{1} << 20) - 1;
/// A decoded quaternion's norm may differ from 1 by at most this.
inline constexpr double kQuaternionNormTolerance = 1e-6;
/// HANDSHAKE's T_body_lidar: |R^T R - I| and |det R - 1| at most this.
inline constexpr double kRotationTolerance = 1e-6;

/// The outcome of decode(): a message, or an error naming the problem (message empty).
struct DecodeResult {
  std::optional<Message> message;
  std::string error;
  explicit operator bool() const { return message.has_value(); }
};

/// Encodes `message` (layout: protocol/README.md). `params` is the handshake's agreement; only
/// MEASUREMENTS uses it (bit widths and which of groups/floats is carried). Throws
/// std::invalid_argument for a message the decoder would reject: header version or type not
/// matching, invalid params, a code or key that does not fit its bits, a duplicate key, an empty
/// or >= 2^20-member group, > 65535 groups, the wrong one of groups/floats used, non-finite floats,
/// a pose whose linear part is not a rotation, an unknown enum value.
std::vector<uint8_t> encode(const Message& message, const QuantizerParams& params);

/// Decodes one whole message. Never reads out of bounds, never trusts a length or count (every
/// allocation is bounded by the bytes present), and rejects truncated, oversized (trailing
/// bytes) and inconsistent input with an error such as
/// "MEASUREMENTS: group 3 truncated in member 17" (group and member indices are 0-based).
DecodeResult decode(std::span<const uint8_t> bytes, const QuantizerParams& params);

/// The common header alone (version and type checked), without decoding the body: nullopt when
/// the bytes do not start with a valid header. `error` (optional) receives why.
std::optional<Header> decode_header(std::span<const uint8_t> bytes, std::string* error = nullptr);

/// Number of measurements carried (members of all groups plus floats).
std::size_t measurement_count(const Measurements& measurements);

/// Bytes of a quantized MEASUREMENTS message besides its group stream: the header, t_k and the
/// group count (protocol/README.md).
inline constexpr std::size_t kMeasurementsFixedBytes = kHeaderBytes + 10;

/// Bits of one group of `members` (>= 1) members in the group stream: 3 l_n + gamma(members) +
/// members (l_z + 3 l_p), gamma(n) = 2 floor(log2 n) + 1.
std::size_t group_bits(std::size_t members, const QuantizerParams& params);

/// Exact bit count of a quantized MEASUREMENTS body's bit-packed group stream before padding:
/// sum over groups of 3 l_n + gamma(count) + count (l_z + 3 l_p), gamma(n) = 2 floor(log2 n) + 1.
std::size_t quantized_stream_bits(const Measurements& measurements, const QuantizerParams& params);

/// Honest accounting: every bit that crosses the link, header included, per measurement:
/// 8 * encoded_bytes / measurements (0 when there are none).
double wire_bits_per_measurement(std::size_t encoded_bytes, std::size_t measurements);

/// The paper's / authors' recomputation: (measurements (l_p + l_z) + 4 groups) / measurements,
/// i.e. l_p + l_z per point (one coordinate's bits, not 3 l_p) plus int(1/q) = 4 bits per bucket
/// (q = 0.25, the authors' quantizationLevel). 0 when there are no measurements.
double paper_bits_per_measurement(const QuantizerParams& params, std::size_t groups,
                                  std::size_t measurements);

/// Whether two messages are the same: every field equal, except that the poses' rotation
/// matrices may differ by `rotation_tol` per entry (a pose crosses the link as a quaternion).
bool equivalent(const Message& a, const Message& b, double rotation_tol = 1e-12);

}  // namespace qlio::protocol
