#include "protocol/codec.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <numbers>
#include <sstream>
#include <stdexcept>
#include <string_view>
#include <type_traits>
#include <unordered_set>

#include "protocol/bitstream.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::protocol {

namespace {

/// Why a POSE_RESPONSE's motion samples are invalid (empty when they are valid): at most
/// kMaxMotionSamples, strictly inside (t_prev, t_k) and sorted by time, finite, rotations of at
/// most pi. The encoder and the decoder both apply it.
std::string motion_error(const PoseResponse& b) {
  if (b.motion.size() > kMaxMotionSamples) {
    return std::to_string(b.motion.size()) + " motion samples exceed " +
           std::to_string(kMaxMotionSamples);
  }
  // t_k - t_prev without overflow (the stamps are any i64 on the wire): 0 unless t_prev < t_k.
  const uint64_t span_ns =
      b.t_prev.ns < b.t_k.ns ? static_cast<uint64_t>(b.t_k.ns) - static_cast<uint64_t>(b.t_prev.ns)
                             : 0;
  for (std::size_t i = 0; i < b.motion.size(); ++i) {
    const MotionSample& s = b.motion[i];
    const std::string name = "motion sample " + std::to_string(i);
    if (s.before_us == 0 || uint64_t{s.before_us} * 1000 >= span_ns) {
      return name + " is not inside (t_prev, t_k)";
    }
    if (i > 0 && s.before_us >= b.motion[i - 1].before_us) return name + " is out of time order";
    if (!s.rotation_rad.allFinite() || !s.translation_m.allFinite()) {
      return name + " has a non-finite value";
    }
    if (!(s.rotation_rad.cast<double>().norm() <= std::numbers::pi))
      return name + " rotates by more than pi";
  }
  return {};
}

/// Why a POSE_RESPONSE's prior spread is invalid (empty when it is absent or valid): a lower
/// triangular factor with a finite, positive diagonal and finite entries. Encoder and decoder.
std::string prior_error(const PoseResponse& b) {
  if (!b.prior_pose_sqrt_cov) return {};
  const Matrix6f& L = *b.prior_pose_sqrt_cov;
  if (!L.allFinite()) return "prior_pose_sqrt_cov has a non-finite value";
  if (!L.triangularView<Eigen::StrictlyUpper>().toDenseMatrix().isZero(0.0f)) {
    return "prior_pose_sqrt_cov is not lower triangular";
  }
  for (int i = 0; i < 6; ++i) {
    if (!(L(i, i) > 0.0f)) {
      return "prior_pose_sqrt_cov diagonal " + std::to_string(i) + " is not positive";
    }
  }
  return {};
}

// ---------------------------------------------------------------------------------------------
// Encoding

[[noreturn]] void reject(std::string_view type, const std::string& what) {
  throw std::invalid_argument("encode " + std::string(type) + ": " + what);
}

void write_pose(BitWriter& w, const Eigen::Isometry3d& T, std::string_view type,
                std::string_view name) {
  if (!T.matrix().allFinite()) reject(type, std::string(name) + " has a non-finite value");
  Eigen::Quaterniond q(T.linear());
  if (!q.coeffs().allFinite() || std::abs(q.norm() - 1.0) > kQuaternionNormTolerance) {
    reject(type, std::string(name) + " linear part is not a rotation");
  }
  q.normalize();
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();  // q and -q are the same rotation; send w >= 0
  w.write_f64(q.w());
  w.write_f64(q.x());
  w.write_f64(q.y());
  w.write_f64(q.z());
  for (int i = 0; i < 3; ++i) w.write_f64(T.translation()[i]);
}

/// Why a 3x3 block is not a rotation (R^T R = I and det R = +1 within kRotationTolerance), or
/// empty.
std::string rotation_error(const Eigen::Matrix3d& R) {
  if (!R.allFinite()) return "has a non-finite value";
  const double off = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (!(off <= kRotationTolerance) || !(std::abs(R.determinant() - 1.0) <= kRotationTolerance)) {
    return "rotation is not orthonormal with det +1 (|R^T R - I| = " + std::to_string(off) + ")";
  }
  return {};
}

/// 12 f64, row-major [R | t]: exact, so that both ends compare bit-identical extrinsics.
void write_extrinsic(BitWriter& w, const Eigen::Isometry3d& T, std::string_view type) {
  if (const std::string e = rotation_error(T.linear()); !e.empty()) {
    reject(type, "T_body_lidar " + e);
  }
  if (!T.translation().allFinite()) reject(type, "T_body_lidar has a non-finite value");
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 4; ++col) w.write_f64(T.matrix()(row, col));
  }
}

