#include "protocol/scan_codec.hpp"

#include <draco/compression/decode.h>
#include <draco/compression/encode.h>
#include <draco/point_cloud/point_cloud_builder.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <exception>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>

namespace qlio::protocol {
namespace {

constexpr size_t kCountBytes = 4;
constexpr size_t kFloat32PointBytes = 16;
constexpr size_t kInt8RangeBytes = 32;  // f32 min[4], f32 max[4]
constexpr size_t kInt8PointBytes = 4;
constexpr double kInt8MaxCode = 255.0;
constexpr int kMaxDracoBits = 30;
constexpr int kMaxDracoSpeed = 10;
// Draco bitstream header (versions 2.2 and 2.3, point clouds): "DRACO", u8 major, u8 minor, u8
// encoder type (0 = point cloud), u8 method, u16 flags (0x8000 = metadata), then (point clouds, no
// metadata) i32 num_points.
constexpr std::string_view kDracoMagic = "DRACO";
constexpr size_t kDracoEncoderTypeOffset = 7;
constexpr size_t kDracoFlagsOffset = 9;
constexpr size_t kDracoNumPointsOffset = 11;
constexpr size_t kDracoHeaderBytes = 15;
constexpr uint8_t kDracoPointCloud = 0;
constexpr uint16_t kDracoMetadataFlag = 0x8000;

void put_u32(std::vector<uint8_t>& out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<uint8_t>(v >> (8 * i)));
}

void put_f32(std::vector<uint8_t>& out, float v) { put_u32(out, std::bit_cast<uint32_t>(v)); }

/// Reads little-endian fields from a span; the caller checks the length first.
class Reader {
 public:
  explicit Reader(std::span<const uint8_t> bytes) : bytes_(bytes) {}
  size_t remaining() const { return bytes_.size() - pos_; }
  uint8_t u8() { return bytes_[pos_++]; }
  uint32_t u32() {
    uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v |= static_cast<uint32_t>(bytes_[pos_++]) << (8 * i);
    return v;
  }
  float f32() { return std::bit_cast<float>(u32()); }

