#include "protocol/quantizer.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>

namespace qlio::protocol {
namespace {

using ::testing::HasSubstr;

QuantizerParams params(int l_p, int l_n, int l_z, RqMode mode = RqMode::kNormal) {
  QuantizerParams p;
  p.l_p = l_p;
  p.l_n = l_n;
  p.l_z = l_z;
  p.r_max_m = 200.0;
  p.r_thr_m = 0.08;
  p.mode = mode;
  return p;
}

TEST(Quantizer, PointCodeThreeBits) {
  const Quantizer q(params(3, 3, 2));
  EXPECT_EQ(q.point_quantizer().step(), 50.0);  // 400 / 2^3 = 2^(1-3) 200
  EXPECT_EQ(q.point_code(-1.0), 3u);            // floor(199 / 50) = 3
  EXPECT_EQ(q.point_value(3), -25.0);           // -200 + 3.5 * 50
  EXPECT_EQ(q.point_quantizer().interval(3), (Interval{-50.0, 0.0}));
  EXPECT_EQ(q.point_code(-200.0), 0u);
  EXPECT_EQ(q.point_value(0), -175.0);
  EXPECT_EQ(q.point_code(199.99), 7u);
  EXPECT_EQ(q.point_value(7), 175.0);
  // clamping at both ends and beyond
  EXPECT_EQ(q.point_code(200.0), 7u);
  EXPECT_EQ(q.point_code(1e9), 7u);
  EXPECT_EQ(q.point_code(-200.0001), 0u);
  EXPECT_EQ(q.point_code(-1e9), 0u);
  EXPECT_EQ(q.point_code(std::numeric_limits<double>::infinity()), 7u);
  EXPECT_EQ(q.point_code(std::nan("")), 0u);
}

TEST(Quantizer, PointValueIsThePapersFp) {
  std::mt19937 rng(7);
  for (int l_p = 1; l_p <= 16; ++l_p) {
    const Quantizer q(params(l_p, 3, 2));
    const double r = 200.0;
    const double step = std::pow(2.0, 1 - l_p) * r;
    std::uniform_real_distribution<double> p(-r, r);
    for (int i = 0; i < 200; ++i) {
      const double v = p(rng);
      // paper: floor((p + r) / (2^(1-l_p) r)) 2^(1-l_p) r - r + 2^(-l_p) r
      const double paper = std::floor((v + r) / step) * step - r + std::pow(2.0, -l_p) * r;
      ASSERT_NEAR(q.point_value(q.point_code(v)), paper, 1e-9) << l_p << " " << v;
      ASSERT_LE(std::abs(q.point_value(q.point_code(v)) - v), step / 2 + 1e-9);
    }
  }
}

TEST(Quantizer, PointVectorsAreCodedPerCoordinate) {
  // l_p 12 over +-200 m: step 400 / 4096 = 0.09765625 m (exact in binary).
  const Quantizer q(params(12, 3, 2));
  uint32_t codes[3];
  q.point_codes(Eigen::Vector3d(0.03, -0.2, 150.0), codes);
  EXPECT_EQ(codes[0], 2048u);  // floor(200.03 / step) = floor(2048.31)
  EXPECT_EQ(codes[1], 2045u);  // floor(199.8 / step) = floor(2045.95)
  EXPECT_EQ(codes[2], 3584u);  // 350 / step, exactly
  EXPECT_EQ(q.point_vector(codes), Eigen::Vector3d(0.048828125, -0.244140625, 150.048828125));
  EXPECT_EQ(q.reconstructed_point(Eigen::Vector3d(0.03, -0.2, 150.0)), q.point_vector(codes));
}

TEST(Quantizer, SignedResidualInNormalMode) {
  const Quantizer q(params(12, 3, 2));
  EXPECT_EQ(q.residual_quantizer().step(), 0.04);
  EXPECT_EQ(q.residual_code(0.01), 2u);  // floor(0.09 / 0.04)
  EXPECT_NEAR(q.residual_interval(2).lo_m, 0.0, 1e-15);
  EXPECT_NEAR(q.residual_interval(2).hi_m, 0.04, 1e-15);
  EXPECT_NEAR(q.residual_value(2), 0.02, 1e-15);
  EXPECT_EQ(q.residual_code(-0.01), 1u);
  EXPECT_NEAR(q.residual_value(1), -0.02, 1e-15);
  EXPECT_EQ(q.residual_code(-0.08), 0u);
  EXPECT_NEAR(q.residual_value(0), -0.06, 1e-15);
  EXPECT_EQ(q.residual_code(0.079), 3u);
  EXPECT_NEAR(q.residual_value(3), 0.06, 1e-15);
  EXPECT_EQ(q.residual_code(0.5), 3u);
}

TEST(Quantizer, ResidualNormInResidualVectorMode) {
  const Quantizer q(params(12, 3, 2, RqMode::kResidualVector));
  EXPECT_EQ(q.residual_quantizer().step(), 0.02);  // 2^(-2) 0.08, the paper's f_z
  EXPECT_EQ(q.residual_code(0.05), 2u);
  EXPECT_NEAR(q.residual_value(2), 0.05, 1e-15);
  EXPECT_NEAR(q.residual_interval(2).lo_m, 0.04, 1e-15);
  EXPECT_NEAR(q.residual_interval(2).hi_m, 0.06, 1e-15);
  EXPECT_EQ(q.residual_code(0.0), 0u);
  EXPECT_NEAR(q.residual_value(0), 0.01, 1e-15);
  EXPECT_EQ(q.residual_code(-0.01), 0u);  // clamped
}

TEST(Quantizer, ResidualIntervalContainsTheResidual) {
  std::mt19937 rng(3);
  for (RqMode mode : {RqMode::kNormal, RqMode::kResidualVector}) {
    for (int l_z = 1; l_z <= 8; ++l_z) {
      const Quantizer q(params(12, 3, l_z, mode));
      std::uniform_real_distribution<double> z(mode == RqMode::kNormal ? -0.08 : 0.0, 0.08);
      for (int i = 0; i < 100; ++i) {
        const double v = z(rng);
        const uint32_t c = q.residual_code(v);
        ASSERT_LE(c, (1u << l_z) - 1);
        const Interval in = q.residual_interval(c);
        ASSERT_LE(in.lo_m, v + 1e-15);
        ASSERT_GE(in.hi_m, v - 1e-15);
        ASSERT_NEAR(q.residual_value(c), 0.5 * (in.lo_m + in.hi_m), 1e-15);
      }
    }
  }
}

// The dither sequence is splitmix64 (oracle: its published first output from state 0,
// 0xE220A8397B1DCDAF), scaled to [-step / 2, step / 2); over many members it is uniform there.
TEST(Quantizer, TheDitherIsSplitmix64UniformOverOneCell) {
  QuantizerParams p = params(12, 3, 2);
  p.r_thr_m = 0.04;  // cells of 2 cm
  EXPECT_EQ(Quantizer(p).residual_dither_m(0, 0), 0.0) << "off unless asked";
  p.dither = true;
  const Quantizer q(p);
  const double step = q.residual_quantizer().step();
  ASSERT_DOUBLE_EQ(step, 0.02);
  const double u0 = static_cast<double>(0xE220A8397B1DCDAFull >> 11) * std::ldexp(1.0, -53);
  EXPECT_EQ(q.residual_dither_m(0, 0), step * (u0 - 0.5));
  EXPECT_EQ(q.residual_dither_m(7, 3), q.residual_dither_m(7, 3)) << "a function of its inputs";
  EXPECT_NE(q.residual_dither_m(7, 3), q.residual_dither_m(8, 3));
  EXPECT_NE(q.residual_dither_m(7, 3), q.residual_dither_m(7, 4));
  constexpr int kBins = 10, kDraws = 20000;
  std::vector<int> histogram(kBins, 0);
  double sum = 0.0;
  for (uint32_t i = 0; i < kDraws; ++i) {
    const double d = q.residual_dither_m(1000 + i / 300, i % 300);
    ASSERT_GE(d, -0.5 * step);
    ASSERT_LT(d, 0.5 * step);
    sum += d;
    ++histogram[static_cast<size_t>((d / step + 0.5) * kBins)];
  }
  for (const int count : histogram) EXPECT_NEAR(count, kDraws / kBins, 5 * 30) << "5 sigma";
  EXPECT_NEAR(sum / kDraws, 0.0, 5 * step / std::sqrt(12.0 * kDraws));
}

// Subtractive dither: the interval still holds the residual, and the reconstruction error z -
// midpoint is uniform over a cell whatever z is, so the midpoints of one constant residual
// average to it; without dither every midpoint is the cell's (1.7 mm off for 8.3 mm). (The end
// cells reach the gate, so the average is taken where z + d stays in the inner cells.)
TEST(Quantizer, DitheredIntervalsHoldTheResidualAndTheirMidpointsAverageToIt) {
  QuantizerParams p = params(12, 3, 2);
  p.r_thr_m = 0.04;
  p.r_gate_m = 0.3;
  p.dither = true;
  const Quantizer q(p);
  for (const double z : {0.0083, -0.0061, 0.0, 0.013, 0.019999, -0.0371, -0.25, 0.2999, -0.2999}) {
    double sum = 0.0;
    constexpr int kMembers = 4000;
    for (uint32_t i = 0; i < kMembers; ++i) {
      const Interval in = q.dithered_residual_interval(q.dithered_residual_code(z, 42, i), 42, i);
      ASSERT_LE(in.lo_m, z) << z << " " << i;
      ASSERT_GT(in.hi_m, z) << z << " " << i;
      sum += 0.5 * (in.lo_m + in.hi_m);
    }
    if (std::abs(z) <= 0.01) {
      EXPECT_NEAR(sum / kMembers, z, 4 * 0.02 / std::sqrt(12.0 * kMembers)) << z;
    }
  }
  // A closed quantizer (the gate at r_thr): z + d beyond the range clamps into an end cell, whose
  // interval still reaches the gate.
  p.r_gate_m = 0.0;
  const Quantizer closed(p);
  for (uint32_t i = 0; i < 200; ++i) {
    for (const double z : {0.0399, -0.0399}) {
      const Interval in =
          closed.dithered_residual_interval(closed.dithered_residual_code(z, 3, i), 3, i);
      ASSERT_LE(in.lo_m, z) << i;
      ASSERT_GT(in.hi_m, z) << i;
    }
  }
  const Quantizer plain(params(12, 3, 2));
  EXPECT_EQ(plain.dithered_residual_interval(plain.residual_code(0.0083), 42, 5),
            plain.residual_interval(plain.residual_code(0.0083)));
}

TEST(Quantizer, AcceptsResidualStrictlyInsideThreshold) {
  const Quantizer q(params(12, 3, 2));
  EXPECT_TRUE(q.accepts_residual(0.0799));
  EXPECT_TRUE(q.accepts_residual(-0.0799));
  EXPECT_FALSE(q.accepts_residual(0.08));
  EXPECT_FALSE(q.accepts_residual(-0.08));
  EXPECT_FALSE(q.accepts_residual(std::nan("")));
}

TEST(Quantizer, AGateBeyondTheRangeSaturatesTheEndCellsUpToIt) {
  QuantizerParams p = params(12, 3, 2);  // r_thr 0.08: cells of 0.04
  p.r_gate_m = 0.2;
  const Quantizer q(p);
  EXPECT_EQ(q.residual_gate_m(), 0.2);
  EXPECT_TRUE(q.accepts_residual(0.1999));
  EXPECT_TRUE(q.accepts_residual(-0.1999));
  EXPECT_FALSE(q.accepts_residual(0.2));
  EXPECT_FALSE(q.accepts_residual(std::nan("")));
  // Codes and midpoints are the closed quantizer's; only the end intervals reach the gate.
  EXPECT_EQ(q.residual_code(0.15), 3u);
  EXPECT_EQ(q.residual_code(-0.15), 0u);
  EXPECT_NEAR(q.residual_value(3), 0.06, 1e-15);
  EXPECT_NEAR(q.residual_interval(0).lo_m, -0.2, 1e-15);
  EXPECT_NEAR(q.residual_interval(0).hi_m, -0.04, 1e-15);
  EXPECT_NEAR(q.residual_interval(1).lo_m, -0.04, 1e-15);
  EXPECT_NEAR(q.residual_interval(2).hi_m, 0.04, 1e-15);
  EXPECT_NEAR(q.residual_interval(3).lo_m, 0.04, 1e-15);
  EXPECT_NEAR(q.residual_interval(3).hi_m, 0.2, 1e-15);
  // Every accepted residual lies in its code's interval.
  for (double z = -0.1995; z < 0.2; z += 0.001) {
    const Interval in = q.residual_interval(q.residual_code(z));
    ASSERT_LE(in.lo_m, z);
    ASSERT_GE(in.hi_m, z);
  }
  // kResidualVector: z = |n| over [0, 0.08), cells of 0.02; the top one reaches the gate, and the
  // key's residual is clamped to the top midpoint 0.07 (the direction survives saturation).
  p.mode = RqMode::kResidualVector;
  const Quantizer v(p);
  EXPECT_NEAR(v.residual_interval(0).lo_m, 0.0, 1e-15);
  EXPECT_NEAR(v.residual_interval(3).lo_m, 0.06, 1e-15);
  EXPECT_NEAR(v.residual_interval(3).hi_m, 0.2, 1e-15);
  EXPECT_NEAR(v.residual_in_range(0.15), 0.07, 1e-15);
  EXPECT_NEAR(v.residual_in_range(-0.15), -0.07, 1e-15);
  EXPECT_EQ(v.residual_in_range(0.03), 0.03);
  const Eigen::Vector3d u(0.6, 0.0, 0.8);
  EXPECT_EQ(v.bucket_key(v.residual_in_range(0.15) * u), v.bucket_key(0.07 * u));
  EXPECT_NE(v.bucket_key(0.15 * u), v.bucket_key(0.07 * u));  // unclamped, the axes saturate
  // r_gate 0 is the paper's closed quantizer: the gate is r_thr, the end cells are cells.
  const Quantizer closed(params(12, 3, 2));
  EXPECT_EQ(closed.residual_gate_m(), 0.08);
  EXPECT_NEAR(closed.residual_interval(3).hi_m, 0.08, 1e-15);
}

TEST(Quantizer, NormalBucketKeyPacking) {
  const Quantizer q(params(12, 3, 2));  // axis step 0.25 over [-1, 1)
  EXPECT_EQ(q.key_count(), 512u);
  // (0, 0, 1): c = (4, 4, clamp(8) = 7) -> 4 << 6 | 4 << 3 | 7
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(0, 0, 1)), 295u);
  // (-0.6, 0, 0.8): c = (floor(1.6), 4, floor(7.2)) = (1, 4, 7)
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(-0.6, 0, 0.8)), 103u);
  const Eigen::Vector3d v = q.bucket_vector(295);
  EXPECT_EQ(v, Eigen::Vector3d(0.125, 0.125, 0.875));
  const double norm = std::sqrt(0.125 * 0.125 * 2 + 0.875 * 0.875);
  EXPECT_TRUE(q.bucket_normal(295).isApprox(Eigen::Vector3d(0.125, 0.125, 0.875) / norm, 1e-15));
  EXPECT_EQ(q.bucket_vector(103), Eigen::Vector3d(-0.625, 0.125, 0.875));
  EXPECT_EQ(q.bucket_vector(0), Eigen::Vector3d(-0.875, -0.875, -0.875));
  EXPECT_EQ(q.bucket_vector(511), Eigen::Vector3d(0.875, 0.875, 0.875));
}