void write_motion(BitWriter& w, const PoseResponse& b) {
  if (const std::string error = motion_error(b); !error.empty()) reject("POSE_RESPONSE", error);
  w.write_u8(static_cast<uint8_t>(b.motion.size()));
  for (const MotionSample& s : b.motion) {
    w.write_u32(s.before_us);
    for (int i = 0; i < 3; ++i) w.write_f32(s.rotation_rad[i]);
    for (int i = 0; i < 3; ++i) w.write_f32(s.translation_m[i]);
  }
}

void write_prior(BitWriter& w, const PoseResponse& b) {
  if (const std::string error = prior_error(b); !error.empty()) reject("POSE_RESPONSE", error);
  w.write_u8(b.prior_pose_sqrt_cov ? 1 : 0);
  if (!b.prior_pose_sqrt_cov) return;
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j <= i; ++j) w.write_f32((*b.prior_pose_sqrt_cov)(i, j));
  }
}

// The grouped stream Z^q of paper eq. (compressed_stragy): per rQ bucket its key b(n^q_k), then
// the members b(z^q, p^q); the member count (implicit in the paper) is Elias-gamma coded.
void write_quantized(BitWriter& w, const Measurements& m, const QuantizerParams& params) {
  constexpr std::string_view kType = "MEASUREMENTS";
  if (!m.floats.empty()) reject(kType, "float measurements with the quantized encoding");
  if (m.groups.size() > std::numeric_limits<uint16_t>::max()) {
    reject(kType, std::to_string(m.groups.size()) + " groups exceed the u16 group count");
  }
  const uint32_t key_count = uint32_t{1} << (3 * params.l_n);
  const uint32_t p_limit = uint32_t{1} << params.l_p;
  const uint32_t z_limit = uint32_t{1} << params.l_z;
  std::unordered_set<uint32_t> keys;
  keys.reserve(m.groups.size());
  w.write_i64(m.t_k.ns);
  w.write_u16(static_cast<uint16_t>(m.groups.size()));
  for (std::size_t g = 0; g < m.groups.size(); ++g) {
    const MeasurementGroup& group = m.groups[g];
    const std::string where = "group " + std::to_string(g);
    if (group.key >= key_count) reject(kType, where + " key out of range");
    if (!keys.insert(group.key).second)
      reject(kType, where + " duplicates key " + std::to_string(group.key));
    if (group.members.empty() || group.members.size() > kMaxGroupMembers) {
      reject(kType, where + " member count " + std::to_string(group.members.size()) +
                        " outside [1, 2^20 - 1]");
    }
    w.write_bits(group.key, 3 * params.l_n);
    w.write_elias_gamma(group.members.size());
    for (const QuantizedMember& member : group.members) {
      if (member.z_code >= z_limit) reject(kType, where + " z_code out of range");
      w.write_bits(member.z_code, params.l_z);
      for (uint32_t c : member.p_code) {
        if (c >= p_limit) reject(kType, where + " p_code out of range");
        w.write_bits(c, params.l_p);
      }
    }
  }
  w.align_to_byte();
}