 private:
  std::span<const uint8_t> bytes_;
  size_t pos_ = 0;
};

uint32_t checked_count(size_t n) {
  if (n > UINT32_MAX) throw std::invalid_argument("encode_scan: more than 2^32-1 points");
  return static_cast<uint32_t>(n);
}

void require_finite(const std::vector<ScanPoint>& points, const char* codec) {
  for (const ScanPoint& p : points) {
    if (!p.p_m.allFinite() || !std::isfinite(p.t_rel_end_s)) {
      throw std::invalid_argument(std::string("encode_scan: non-finite point for ") + codec);
    }
  }
}

std::array<float, 4> channels(const ScanPoint& p) {
  return {p.p_m.x(), p.p_m.y(), p.p_m.z(), p.t_rel_end_s};
}

ScanDecodeResult fail(std::string message) { return ScanDecodeResult{{}, std::move(message)}; }

// ---- kFloat32 ---------------------------------------------------------------------------------

std::vector<uint8_t> encode_float32(const std::vector<ScanPoint>& points) {
  std::vector<uint8_t> out;
  out.reserve(kCountBytes + kFloat32PointBytes * points.size());
  put_u32(out, checked_count(points.size()));
  for (const ScanPoint& p : points) {
    for (float v : channels(p)) put_f32(out, v);
  }
  return out;
}

ScanDecodeResult decode_float32(std::span<const uint8_t> bytes) {
  if (bytes.size() < kCountBytes) return fail("float32 scan: shorter than the point count");
  Reader in(bytes);
  const uint64_t n = in.u32();
  if (in.remaining() != n * kFloat32PointBytes) {
    return fail("float32 scan: " + std::to_string(n) + " points need " +
                std::to_string(n * kFloat32PointBytes) + " bytes, have " +
                std::to_string(in.remaining()));
  }
  ScanDecodeResult result;
  result.points.resize(n);
  for (ScanPoint& p : result.points) {
    p.p_m.x() = in.f32();
    p.p_m.y() = in.f32();
    p.p_m.z() = in.f32();
    p.t_rel_end_s = in.f32();
  }
  return result;
}

// ---- kInt8MinMax ------------------------------------------------------------------------------

uint8_t int8_code(float v, float min, float max) {
  const double span = static_cast<double>(max) - static_cast<double>(min);
  if (!(span > 0.0)) return 0;
  const double code = std::round((static_cast<double>(v) - min) / span * kInt8MaxCode);
  return static_cast<uint8_t>(std::clamp(code, 0.0, kInt8MaxCode));
}

float int8_value(uint8_t code, float min, float max) {
  const double span = static_cast<double>(max) - static_cast<double>(min);
  return static_cast<float>(min + code * span / kInt8MaxCode);
}

std::vector<uint8_t> encode_int8(const std::vector<ScanPoint>& points) {
  require_finite(points, "int8");
  std::vector<uint8_t> out;
  put_u32(out, checked_count(points.size()));
  if (points.empty()) return out;
  std::array<float, 4> min = channels(points.front());
  std::array<float, 4> max = min;
  for (const ScanPoint& p : points) {
    const std::array<float, 4> c = channels(p);
    for (size_t k = 0; k < 4; ++k) {
      min[k] = std::min(min[k], c[k]);
      max[k] = std::max(max[k], c[k]);
    }
  }
  out.reserve(kCountBytes + kInt8RangeBytes + kInt8PointBytes * points.size());
  for (float v : min) put_f32(out, v);
  for (float v : max) put_f32(out, v);
  for (const ScanPoint& p : points) {
    const std::array<float, 4> c = channels(p);
    for (size_t k = 0; k < 4; ++k) out.push_back(int8_code(c[k], min[k], max[k]));
  }
  return out;
}

ScanDecodeResult decode_int8(std::span<const uint8_t> bytes) {
  if (bytes.size() < kCountBytes) return fail("int8 scan: shorter than the point count");
  Reader in(bytes);
  const uint64_t n = in.u32();
  const uint64_t need = n == 0 ? 0 : kInt8RangeBytes + n * kInt8PointBytes;
  if (in.remaining() != need) {
    return fail("int8 scan: " + std::to_string(n) + " points need " + std::to_string(need) +
                " bytes, have " + std::to_string(in.remaining()));
  }
  if (n == 0) return {};
  std::array<float, 4> min{};
  std::array<float, 4> max{};
  for (float& v : min) v = in.f32();
  for (float& v : max) v = in.f32();
  for (size_t k = 0; k < 4; ++k) {
    if (!std::isfinite(min[k]) || !std::isfinite(max[k]) || max[k] < min[k]) {
      return fail("int8 scan: invalid range for channel " + std::to_string(k));
    }
  }
  ScanDecodeResult result;
  result.points.resize(n);
  for (ScanPoint& p : result.points) {
    for (int k = 0; k < 3; ++k) p.p_m[k] = int8_value(in.u8(), min[k], max[k]);
    p.t_rel_end_s = int8_value(in.u8(), min[3], max[3]);
  }
  return result;
}

// ---- kDraco -----------------------------------------------------------------------------------

void check_draco_config(const ScanCodecConfig& config) {
  if (config.draco_quantization_bits < 1 || config.draco_quantization_bits > kMaxDracoBits) {
    throw std::invalid_argument("encode_scan: draco_quantization_bits must be in 1..30");
  }
  if (config.draco_time_quantization_bits < 0 ||
      config.draco_time_quantization_bits > kMaxDracoBits) {
    throw std::invalid_argument("encode_scan: draco_time_quantization_bits must be in 0..30");
  }
  if (config.draco_speed < 0 || config.draco_speed > kMaxDracoSpeed) {
    throw std::invalid_argument("encode_scan: draco_speed must be in 0..10");
  }
}

std::vector<uint8_t> encode_draco(const std::vector<ScanPoint>& points,
                                  const ScanCodecConfig& config) {
  check_draco_config(config);
  require_finite(points, "draco");
  std::vector<uint8_t> out;
  const uint32_t n = checked_count(points.size());
  if (n > kMaxScanPoints)
    throw std::invalid_argument("encode_scan: more than kMaxScanPoints points");
  put_u32(out, n);
  if (n == 0) return out;

  std::vector<float> xyz(3 * points.size());
  std::vector<float> t(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    for (int k = 0; k < 3; ++k) xyz[3 * i + k] = points[i].p_m[k];
    t[i] = points[i].t_rel_end_s;
  }
  draco::PointCloudBuilder builder;
  builder.Start(n);
  const int pos_id = builder.AddAttribute(draco::GeometryAttribute::POSITION, 3, draco::DT_FLOAT32);
  const int t_id = builder.AddAttribute(draco::GeometryAttribute::GENERIC, 1, draco::DT_FLOAT32);
  builder.SetAttributeValuesForAllPoints(pos_id, xyz.data(), 3 * sizeof(float));
  builder.SetAttributeValuesForAllPoints(t_id, t.data(), sizeof(float));
  const std::unique_ptr<draco::PointCloud> cloud = builder.Finalize(/*deduplicate_points=*/false);
  if (!cloud) throw std::runtime_error("encode_scan: Draco point cloud builder failed");

  draco::Encoder encoder;
  encoder.SetAttributeQuantization(draco::GeometryAttribute::POSITION,
                                   config.draco_quantization_bits);
  if (config.draco_time_quantization_bits > 0) {
    encoder.SetAttributeQuantization(draco::GeometryAttribute::GENERIC,
                                     config.draco_time_quantization_bits);
  }
  encoder.SetSpeedOptions(config.draco_speed, config.draco_speed);
  draco::EncoderBuffer buffer;
  const draco::Status status = encoder.EncodePointCloudToBuffer(*cloud, &buffer);
  if (!status.ok()) {
    throw std::runtime_error(std::string("encode_scan: Draco: ") + status.error_msg());
  }
  out.insert(out.end(), buffer.data(), buffer.data() + buffer.size());
  return out;
}

/// The attribute of `type` if it has `components` components and every point maps to a value
/// inside its buffer; nullptr otherwise.
const draco::PointAttribute* checked_attribute(const draco::PointCloud& cloud,
                                               draco::GeometryAttribute::Type type,
                                               int components) {
  const draco::PointAttribute* att = cloud.GetNamedAttribute(type);
  if (att == nullptr || att->num_components() != components || att->buffer() == nullptr) {
    return nullptr;
  }
  const int64_t value_bytes =
      static_cast<int64_t>(components) * draco::DataTypeLength(att->data_type());
  if (value_bytes <= 0 || att->byte_stride() < value_bytes) return nullptr;
  const uint64_t values = att->size();
  const uint64_t needed =
      values == 0 ? 0 : att->byte_offset() + (values - 1) * att->byte_stride() + value_bytes;
  if (att->buffer()->data_size() < needed) return nullptr;
  if (!att->is_mapping_identity() && att->indices_map_size() < cloud.num_points()) return nullptr;
  for (draco::PointIndex i(0); i < cloud.num_points(); ++i) {
    if (att->mapped_index(i).value() >= values) return nullptr;
  }
  return att;
}

ScanDecodeResult decode_draco_cloud(std::span<const uint8_t> bytes) {
  if (bytes.size() < kCountBytes) return fail("draco scan: shorter than the point count");
  Reader in(bytes);
  const uint32_t n = in.u32();
  if (n == 0) {
    if (in.remaining() != 0) return fail("draco scan: bytes after an empty cloud");
    return {};
  }
  if (n > kMaxScanPoints) {
    return fail("draco scan: " + std::to_string(n) + " points exceed the limit " +
                std::to_string(kMaxScanPoints));
  }
  // Draco allocates for its own point count before it notices a short buffer: check that count
  // against ours first (a corrupted count would otherwise allocate gigabytes).
  const std::span<const uint8_t> draco_bytes = bytes.subspan(kCountBytes);
  if (draco_bytes.size() < kDracoHeaderBytes ||
      !std::equal(kDracoMagic.begin(), kDracoMagic.end(), draco_bytes.begin())) {
    return fail("draco scan: no Draco header");
  }
  if (draco_bytes[kDracoEncoderTypeOffset] != kDracoPointCloud) {
    return fail("draco scan: not a Draco point cloud");
  }
  if (draco_bytes[kDracoFlagsOffset + 1] & (kDracoMetadataFlag >> 8)) {
    return fail("draco scan: unexpected Draco metadata");
  }
  Reader draco_header(draco_bytes.subspan(kDracoNumPointsOffset));
  if (const uint32_t draco_n = draco_header.u32(); draco_n != n) {
    return fail("draco scan: header says " + std::to_string(n) + " points, Draco header " +
                std::to_string(draco_n));
  }
  draco::DecoderBuffer buffer;
  buffer.Init(reinterpret_cast<const char*>(draco_bytes.data()), draco_bytes.size());
  draco::Decoder decoder;
  auto decoded = decoder.DecodePointCloudFromBuffer(&buffer);
  if (!decoded.ok()) {
    return fail(std::string("draco scan: ") + decoded.status().error_msg());
  }
  if (buffer.remaining_size() != 0) {  // Draco stops at its cloud's end; the message must too
    return fail("draco scan: " + std::to_string(buffer.remaining_size()) +
                " bytes after the Draco buffer");
  }
  const std::unique_ptr<draco::PointCloud> cloud = std::move(decoded).value();
  if (!cloud) return fail("draco scan: no point cloud");
  if (cloud->num_points() != n) {
    return fail("draco scan: header says " + std::to_string(n) + " points, Draco decoded " +
                std::to_string(cloud->num_points()));
  }
  const draco::PointAttribute* pos =
      checked_attribute(*cloud, draco::GeometryAttribute::POSITION, 3);
  const draco::PointAttribute* time =
      checked_attribute(*cloud, draco::GeometryAttribute::GENERIC, 1);
  if (pos == nullptr) return fail("draco scan: no valid 3-component POSITION attribute");
  if (time == nullptr) return fail("draco scan: no valid 1-component GENERIC time attribute");

  ScanDecodeResult result;
  result.points.resize(n);
  for (draco::PointIndex i(0); i < n; ++i) {
    ScanPoint& p = result.points[i.value()];
    float t = 0.f;
    if (!pos->ConvertValue<float, 3>(pos->mapped_index(i), p.p_m.data()) ||
        !time->ConvertValue<float, 1>(time->mapped_index(i), &t)) {
      return fail("draco scan: attribute value not convertible to float");
    }
    p.t_rel_end_s = t;
  }
  return result;
}

ScanDecodeResult decode_draco(std::span<const uint8_t> bytes) {
  try {
    return decode_draco_cloud(bytes);
  } catch (const std::exception& e) {  // e.g. std::bad_alloc on an absurd count inside Draco
    return fail(std::string("draco scan: ") + e.what());
  }
}

}  // namespace

std::vector<uint8_t> encode_scan(const std::vector<ScanPoint>& points,
                                 const ScanCodecConfig& config) {
  switch (config.codec) {
    case ScanCodec::kFloat32:
      return encode_float32(points);
    case ScanCodec::kInt8MinMax:
      return encode_int8(points);
    case ScanCodec::kDraco:
      return encode_draco(points, config);
  }
  throw std::invalid_argument("encode_scan: unknown codec");
}

ScanDecodeResult decode_scan(std::span<const uint8_t> bytes, ScanCodec codec) {
  switch (codec) {
    case ScanCodec::kFloat32:
      return decode_float32(bytes);
    case ScanCodec::kInt8MinMax:
      return decode_int8(bytes);
    case ScanCodec::kDraco:
      return decode_draco(bytes);
  }
  return fail("unknown scan codec " + std::to_string(static_cast<int>(codec)));
}

}  // namespace qlio::protocol