TEST(Quantizer, ResidualVectorBucketKey) {
  const Quantizer q(params(12, 2, 2, RqMode::kResidualVector));  // step 0.04 over [-0.08, 0.08)
  EXPECT_EQ(q.key_count(), 64u);
  // n = (0.01, -0.03, 0.05): c = (floor(2.25), floor(1.25), floor(3.25)) = (2, 1, 3)
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(0.01, -0.03, 0.05)), (2u << 4) | (1u << 2) | 3u);
  const Eigen::Vector3d v = q.bucket_vector(39);
  EXPECT_NEAR(v.x(), 0.02, 1e-15);
  EXPECT_NEAR(v.y(), -0.02, 1e-15);
  EXPECT_NEAR(v.z(), 0.06, 1e-15);
  EXPECT_NEAR(q.bucket_normal(39).norm(), 1.0, 1e-15);
  // clamped at the ends
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(1, 1, 1)), 63u);
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(-1, -1, -1)), 0u);
}

TEST(Quantizer, WidestKeyFits24Bits) {
  const Quantizer q(params(12, 8, 2));
  EXPECT_EQ(q.key_count(), 1u << 24);
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(1, 1, 1)), (1u << 24) - 1);
  EXPECT_EQ(q.bucket_key(Eigen::Vector3d(-1, 1, -1)), 255u << 8);
}

