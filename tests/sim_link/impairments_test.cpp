#include "sim_link/impairments.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace qlio::sim_link {
namespace {

using ::testing::HasSubstr;

struct Moments {
  double mean = 0, variance = 0, median = 0;
};

Moments delay_moments(const ImpairmentConfig& config, int n) {
  Impairments impairments(config);
  std::vector<double> x(static_cast<size_t>(n));
  for (auto& v : x) v = impairments.sample_delay_s();
  Moments m;
  for (double v : x) m.mean += v / n;
  for (double v : x) m.variance += (v - m.mean) * (v - m.mean) / (n - 1);
  std::nth_element(x.begin(), x.begin() + n / 2, x.end());
  m.median = x[static_cast<size_t>(n / 2)];
  return m;
}

TEST(ImpairmentSpec, ParsesEveryKeyWithUnits) {
  const ImpairmentConfig c = parse_impairment_spec(
      "delay=2ms,jitter=500us:normal,loss=ge:0.01:0.3:0.001:0.8,ber=1e-4,seed=7");
  EXPECT_DOUBLE_EQ(c.delay.delay_s, 2e-3);
  EXPECT_DOUBLE_EQ(c.delay.jitter_s, 5e-4);
  EXPECT_EQ(c.delay.distribution, JitterDistribution::kNormal);
  EXPECT_EQ(c.loss.model, LossModel::kGilbertElliott);
  EXPECT_DOUBLE_EQ(c.loss.p, 0.01);
  EXPECT_DOUBLE_EQ(c.loss.r, 0.3);
  EXPECT_DOUBLE_EQ(c.loss.loss_good, 0.001);
  EXPECT_DOUBLE_EQ(c.loss.loss_bad, 0.8);
  EXPECT_DOUBLE_EQ(c.bit_error_rate, 1e-4);
  EXPECT_EQ(c.seed, 7u);
  const ImpairmentConfig b = parse_impairment_spec("loss=0.05,jitter=1s");
  EXPECT_EQ(b.loss.model, LossModel::kBernoulli);
  EXPECT_DOUBLE_EQ(b.loss.p, 0.05);
  EXPECT_EQ(b.delay.distribution, JitterDistribution::kUniform);
  EXPECT_FALSE(Impairments(parse_impairment_spec("none")).active());
  EXPECT_FALSE(Impairments(parse_impairment_spec("")).active());
  // to_string gives a spec that parses back to the same impairments.
  const ImpairmentConfig again = parse_impairment_spec(to_string(c));
  EXPECT_DOUBLE_EQ(again.delay.jitter_s, c.delay.jitter_s);
  EXPECT_EQ(again.loss.model, c.loss.model);
  EXPECT_DOUBLE_EQ(again.loss.loss_bad, c.loss.loss_bad);
  EXPECT_DOUBLE_EQ(again.bit_error_rate, c.bit_error_rate);
  EXPECT_EQ(again.seed, c.seed);
}

TEST(ImpairmentSpec, BadPartsAreNamed) {
  auto error_of = [](const char* spec) {
    try {
      parse_impairment_spec(spec);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_THAT(error_of("delay=2"), HasSubstr("'delay=2': a time needs a unit"));
  EXPECT_THAT(error_of("delay=-1ms"), HasSubstr("non-negative"));
  EXPECT_THAT(error_of("loss=1.5"), HasSubstr("'loss=1.5': expected a probability"));
  EXPECT_THAT(error_of("loss=ge:0.1"), HasSubstr("loss=ge:P:R"));
  EXPECT_THAT(error_of("loss=ge:0:0"), HasSubstr("cannot both be 0"));
  EXPECT_THAT(error_of("jitter=1ms:cauchy"), HasSubstr("uniform, normal or pareto"));
  EXPECT_THAT(error_of("ber=x"), HasSubstr("'ber=x'"));
  EXPECT_THAT(error_of("rate=1M"), HasSubstr("unknown key"));
  EXPECT_THAT(error_of("ber=0.1,ber=0.2"), HasSubstr("given twice"));
  EXPECT_THAT(error_of("seed=1.5"), HasSubstr("integer"));
}

// Analytic moments of each jitter distribution (delay large enough that clamping at 0 never hits).
TEST(Impairments, UniformJitterHasTheUniformMoments) {
  const Moments m = delay_moments(parse_impairment_spec("delay=10ms,jitter=2ms:uniform"), 200000);
  EXPECT_NEAR(m.mean, 10e-3, 2e-5);
  EXPECT_NEAR(m.variance, 2e-3 * 2e-3 / 3.0, 0.01 * 2e-3 * 2e-3 / 3.0);  // (2j)^2 / 12
}

TEST(Impairments, NormalJitterHasTheNormalMoments) {
  const Moments m = delay_moments(parse_impairment_spec("delay=10ms,jitter=1ms:normal"), 200000);
  EXPECT_NEAR(m.mean, 10e-3, 1e-5);
  EXPECT_NEAR(std::sqrt(m.variance), 1e-3, 1e-5);
}

TEST(Impairments, ParetoJitterHasTheParetoMeanAndMedian) {
  // X ~ Pareto(3, 1): E[X] = 3/2, median 2^(1/3); delay + j (X - 1).
  const Moments m = delay_moments(parse_impairment_spec("delay=1ms,jitter=2ms:pareto"), 400000);
  EXPECT_NEAR(m.mean, 1e-3 + 2e-3 * 0.5, 2e-5);
  EXPECT_NEAR(m.median, 1e-3 + 2e-3 * (std::cbrt(2.0) - 1.0), 1e-5);
}

TEST(Impairments, DelaysNeverGoNegative) {
  Impairments impairments(parse_impairment_spec("delay=0.1ms,jitter=1ms:normal"));
  for (int i = 0; i < 10000; ++i) ASSERT_GE(impairments.sample_delay_s(), 0.0);
}

double loss_rate(Impairments& impairments, int n, double* mean_burst = nullptr) {
  int lost = 0, bursts = 0;
  bool previous = false;
  for (int i = 0; i < n; ++i) {
    const bool loss = impairments.sample_loss();
    lost += loss;
    if (loss && !previous) ++bursts;
    previous = loss;
  }
  if (mean_burst) *mean_burst = static_cast<double>(lost) / bursts;
  return static_cast<double>(lost) / n;
}

TEST(Impairments, BernoulliLossRate) {
  Impairments impairments(parse_impairment_spec("loss=0.02,seed=3"));
  const int n = 200000;
  const double sigma = std::sqrt(0.02 * 0.98 / n);
  EXPECT_NEAR(loss_rate(impairments, n), 0.02, 4 * sigma);
}

TEST(Impairments, GilbertElliottStationaryRateAndBurstLength) {
  // Simple Gilbert model (loss only in the bad state): stationary rate p / (p + r), mean burst of
  // consecutive losses 1 / r.
  const ImpairmentConfig config = parse_impairment_spec("loss=ge:0.01:0.25");
  EXPECT_DOUBLE_EQ(expected_loss_rate(config.loss), 0.01 / 0.26);
  Impairments impairments(config);
  double burst = 0;
  EXPECT_NEAR(loss_rate(impairments, 1000000, &burst), 0.01 / 0.26, 0.002);
  EXPECT_NEAR(burst, 1.0 / 0.25, 0.15);
  // With losses in both states.
  const ImpairmentConfig both = parse_impairment_spec("loss=ge:0.05:0.2:0.01:0.5,seed=9");
  Impairments mixed(both);
  EXPECT_NEAR(loss_rate(mixed, 1000000), (0.2 * 0.01 + 0.05 * 0.5) / 0.25, 0.002);
}

TEST(Impairments, BitErrorsFlipBitsAtTheRate) {
  EXPECT_DOUBLE_EQ(frame_error_probability(1e-4, 0), 0.0);
  EXPECT_NEAR(frame_error_probability(1e-4, 1), 1e-4, 1e-16);
  EXPECT_NEAR(frame_error_probability(1e-4, 1000), 1.0 - std::pow(1.0 - 1e-4, 1000), 1e-12);

  Impairments impairments(parse_impairment_spec("ber=1e-3,seed=5"));
  std::size_t flipped = 0, frames_hit = 0;
  const int frames = 20000;
  const std::size_t bytes = 125;  // 1000 bits
  for (int i = 0; i < frames; ++i) {
    std::vector<uint8_t> clean(bytes, 0x5A), frame = clean;
    const std::size_t n = impairments.corrupt(frame);
    std::size_t differing = 0;
    for (std::size_t b = 0; b < bytes; ++b) {
      differing += static_cast<std::size_t>(__builtin_popcount(frame[b] ^ clean[b]));
    }
    ASSERT_EQ(differing, n) << "reported flips are the bits that changed";
    flipped += n;
    frames_hit += n > 0;
  }
  const double expected_bits = 1e-3 * 1000 * frames;
  EXPECT_NEAR(static_cast<double>(flipped), expected_bits, 4 * std::sqrt(expected_bits));
  const double p_frame = frame_error_probability(1e-3, 1000);  // 0.632
  EXPECT_NEAR(static_cast<double>(frames_hit) / frames, p_frame,
              4 * std::sqrt(p_frame * (1 - p_frame) / frames));

  int errors = 0;
  for (int i = 0; i < frames; ++i) errors += impairments.sample_frame_error(1000);
  EXPECT_NEAR(static_cast<double>(errors) / frames, p_frame,
              4 * std::sqrt(p_frame * (1 - p_frame) / frames));
}

TEST(Impairments, SameSeedSameDraws) {
  const ImpairmentConfig config = parse_impairment_spec("jitter=1ms:pareto,loss=0.3,ber=0.01");
  Impairments a(config), b(config);
  ImpairmentConfig other = config;
  other.seed = 2;
  Impairments c(other);
  int same_as_other = 0;
  for (int i = 0; i < 100; ++i) {
    const double da = a.sample_delay_s();
    ASSERT_EQ(da, b.sample_delay_s());
    same_as_other += da == c.sample_delay_s();
    ASSERT_EQ(a.sample_loss(), b.sample_loss());
    c.sample_loss();
  }
  EXPECT_LT(same_as_other, 5);
}

TEST(Impairments, AFrameOfBytesAndAFrameOfALengthMeetTheSameFate) {
  // The bridges pass real bytes (link::UartBridge, link::SpiBridge), VirtualLink only lengths:
  // with one seed and one sequence of frame lengths the fates are the same, frame by frame, and
  // the bits flipped in the bytes are the count the length overload draws.
  const ImpairmentConfig config =
      parse_impairment_spec("loss=ge:0.05:0.5:0.01:0.8,ber=2e-4,delay=1ms,jitter=300us:normal");
  Impairments bridge(config), virtual_time(config);
  std::size_t lost = 0, hit = 0;
  for (int i = 0; i < 3000; ++i) {
    const std::size_t n = 1 + static_cast<std::size_t>(i * 37 % 1500);
    const bool with_delay = i % 3 != 0;
    std::vector<uint8_t> clean(n, 0xA5), frame = clean;
    const FrameFate a = bridge.pass_frame(frame, with_delay);
    const FrameFate b = virtual_time.pass_frame(n, with_delay);
    ASSERT_EQ(a.lost, b.lost) << i;
    ASSERT_EQ(a.bits_flipped, b.bits_flipped) << i;
    ASSERT_EQ(a.delay_s, b.delay_s) << i;
    std::size_t differing = 0;
    for (std::size_t k = 0; k < n; ++k) {
      differing += static_cast<std::size_t>(__builtin_popcount(frame[k] ^ clean[k]));
    }
    ASSERT_EQ(differing, a.bits_flipped) << i;
    if (a.lost || !with_delay) {
      EXPECT_EQ(a.delay_s, 0.0) << i;
    }
    if (a.lost) {
      EXPECT_EQ(a.bits_flipped, 0u) << i;
    }
    lost += a.lost;
    hit += a.bits_flipped > 0;
  }
  EXPECT_GT(lost, 100u);  // both draws were exercised
  EXPECT_GT(hit, 500u);
}

}  // namespace
}  // namespace qlio::sim_link