void write_float32(BitWriter& w, const Measurements& m) {
  constexpr std::string_view kType = "MEASUREMENTS";
  if (!m.groups.empty()) reject(kType, "quantized groups with the float32 encoding");
  if (m.floats.size() > std::numeric_limits<uint32_t>::max()) reject(kType, "too many floats");
  w.write_i64(m.t_k.ns);
  w.write_u32(static_cast<uint32_t>(m.floats.size()));
  for (const FloatMeasurement& f : m.floats) {
    if (!f.p_lidar.allFinite() || !f.normal_world.allFinite() || !std::isfinite(f.residual_m)) {
      reject(kType, "non-finite float measurement");
    }
    for (int i = 0; i < 3; ++i) w.write_f32(f.p_lidar[i]);
    for (int i = 0; i < 3; ++i) w.write_f32(f.normal_world[i]);
    w.write_f32(f.residual_m);
  }
}

void write_body(BitWriter& w, const Body& body, const QuantizerParams& params) {
  std::visit(
      [&](const auto& b) {
        using T = std::decay_t<decltype(b)>;
        if constexpr (std::is_same_v<T, Handshake>) {
          try {
            validate(b.params);
          } catch (const std::invalid_argument& e) {
            reject("HANDSHAKE", e.what());
          }
          w.write_u8(static_cast<uint8_t>(b.params.l_p));
          w.write_u8(static_cast<uint8_t>(b.params.l_n));
          w.write_u8(static_cast<uint8_t>(b.params.l_z));
          w.write_f64(b.params.r_max_m);
          w.write_f64(b.params.r_thr_m);
          w.write_f64(b.params.r_gate_m);
          w.write_u8(static_cast<uint8_t>(b.params.mode));
          w.write_u8(static_cast<uint8_t>(b.params.encoding));
          w.write_u8(b.params.dither ? 1 : 0);
          w.write_u32(b.coprocessor_session);
          w.write_u32(b.host_session);
          write_extrinsic(w, b.T_body_lidar, "HANDSHAKE");
          w.write_u64(b.data_fingerprint);
        } else if constexpr (std::is_same_v<T, PoseRequest>) {
          w.write_i64(b.t_k.ns);
        } else if constexpr (std::is_same_v<T, PoseResponse>) {
          w.write_i64(b.t_k.ns);
          w.write_i64(b.t_prev.ns);
          write_pose(w, b.T_prev_k, "POSE_RESPONSE", "T_prev_k");
          write_pose(w, b.T_world_body_prev, "POSE_RESPONSE", "T_world_body_prev");
          write_motion(w, b);
          write_prior(w, b);
        } else if constexpr (std::is_same_v<T, Measurements>) {
          try {
            validate(params);
          } catch (const std::invalid_argument& e) {
            reject("MEASUREMENTS", e.what());
          }
          if (params.encoding == MeasurementEncoding::kQuantized) {
            write_quantized(w, b, params);
          } else {
            write_float32(w, b);
          }
        } else if constexpr (std::is_same_v<T, StateUpdate>) {
          w.write_i64(b.t_k.ns);
          write_pose(w, b.T_world_body, "STATE_UPDATE", "T_world_body");
        } else if constexpr (std::is_same_v<T, Heartbeat>) {
          w.write_i64(b.t.ns);
        } else if constexpr (std::is_same_v<T, End>) {
          if (b.scans_fused > b.scans_replayed) reject("END", "more scans fused than replayed");
          w.write_u32(b.scans_replayed);
          w.write_u32(b.scans_fused);
        } else if constexpr (std::is_same_v<T, ScanData>) {
          if (b.codec != ScanCodec::kFloat32 && b.codec != ScanCodec::kInt8MinMax &&
              b.codec != ScanCodec::kDraco) {
            reject("SCAN_DATA", "unknown codec " + std::to_string(static_cast<int>(b.codec)));
          }
          if (b.payload.size() > std::numeric_limits<uint32_t>::max()) {
            reject("SCAN_DATA", "payload exceeds the u32 length");
          }
          w.write_i64(b.start.ns);
          w.write_i64(b.end.ns);
          w.write_u8(static_cast<uint8_t>(b.codec));
          w.write_u32(static_cast<uint32_t>(b.payload.size()));
          w.write_bytes(b.payload);
        }
      },
      body);
}