TEST(CanonicalNormal, FlipsIntoTheUpperHemisphere) {
  struct Case {
    Eigen::Vector3d u, want;
    bool flips;
  };
  const Case cases[] = {
      {{0, 0, -1}, {0, 0, 1}, true},
      {{0.3, 0.4, 0.1}, {0.3, 0.4, 0.1}, false},
      {{0.6, -0.8, -0.0}, {-0.6, 0.8, 0.0}, true},  // u_z == 0 (-0 too): decided by u_y
      {{0.6, 0.8, 0.0}, {0.6, 0.8, 0.0}, false},
      {{-1, 0, 0}, {1, 0, 0}, true},  // u_z == u_y == 0: decided by u_x
      {{1, 0, 0}, {1, 0, 0}, false},
      {{0.5, 0.5, -0.1}, {-0.5, -0.5, 0.1}, true},
  };
  for (const Case& c : cases) {
    Eigen::Vector3d u = c.u;
    double z = 0.03;
    canonical_normal(u, z);
    EXPECT_EQ(u, c.want) << c.u.transpose();
    EXPECT_EQ(z, c.flips ? -0.03 : 0.03) << c.u.transpose();
  }
}

TEST(QuantizerParamsValidation, NamesTheField) {
  auto message = [](QuantizerParams p) {
    try {
      validate(p);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no throw");
  };
  QuantizerParams p;
  EXPECT_EQ(message(p), "no throw");
  p = {};
  p.l_p = 0;
  EXPECT_THAT(message(p), HasSubstr("l_p"));
  p = {};
  p.l_p = 17;
  EXPECT_THAT(message(p), HasSubstr("l_p = 17"));
  p = {};
  p.l_n = 9;
  EXPECT_THAT(message(p), HasSubstr("l_n = 9"));
  p = {};
  p.l_z = 0;
  EXPECT_THAT(message(p), HasSubstr("l_z = 0"));
  p = {};
  p.dither = true;
  p.mode = RqMode::kResidualVector;
  EXPECT_THAT(message(p), HasSubstr("dither needs mode kNormal"));
  p = {};
  p.r_max_m = 0.0;
  EXPECT_THAT(message(p), HasSubstr("r_max_m"));
  p = {};
  p.r_thr_m = std::nan("");
  EXPECT_THAT(message(p), HasSubstr("r_thr_m"));
  p = {};
  p.r_gate_m = 0.05;  // below r_thr 0.08
  EXPECT_THAT(message(p), HasSubstr("r_gate_m = 0.05"));
  p.r_gate_m = -1.0;
  EXPECT_THAT(message(p), HasSubstr("r_gate_m"));
  p.r_gate_m = std::numeric_limits<double>::infinity();
  EXPECT_THAT(message(p), HasSubstr("r_gate_m"));
  p.r_gate_m = 0.08;  // equal to r_thr: valid
  EXPECT_EQ(message(p), "no throw");
  p = {};
  p.mode = static_cast<RqMode>(2);
  EXPECT_THAT(message(p), HasSubstr("mode"));
  p = {};
  p.encoding = static_cast<MeasurementEncoding>(9);
  EXPECT_THAT(message(p), HasSubstr("encoding"));
  p = {};
  p.l_n = 0;
  EXPECT_THROW(Quantizer{p}, std::invalid_argument);
}

}  // namespace
}  // namespace qlio::protocol
