#include "protocol/scan_codec.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <vector>

namespace qlio::protocol {
namespace {

using Cloud = std::vector<ScanPoint>;

constexpr std::array<ScanCodec, 3> kCodecs = {ScanCodec::kFloat32, ScanCodec::kInt8MinMax,
                                              ScanCodec::kDraco};

ScanCodecConfig config_for(ScanCodec codec) {
  ScanCodecConfig config;
  config.codec = codec;
  return config;
}

Cloud random_cloud(size_t n, uint32_t seed, float extent_m = 40.f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> xy(-extent_m, extent_m);
  std::uniform_real_distribution<float> z(-2.f, 8.f);
  std::uniform_real_distribution<float> t(-0.1f, 0.f);
  Cloud cloud(n);
  for (ScanPoint& p : cloud) {
    p.p_m = {xy(rng), xy(rng), z(rng)};
    p.t_rel_end_s = t(rng);
  }
  return cloud;
}

/// An OS1-128-like scan: 128 rings over +-22.5 deg elevation, `columns` azimuth columns fired over
/// 0.1 s, each ray cut by the walls, floor and ceiling of a 60 m x 90 m x 11 m box around the
/// sensor (kept when its range is in [1, 50] m). Column-major order, as the Ouster driver emits.
Cloud structured_scan(int columns = 240) {
  constexpr int kRings = 128;
  constexpr double kHalfFov = 22.5 * std::numbers::pi / 180.0;
  const std::array<double, 6> plane_offset_m = {30.0, 30.0, 45.0, 45.0, 1.8, 9.0};
  Cloud cloud;
  for (int c = 0; c < columns; ++c) {
    const double azimuth = 2.0 * std::numbers::pi * c / columns;
    for (int r = 0; r < kRings; ++r) {
      const double elevation = -kHalfFov + 2.0 * kHalfFov * r / (kRings - 1);
      const Eigen::Vector3d dir(std::cos(elevation) * std::cos(azimuth),
                                std::cos(elevation) * std::sin(azimuth), std::sin(elevation));
      double range_m = std::numeric_limits<double>::infinity();
      for (int axis = 0; axis < 3; ++axis) {
        const double d = dir[axis];
        if (std::abs(d) < 1e-9) continue;
        const double offset = d > 0 ? plane_offset_m[2 * axis + 1] : plane_offset_m[2 * axis];
        range_m = std::min(range_m, offset / std::abs(d));
      }
      if (range_m < 1.0 || range_m > 50.0) continue;
      ScanPoint p;
      p.p_m = (range_m * dir).cast<float>();
      p.t_rel_end_s = static_cast<float>(-0.1 + 0.1 * (c + 1) / columns);
      cloud.push_back(p);
    }
  }
  return cloud;
}

struct Bounds {
  Eigen::Vector3f min_m, max_m;
  float t_min_s, t_max_s;
};

Bounds bounds_of(const Cloud& cloud) {
  Bounds b{cloud.front().p_m, cloud.front().p_m, cloud.front().t_rel_end_s,
           cloud.front().t_rel_end_s};
  for (const ScanPoint& p : cloud) {
    b.min_m = b.min_m.cwiseMin(p.p_m);
    b.max_m = b.max_m.cwiseMax(p.p_m);
    b.t_min_s = std::min(b.t_min_s, p.t_rel_end_s);
    b.t_max_s = std::max(b.t_max_s, p.t_rel_end_s);
  }
  return b;
}

uint32_t read_u32_le(const std::vector<uint8_t>& bytes, size_t at) {
  return static_cast<uint32_t>(bytes[at]) | static_cast<uint32_t>(bytes[at + 1]) << 8 |
         static_cast<uint32_t>(bytes[at + 2]) << 16 | static_cast<uint32_t>(bytes[at + 3]) << 24;
}

// ---- float32 ----------------------------------------------------------------------------------

TEST(ScanCodecFloat32, RoundTripIsBitExactAndLayoutIsLittleEndian) {
  Cloud cloud = random_cloud(500, 1);
  cloud[0].p_m = {1.f, -2.f, 0.5f};
  cloud[0].t_rel_end_s = -0.f;
  cloud[1].p_m.x() = std::numeric_limits<float>::denorm_min();
  const std::vector<uint8_t> bytes = encode_scan(cloud, config_for(ScanCodec::kFloat32));
  ASSERT_EQ(bytes.size(), 4u + 16u * cloud.size());
  EXPECT_EQ(read_u32_le(bytes, 0), 500u);
  EXPECT_EQ(read_u32_le(bytes, 4), 0x3f800000u);   // 1.0f
  EXPECT_EQ(read_u32_le(bytes, 8), 0xc0000000u);   // -2.0f
  EXPECT_EQ(read_u32_le(bytes, 12), 0x3f000000u);  // 0.5f
  EXPECT_EQ(read_u32_le(bytes, 16), 0x80000000u);  // -0.0f

  const ScanDecodeResult decoded = decode_scan(bytes, ScanCodec::kFloat32);
  ASSERT_TRUE(decoded.ok()) << decoded.error;
  ASSERT_EQ(decoded.points.size(), cloud.size());
  for (size_t i = 0; i < cloud.size(); ++i) {
    EXPECT_EQ(std::memcmp(decoded.points[i].p_m.data(), cloud[i].p_m.data(), 12), 0) << i;
    EXPECT_EQ(std::memcmp(&decoded.points[i].t_rel_end_s, &cloud[i].t_rel_end_s, 4), 0) << i;
  }
}

TEST(ScanCodecFloat32, RejectsTrailingBytesAndInflatedCount) {
  std::vector<uint8_t> bytes = encode_scan(random_cloud(3, 2), config_for(ScanCodec::kFloat32));
  std::vector<uint8_t> longer = bytes;
  longer.push_back(0);
  EXPECT_FALSE(decode_scan(longer, ScanCodec::kFloat32).ok());
  bytes[3] = 0xff;  // count 0xff000003: must not be trusted
  const ScanDecodeResult r = decode_scan(bytes, ScanCodec::kFloat32);
  EXPECT_FALSE(r.ok());
  EXPECT_TRUE(r.points.empty());
}

// ---- int8 -------------------------------------------------------------------------------------

TEST(ScanCodecInt8, LayoutAndCodesMatchTheMinMaxFormula) {
  Cloud cloud(3);
  cloud[0].p_m = {0.f, 5.f, -1.f};
  cloud[1].p_m = {1.f, 5.f, 0.f};
  cloud[2].p_m = {2.f, 5.f, 3.f};
  cloud[0].t_rel_end_s = -0.1f;
  cloud[1].t_rel_end_s = -0.05f;
  cloud[2].t_rel_end_s = 0.f;
  const std::vector<uint8_t> bytes = encode_scan(cloud, config_for(ScanCodec::kInt8MinMax));
  ASSERT_EQ(bytes.size(), 36u + 4u * 3u);
  EXPECT_EQ(read_u32_le(bytes, 0), 3u);
  EXPECT_EQ(read_u32_le(bytes, 4), 0x00000000u);   // min x = 0
  EXPECT_EQ(read_u32_le(bytes, 8), 0x40a00000u);   // min y = 5
  EXPECT_EQ(read_u32_le(bytes, 12), 0xbf800000u);  // min z = -1
  EXPECT_EQ(read_u32_le(bytes, 20), 0x40000000u);  // max x = 2
  EXPECT_EQ(read_u32_le(bytes, 28), 0x40400000u);  // max z = 3
  // x: 0, 1, 2 of [0, 2] -> 0, round(127.5) = 128, 255; y is constant -> 0; z: 0, 63.75 -> 64, 255.
  const std::vector<uint8_t> codes(bytes.begin() + 36, bytes.end());
  EXPECT_EQ(codes, (std::vector<uint8_t>{0, 0, 0, 0, 128, 0, 64, 128, 255, 0, 255, 255}));

  const ScanDecodeResult decoded = decode_scan(bytes, ScanCodec::kInt8MinMax);
  ASSERT_TRUE(decoded.ok()) << decoded.error;
  EXPECT_FLOAT_EQ(decoded.points[1].p_m.x(), 128.f * 2.f / 255.f);
  EXPECT_FLOAT_EQ(decoded.points[1].p_m.y(), 5.f);
  EXPECT_NEAR(decoded.points[1].p_m.z(), -1.0 + 64.0 * 4.0 / 255.0, 1e-6);
  EXPECT_FLOAT_EQ(decoded.points[2].p_m.z(), 3.f);
  EXPECT_FLOAT_EQ(decoded.points[0].t_rel_end_s, -0.1f);
}

TEST(ScanCodecInt8, ReconstructionErrorIsAtMostHalfAStep) {
  for (uint32_t seed = 0; seed < 20; ++seed) {
    const Cloud cloud = random_cloud(1000 + 37 * seed, seed, 5.f + 10.f * seed);
    const Bounds b = bounds_of(cloud);
    const ScanDecodeResult decoded =
        decode_scan(encode_scan(cloud, config_for(ScanCodec::kInt8MinMax)), ScanCodec::kInt8MinMax);
    ASSERT_TRUE(decoded.ok()) << decoded.error;
    ASSERT_EQ(decoded.points.size(), cloud.size());
    // + float rounding of the decoded value: 1 ulp of the largest magnitude.
    const float ulp_m = std::max(b.max_m.cwiseAbs().maxCoeff(), b.min_m.cwiseAbs().maxCoeff()) *
                        std::numeric_limits<float>::epsilon();
    const Eigen::Vector3f tol_m = (b.max_m - b.min_m) / 510.f + Eigen::Vector3f::Constant(ulp_m);
    const float tol_t_s = (b.t_max_s - b.t_min_s) / 510.f + 1e-7f;
    float worst_ratio = 0.f;
    for (size_t i = 0; i < cloud.size(); ++i) {
      const Eigen::Vector3f err = (decoded.points[i].p_m - cloud[i].p_m).cwiseAbs();
      ASSERT_TRUE((err.array() <= tol_m.array()).all()) << "seed " << seed << " point " << i;
      ASSERT_LE(std::abs(decoded.points[i].t_rel_end_s - cloud[i].t_rel_end_s), tol_t_s);
      worst_ratio = std::max(worst_ratio, err.x() / ((b.max_m.x() - b.min_m.x()) / 510.f));
    }
    EXPECT_GT(worst_ratio, 0.9f) << "the bound should be nearly reached on 1000 random points";
  }
}

TEST(ScanCodecInt8, RejectsInvalidRanges) {
  std::vector<uint8_t> bytes = encode_scan(random_cloud(4, 3), config_for(ScanCodec::kInt8MinMax));
  std::vector<uint8_t> swapped = bytes;  // min x > max x
  std::copy(bytes.begin() + 20, bytes.begin() + 24, swapped.begin() + 4);
  std::copy(bytes.begin() + 4, bytes.begin() + 8, swapped.begin() + 20);
  EXPECT_FALSE(decode_scan(swapped, ScanCodec::kInt8MinMax).ok());
  std::vector<uint8_t> nan = bytes;
  nan[4] = 0x00, nan[5] = 0x00, nan[6] = 0xc0, nan[7] = 0x7f;
  EXPECT_FALSE(decode_scan(nan, ScanCodec::kInt8MinMax).ok());
}

// ---- draco ------------------------------------------------------------------------------------

/// Every original point has a distinct decoded point within the tolerances (greedy one-to-one
/// matching by nearest neighbour, brute force).
void expect_matched(const Cloud& original, const Cloud& decoded, float tol_m, float tol_t_s) {
  ASSERT_EQ(decoded.size(), original.size());
  std::vector<bool> used(decoded.size(), false);
  for (size_t i = 0; i < original.size(); ++i) {
    size_t best = decoded.size();
    float best_d = std::numeric_limits<float>::infinity();
    for (size_t j = 0; j < decoded.size(); ++j) {
      if (used[j]) continue;
      const float d = (decoded[j].p_m - original[i].p_m).cwiseAbs().maxCoeff();
      if (d <= tol_m && std::abs(decoded[j].t_rel_end_s - original[i].t_rel_end_s) <= tol_t_s &&
          d < best_d) {
        best_d = d;
        best = j;
      }
    }
    ASSERT_LT(best, decoded.size()) << "no decoded point within tolerance of point " << i;
    used[best] = true;
  }
}

TEST(ScanCodecDraco, ReconstructionIsWithinTheQuantizationStep) {
  for (int bits : {8, 11, 14}) {
    const Cloud cloud = random_cloud(1500, 10 + bits);
    const Bounds b = bounds_of(cloud);
    const float cube_m = (b.max_m - b.min_m).maxCoeff();  // Draco quantizes over a bounding cube
    ScanCodecConfig config = config_for(ScanCodec::kDraco);
    config.draco_quantization_bits = bits;
    const ScanDecodeResult decoded = decode_scan(encode_scan(cloud, config), ScanCodec::kDraco);
    ASSERT_TRUE(decoded.ok()) << decoded.error;
    const float tol_m = cube_m / std::ldexp(1.f, bits) + 1e-5f;
    const float tol_t_s = (b.t_max_s - b.t_min_s) / std::ldexp(1.f, 16) + 1e-7f;
    SCOPED_TRACE(bits);
    expect_matched(cloud, decoded.points, tol_m, tol_t_s);
  }
}

TEST(ScanCodecDraco, RawTimeIsExact) {
  const Cloud cloud = random_cloud(300, 4);
  ScanCodecConfig config = config_for(ScanCodec::kDraco);
  config.draco_time_quantization_bits = 0;
  const ScanDecodeResult decoded = decode_scan(encode_scan(cloud, config), ScanCodec::kDraco);
  ASSERT_TRUE(decoded.ok()) << decoded.error;
  const Bounds b = bounds_of(cloud);
  expect_matched(cloud, decoded.points, (b.max_m - b.min_m).maxCoeff() / 256.f + 1e-5f, 0.f);
}

TEST(ScanCodecDraco, DegenerateCloudsRoundTrip) {
  for (size_t n : {1, 2, 50}) {
    Cloud cloud(n);  // all points identical: zero range on every axis
    for (ScanPoint& p : cloud) p = {{3.f, -4.f, 1.f}, -0.02f};
    const ScanDecodeResult decoded =
        decode_scan(encode_scan(cloud, config_for(ScanCodec::kDraco)), ScanCodec::kDraco);
    ASSERT_TRUE(decoded.ok()) << decoded.error;
    expect_matched(cloud, decoded.points, 1e-5f, 1e-7f);
  }
}

TEST(ScanCodecDraco, RejectsAHeaderCountThatDisagreesWithDraco) {
  std::vector<uint8_t> bytes = encode_scan(random_cloud(20, 5), config_for(ScanCodec::kDraco));
  EXPECT_EQ(read_u32_le(bytes, 0), 20u);
  bytes[0] = 21;
  EXPECT_FALSE(decode_scan(bytes, ScanCodec::kDraco).ok());
}

TEST(ScanCodecDraco, RejectsACorruptedDracoPointCountWithoutAllocatingForIt) {
  const std::vector<uint8_t> valid =
      encode_scan(random_cloud(40, 5), config_for(ScanCodec::kDraco));
  ASSERT_EQ(std::string(valid.begin() + 4, valid.begin() + 9), "DRACO");
  EXPECT_EQ(read_u32_le(valid, 4 + 11), 40u);  // Draco's own i32 num_points
  std::vector<uint8_t> bytes = valid;
  bytes[4 + 14] = 0x4d;  // Draco count 0x4d000028 (this made Draco 1.5.5 allocate ~30 GB)
  EXPECT_FALSE(decode_scan(bytes, ScanCodec::kDraco).ok());
  bytes[0] = 0x28, bytes[1] = 0x00, bytes[2] = 0x00, bytes[3] = 0x4d;  // both counts agree
  const ScanDecodeResult r = decode_scan(bytes, ScanCodec::kDraco);
  EXPECT_FALSE(r.ok());
  EXPECT_NE(r.error.find("limit"), std::string::npos) << r.error;
}

TEST(ScanCodecDraco, EightBitsIsWellBelowHalfOfFloat32OnAStructuredScan) {
  const Cloud scan = structured_scan();
  ASSERT_GT(scan.size(), 25000u);
  const size_t float_bytes = encode_scan(scan, config_for(ScanCodec::kFloat32)).size();
  const std::vector<uint8_t> draco = encode_scan(scan, config_for(ScanCodec::kDraco));
  EXPECT_LT(draco.size(), float_bytes / 2) << draco.size() << " vs " << float_bytes;
  const ScanDecodeResult decoded = decode_scan(draco, ScanCodec::kDraco);
  ASSERT_TRUE(decoded.ok()) << decoded.error;
  EXPECT_EQ(decoded.points.size(), scan.size());
}

TEST(ScanCodecDraco, EncodeRejectsBadOptionsAndNonFinitePoints) {
  const Cloud cloud = random_cloud(5, 6);
  ScanCodecConfig config = config_for(ScanCodec::kDraco);
  config.draco_quantization_bits = 0;
  EXPECT_THROW(encode_scan(cloud, config), std::invalid_argument);
  config.draco_quantization_bits = 31;
  EXPECT_THROW(encode_scan(cloud, config), std::invalid_argument);
  config = config_for(ScanCodec::kDraco);
  config.draco_speed = 11;
  EXPECT_THROW(encode_scan(cloud, config), std::invalid_argument);
  Cloud bad = cloud;
  bad[2].p_m.y() = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THROW(encode_scan(bad, config_for(ScanCodec::kDraco)), std::invalid_argument);
  EXPECT_THROW(encode_scan(bad, config_for(ScanCodec::kInt8MinMax)), std::invalid_argument);
  EXPECT_NO_THROW(encode_scan(bad, config_for(ScanCodec::kFloat32)));
}

// ---- all codecs -------------------------------------------------------------------------------

TEST(ScanCodecAll, EmptyCloudRoundTrips) {
  for (ScanCodec codec : kCodecs) {
    const std::vector<uint8_t> bytes = encode_scan({}, config_for(codec));
    EXPECT_EQ(bytes.size(), 4u) << to_string(codec);
    const ScanDecodeResult decoded = decode_scan(bytes, codec);
    EXPECT_TRUE(decoded.ok()) << to_string(codec) << ": " << decoded.error;
    EXPECT_TRUE(decoded.points.empty());
  }
}

TEST(ScanCodecAll, EveryTruncationIsRejected) {
  const Cloud cloud = random_cloud(12, 7);
  for (ScanCodec codec : kCodecs) {
    const std::vector<uint8_t> bytes = encode_scan(cloud, config_for(codec));
    ASSERT_TRUE(decode_scan(bytes, codec).ok()) << to_string(codec);
    for (size_t len = 0; len < bytes.size(); ++len) {
      const std::vector<uint8_t> prefix(bytes.begin(), bytes.begin() + len);
      const ScanDecodeResult r = decode_scan(prefix, codec);
      EXPECT_FALSE(r.ok()) << to_string(codec) << " prefix " << len << " of " << bytes.size();
      EXPECT_TRUE(r.points.empty());
    }
  }
}

TEST(ScanCodecAll, AppendedBytesAreRejected) {
  for (ScanCodec codec : kCodecs) {
    for (const size_t n : {0, 1, 12, 300}) {
      std::vector<uint8_t> bytes = encode_scan(random_cloud(n, 9), config_for(codec));
      ASSERT_TRUE(decode_scan(bytes, codec).ok()) << to_string(codec) << " n " << n;
      for (int extra = 1; extra <= 3; ++extra) {
        bytes.push_back(0);
        const ScanDecodeResult r = decode_scan(bytes, codec);
        EXPECT_FALSE(r.ok()) << to_string(codec) << " n " << n << " + " << extra << " bytes";
        EXPECT_TRUE(r.points.empty());
      }
    }
  }
}

TEST(ScanCodecAll, GarbageAndCorruptionNeverCrash) {
  std::mt19937 rng(8);
  std::uniform_int_distribution<int> byte(0, 255);
  for (ScanCodec codec : kCodecs) {
    const std::vector<uint8_t> valid = encode_scan(random_cloud(40, 9), config_for(codec));
    int rejected = 0;
    for (int trial = 0; trial < 2000; ++trial) {
      std::vector<uint8_t> bytes;
      if (trial % 2 == 0) {  // random bytes of a random length
        bytes.resize(std::uniform_int_distribution<size_t>(0, 300)(rng));
        for (uint8_t& b : bytes) b = static_cast<uint8_t>(byte(rng));
      } else {  // a valid buffer with a few random bytes overwritten (Draco header intact or not)
        bytes = valid;
        const int flips = 1 + trial % 4;
        for (int f = 0; f < flips; ++f) {
          bytes[std::uniform_int_distribution<size_t>(0, bytes.size() - 1)(rng)] =
              static_cast<uint8_t>(byte(rng));
        }
      }
      const ScanDecodeResult r = decode_scan(bytes, codec);
      if (r.ok()) {
        EXPECT_EQ(r.points.size(), bytes.size() >= 4 ? read_u32_le(bytes, 0) : 0u);
      } else {
        ++rejected;
        EXPECT_TRUE(r.points.empty());
      }
    }
    EXPECT_GT(rejected, 1000) << to_string(codec);
  }
}

}  // namespace
}  // namespace qlio::protocol