// ---------------------------------------------------------------------------------------------
// Decoding

/// A BitReader that records the first error as "<TYPE>: <what>".
class BodyReader {
 public:
  BodyReader(std::span<const uint8_t> bytes, std::string_view type) : r_(bytes), type_(type) {}

  bool fail(const std::string& what) {
    if (error_.empty()) error_ = std::string(type_) + ": " + what;
    return false;
  }
  bool truncated(const std::string& field) { return fail("truncated in " + field); }

  bool i64(int64_t& out, const std::string& field) { return get(r_.read_i64(), out, field); }
  bool u8(uint8_t& out, const std::string& field) { return get(r_.read_u8(), out, field); }
  bool u16(uint16_t& out, const std::string& field) { return get(r_.read_u16(), out, field); }
  bool u32(uint32_t& out, const std::string& field) { return get(r_.read_u32(), out, field); }
  bool u64(uint64_t& out, const std::string& field) { return get(r_.read_u64(), out, field); }
  bool f32(float& out, const std::string& field) { return get(r_.read_f32(), out, field); }
  bool f64(double& out, const std::string& field) { return get(r_.read_f64(), out, field); }
  bool stamp(common::Stamp& out, const std::string& field) { return i64(out.ns, field); }

  BitReader& bits() { return r_; }
  const std::string& error() const { return error_; }
  std::string_view type() const { return type_; }

 private:
  template <class T>
  bool get(std::optional<T> v, T& out, const std::string& field) {
    if (!v) return truncated(field);
    out = *v;
    return true;
  }

  BitReader r_;
  std::string_view type_;
  std::string error_;
};

bool read_pose(BodyReader& r, Eigen::Isometry3d& T, const std::string& name) {
  double v[7];
  for (double& x : v) {
    if (!r.f64(x, name)) return false;
  }
  for (double x : v) {
    if (!std::isfinite(x)) return r.fail(name + " has a non-finite value");
  }
  Eigen::Quaterniond q(v[0], v[1], v[2], v[3]);
  const double norm = q.norm();
  if (!(std::abs(norm - 1.0) <= kQuaternionNormTolerance)) {
    std::ostringstream os;
    os.precision(17);
    os << name << " quaternion norm " << norm << " differs from 1 by more than "
       << kQuaternionNormTolerance;
    return r.fail(os.str());
  }
  T = Eigen::Isometry3d::Identity();
  T.linear() = q.normalized().toRotationMatrix();
  T.translation() = Eigen::Vector3d(v[4], v[5], v[6]);
  return true;
}

bool read_motion(BodyReader& r, PoseResponse& b) {
  uint8_t count = 0;
  if (!r.u8(count, "motion count")) return false;
  if (count > kMaxMotionSamples) {
    return r.fail(std::to_string(count) + " motion samples exceed " +
                  std::to_string(kMaxMotionSamples));
  }
  b.motion.resize(count);  // bounded by kMaxMotionSamples, not by the input
  for (uint8_t i = 0; i < count; ++i) {
    MotionSample& s = b.motion[i];
    const std::string name = "motion sample " + std::to_string(i);
    if (!r.u32(s.before_us, name)) return false;
    for (int k = 0; k < 3; ++k) {
      if (!r.f32(s.rotation_rad[k], name)) return false;
    }
    for (int k = 0; k < 3; ++k) {
      if (!r.f32(s.translation_m[k], name)) return false;
    }
  }
  if (const std::string error = motion_error(b); !error.empty()) return r.fail(error);
  return true;
}

bool read_prior(BodyReader& r, PoseResponse& b) {
  uint8_t present = 0;
  if (!r.u8(present, "prior flag")) return false;
  if (present > 1) return r.fail("prior flag " + std::to_string(present) + " is not 0 or 1");
  if (present == 0) return true;
  Matrix6f L = Matrix6f::Zero();
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j <= i; ++j) {
      if (!r.f32(L(i, j), "prior_pose_sqrt_cov")) return false;
    }
  }
  b.prior_pose_sqrt_cov = L;
  if (const std::string error = prior_error(b); !error.empty()) return r.fail(error);
  return true;
}

bool read_extrinsic(BodyReader& r, Eigen::Isometry3d& T) {
  Eigen::Matrix<double, 3, 4> m;
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 4; ++col) {
      if (!r.f64(m(row, col), "T_body_lidar")) return false;
    }
  }
  if (!m.col(3).allFinite()) return r.fail("T_body_lidar has a non-finite value");
  if (const std::string e = rotation_error(m.leftCols<3>()); !e.empty()) {
    return r.fail("T_body_lidar " + e);
  }
  T = Eigen::Isometry3d::Identity();
  T.matrix().topRows<3>() = m;
  return true;
}

bool read_handshake(BodyReader& r, Handshake& out) {
  uint8_t l_p = 0, l_n = 0, l_z = 0, mode = 0, encoding = 0, dither = 0;
  QuantizerParams& p = out.params;
  if (!r.u8(l_p, "l_p") || !r.u8(l_n, "l_n") || !r.u8(l_z, "l_z") || !r.f64(p.r_max_m, "r_max_m") ||
      !r.f64(p.r_thr_m, "r_thr_m") || !r.f64(p.r_gate_m, "r_gate_m") || !r.u8(mode, "mode") ||
      !r.u8(encoding, "encoding") || !r.u8(dither, "dither") ||
      !r.u32(out.coprocessor_session, "coprocessor_session") ||
      !r.u32(out.host_session, "host_session") || !read_extrinsic(r, out.T_body_lidar) ||
      !r.u64(out.data_fingerprint, "data_fingerprint")) {
    return false;
  }
  if (dither > 1) return r.fail("dither flag " + std::to_string(dither) + " is not 0 or 1");
  p.dither = dither == 1;
  p.l_p = l_p;
  p.l_n = l_n;
  p.l_z = l_z;
  p.mode = static_cast<RqMode>(mode);
  p.encoding = static_cast<MeasurementEncoding>(encoding);
  try {
    validate(p);
  } catch (const std::invalid_argument& e) {
    return r.fail(e.what());
  }
  return true;
}

bool read_quantized(BodyReader& r, Measurements& out, const QuantizerParams& params) {
  uint16_t group_count = 0;
  if (!r.stamp(out.t_k, "t_k") || !r.u16(group_count, "group count")) return false;
  BitReader& bits = r.bits();
  if (group_count == 0) {
    if (bits.bits_remaining() != 0) {
      return r.fail("zero groups but " + std::to_string(bits.bytes_remaining()) +
                    " trailing bytes");
    }
    return true;
  }
  const int key_bits = 3 * params.l_n;
  const std::size_t member_bits = static_cast<std::size_t>(params.l_z + 3 * params.l_p);
  // A group takes at least its key, a 1-bit gamma code and one member: bound the reservations by
  // what the bytes present can hold, never by the counts read.
  const std::size_t min_group_bits = static_cast<std::size_t>(key_bits) + 1 + member_bits;
  out.groups.reserve(std::min<std::size_t>(group_count, bits.bits_remaining() / min_group_bits));
  std::unordered_set<uint32_t> keys;
  keys.reserve(out.groups.capacity());
  for (std::size_t g = 0; g < group_count; ++g) {
    const std::string where = "group " + std::to_string(g);
    MeasurementGroup group;
    uint64_t key = 0;
    if (!bits.read_bits(key_bits, key)) return r.fail(where + " truncated in key");
    group.key = static_cast<uint32_t>(key);  // 3 l_n bits: always within [0, 2^(3 l_n))
    if (!keys.insert(group.key).second) {
      return r.fail(where + " duplicates key " + std::to_string(group.key));
    }
    // Elias-gamma member count: z zeros, then z + 1 bits starting with the 1 just read.
    int zeros = 0;
    uint64_t bit = 0;
    while (true) {
      if (!bits.read_bits(1, bit)) return r.fail(where + " truncated in member count");
      if (bit == 1) break;
      if (++zeros == 20) {
        return r.fail(where + " member count: Elias-gamma prefix of 20 zeros (count >= 2^20)");
      }
    }
    uint64_t rest = 0;
    if (!bits.read_bits(zeros, rest)) return r.fail(where + " truncated in member count");
    const uint64_t count = (uint64_t{1} << zeros) | rest;
    group.members.reserve(std::min<std::size_t>(count, bits.bits_remaining() / member_bits));
    for (uint64_t i = 0; i < count; ++i) {
      QuantizedMember member;
      uint64_t v = 0;
      if (!bits.read_bits(params.l_z, v)) {
        return r.fail(where + " truncated in member " + std::to_string(i));
      }
      member.z_code = static_cast<uint32_t>(v);
      for (uint32_t& c : member.p_code) {
        if (!bits.read_bits(params.l_p, v)) {
          return r.fail(where + " truncated in member " + std::to_string(i));
        }
        c = static_cast<uint32_t>(v);
      }
      group.members.push_back(member);
    }
    out.groups.push_back(std::move(group));
  }
  if (!bits.skip_zero_padding()) return r.fail("non-zero padding bits after the last group");
  return true;
}

bool read_float32(BodyReader& r, Measurements& out) {
  uint32_t count = 0;
  if (!r.stamp(out.t_k, "t_k") || !r.u32(count, "count")) return false;
  const std::size_t remaining = r.bits().bytes_remaining();
  // count * 28 == remaining, without forming the product.
  if (remaining % kFloatMeasurementBytes != 0 || remaining / kFloatMeasurementBytes != count) {
    return r.fail("float32 count " + std::to_string(count) + " needs " +
                  std::to_string(static_cast<uint64_t>(count) * kFloatMeasurementBytes) +
                  " bytes, " + std::to_string(remaining) + " bytes present");
  }
  out.floats.resize(count);  // bounded: count == remaining / 28
  for (std::size_t i = 0; i < count; ++i) {
    FloatMeasurement& f = out.floats[i];
    const std::string where = "measurement " + std::to_string(i);
    for (int j = 0; j < 3; ++j) {
      if (!r.f32(f.p_lidar[j], where)) return false;
    }
    for (int j = 0; j < 3; ++j) {
      if (!r.f32(f.normal_world[j], where)) return false;
    }
    if (!r.f32(f.residual_m, where)) return false;
    if (!f.p_lidar.allFinite() || !f.normal_world.allFinite() || !std::isfinite(f.residual_m)) {
      return r.fail(where + " has a non-finite value");
    }
  }
  return true;
}

bool read_scan_data(BodyReader& r, ScanData& out) {
  uint8_t codec = 0;
  uint32_t length = 0;
  if (!r.stamp(out.start, "start") || !r.stamp(out.end, "end") || !r.u8(codec, "codec")) {
    return false;
  }
  if (codec > static_cast<uint8_t>(ScanCodec::kDraco)) {
    return r.fail("unknown codec " + std::to_string(codec));
  }
  out.codec = static_cast<ScanCodec>(codec);
  if (!r.u32(length, "payload length")) return false;
  const std::size_t present = r.bits().bytes_remaining();
  if (length != present) {
    return r.fail("payload length " + std::to_string(length) + " but " + std::to_string(present) +
                  " bytes present");
  }
  auto payload = r.bits().read_bytes(length);
  if (!payload) return r.truncated("payload");
  out.payload.assign(payload->begin(), payload->end());
  return true;
}

std::optional<Body> read_body(BodyReader& r, MessageType type, const QuantizerParams& params) {
  switch (type) {
    case MessageType::kHandshake: {
      Handshake b;
      if (!read_handshake(r, b)) return std::nullopt;
      return Body{b};
    }
    case MessageType::kPoseRequest: {
      PoseRequest b;
      if (!r.stamp(b.t_k, "t_k")) return std::nullopt;
      return Body{b};
    }
    case MessageType::kPoseResponse: {
      PoseResponse b;
      if (!r.stamp(b.t_k, "t_k") || !r.stamp(b.t_prev, "t_prev") ||
          !read_pose(r, b.T_prev_k, "T_prev_k") ||
          !read_pose(r, b.T_world_body_prev, "T_world_body_prev") || !read_motion(r, b) ||
          !read_prior(r, b)) {
        return std::nullopt;
      }
      return Body{std::move(b)};
    }
    case MessageType::kMeasurements: {
      try {
        validate(params);
      } catch (const std::invalid_argument& e) {
        r.fail(e.what());
        return std::nullopt;
      }
      Measurements b;
      const bool ok = params.encoding == MeasurementEncoding::kQuantized
                          ? read_quantized(r, b, params)
                          : read_float32(r, b);
      if (!ok) return std::nullopt;
      return Body{std::move(b)};
    }
    case MessageType::kStateUpdate: {
      StateUpdate b;
      if (!r.stamp(b.t_k, "t_k") || !read_pose(r, b.T_world_body, "T_world_body")) {
        return std::nullopt;
      }
      return Body{b};
    }
    case MessageType::kHeartbeat: {
      Heartbeat b;
      if (!r.stamp(b.t, "t")) return std::nullopt;
      return Body{b};
    }
    case MessageType::kEnd: {
      End b;
      if (!r.u32(b.scans_replayed, "scans_replayed") || !r.u32(b.scans_fused, "scans_fused")) {
        return std::nullopt;
      }
      if (b.scans_fused > b.scans_replayed) {
        r.fail(std::to_string(b.scans_fused) + " scans fused of " +
               std::to_string(b.scans_replayed) + " replayed");
        return std::nullopt;
      }
      return Body{b};
    }
    case MessageType::kScanData: {
      ScanData b;
      if (!read_scan_data(r, b)) return std::nullopt;
      return Body{std::move(b)};
    }
  }
  r.fail("unknown message type");
  return std::nullopt;
}

bool same_pose(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b, double tol) {
  return a.translation() == b.translation() &&
         ((a.linear() - b.linear()).cwiseAbs().maxCoeff() <= tol);
}

}  // namespace

std::vector<uint8_t> encode(const Message& message, const QuantizerParams& params) {
  const MessageType type = type_of(message.body);
  if (message.header.version != kProtocolVersion) {
    throw std::invalid_argument("encode: header version " + std::to_string(message.header.version) +
                                " is not " + std::to_string(kProtocolVersion));
  }
  if (message.header.type != type) {
    throw std::invalid_argument("encode: header type " +
                                std::string(to_string(message.header.type)) +
                                " does not match the body " + std::string(to_string(type)));
  }
  BitWriter w;
  w.write_u8(message.header.version);
  w.write_u8(static_cast<uint8_t>(type));
  w.write_u16(message.header.seq);
  w.write_u32(message.header.scan_id);
  write_body(w, message.body, params);
  return w.take_bytes();
}

std::optional<Header> decode_header(std::span<const uint8_t> bytes, std::string* error) {
  const auto fail = [&](std::string why) -> std::optional<Header> {
    if (error) *error = std::move(why);
    return std::nullopt;
  };
  if (bytes.size() < kHeaderBytes) {
    return fail("header truncated: " + std::to_string(bytes.size()) + " of " +
                std::to_string(kHeaderBytes) + " bytes");
  }
  BitReader reader(bytes);
  Header header;
  header.version = *reader.read_u8();
  const uint8_t type = *reader.read_u8();
  header.seq = *reader.read_u16();
  header.scan_id = *reader.read_u32();
  if (header.version != kProtocolVersion) {
    return fail("unsupported protocol version " + std::to_string(header.version) + " (expected " +
                std::to_string(kProtocolVersion) + ")");
  }
  if (type < static_cast<uint8_t>(MessageType::kHandshake) ||
      type > static_cast<uint8_t>(MessageType::kEnd)) {
    return fail("unknown message type " + std::to_string(type));
  }
  header.type = static_cast<MessageType>(type);
  return header;
}

DecodeResult decode(std::span<const uint8_t> bytes, const QuantizerParams& params) {
  DecodeResult result;
  const std::optional<Header> header = decode_header(bytes, &result.error);
  if (!header) return result;
  Message message;
  message.header = *header;
  BodyReader r(bytes.subspan(kHeaderBytes), to_string(message.header.type));
  std::optional<Body> body = read_body(r, message.header.type, params);
  if (!body) {
    result.error = r.error();
    return result;
  }
  if (r.bits().bits_remaining() != 0) {
    result.error = std::string(r.type()) + ": " + std::to_string(r.bits().bytes_remaining()) +
                   " trailing bytes";
    return result;
  }
  message.body = std::move(*body);
  result.message = std::move(message);
  return result;
}

std::size_t measurement_count(const Measurements& measurements) {
  std::size_t n = measurements.floats.size();
  for (const MeasurementGroup& g : measurements.groups) n += g.members.size();
  return n;
}

std::size_t group_bits(std::size_t members, const QuantizerParams& params) {
  const std::size_t member_bits = static_cast<std::size_t>(params.l_z + 3 * params.l_p);
  const std::size_t gamma = 2 * static_cast<std::size_t>(std::bit_width(members) - 1) + 1;
  return static_cast<std::size_t>(3 * params.l_n) + gamma + members * member_bits;
}

std::size_t quantized_stream_bits(const Measurements& measurements, const QuantizerParams& params) {
  std::size_t bits = 0;
  for (const MeasurementGroup& g : measurements.groups) {
    bits += g.members.empty() ? static_cast<std::size_t>(3 * params.l_n)
                              : group_bits(g.members.size(), params);
  }
  return bits;
}

double wire_bits_per_measurement(std::size_t encoded_bytes, std::size_t measurements) {
  if (measurements == 0) return 0.0;
  return 8.0 * static_cast<double>(encoded_bytes) / static_cast<double>(measurements);
}

double paper_bits_per_measurement(const QuantizerParams& params, std::size_t groups,
                                  std::size_t measurements) {
  if (measurements == 0) return 0.0;
  const double bits = static_cast<double>(measurements) * (params.l_p + params.l_z) +
                      4.0 * static_cast<double>(groups);
  return bits / static_cast<double>(measurements);
}

bool equivalent(const Message& a, const Message& b, double rotation_tol) {
  if (!(a.header == b.header) || a.body.index() != b.body.index()) return false;
  return std::visit(
      [&](const auto& x) {
        using T = std::decay_t<decltype(x)>;
        const T& y = std::get<T>(b.body);
        if constexpr (std::is_same_v<T, PoseResponse>) {
          return x.t_k == y.t_k && x.t_prev == y.t_prev && x.motion == y.motion &&
                 x.prior_pose_sqrt_cov == y.prior_pose_sqrt_cov &&
                 same_pose(x.T_prev_k, y.T_prev_k, rotation_tol) &&
                 same_pose(x.T_world_body_prev, y.T_world_body_prev, rotation_tol);
        } else if constexpr (std::is_same_v<T, StateUpdate>) {
          return x.t_k == y.t_k && same_pose(x.T_world_body, y.T_world_body, rotation_tol);
        } else {
          return x == y;
        }
      },
      a.body);
}

}  // namespace qlio::protocol
