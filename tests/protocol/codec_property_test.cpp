// Property tests: random quantizer params and random group sets round-trip exactly, and the
// encoded size equals an independently derived bit count.

#include <gtest/gtest.h>

#include <random>
#include <set>

#include "protocol/codec.hpp"

namespace qlio::protocol {
namespace {

/// floor(log2 n) by repeated halving (independent of the codec's std::bit_width).
std::size_t floor_log2(std::size_t n) {
  std::size_t k = 0;
  while (n > 1) {
    n /= 2;
    ++k;
  }
  return k;
}

/// Header (8) + t_k (8) + group count (2) + the stream rounded up to whole bytes, where each group
/// costs 3 l_n key bits + an Elias-gamma count of 2 floor(log2 n) + 1 bits + n (l_z + 3 l_p).
std::size_t expected_bytes(const Measurements& m, const QuantizerParams& p) {
  std::size_t bits = 0;
  for (const MeasurementGroup& g : m.groups) {
    const std::size_t n = g.members.size();
    bits += 3 * static_cast<std::size_t>(p.l_n) + 2 * floor_log2(n) + 1 +
            n * static_cast<std::size_t>(p.l_z + 3 * p.l_p);
  }
  return 18 + (bits + 7) / 8;
}

TEST(CodecProperty, RandomGroupsRoundTripWithTheExactSize) {
  std::mt19937 rng(20240611);
  auto uniform = [&](int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); };
  std::size_t total_members = 0;
  for (int trial = 0; trial < 400; ++trial) {
    QuantizerParams p;
    p.l_p = uniform(1, 16);
    p.l_n = uniform(1, 8);
    p.l_z = uniform(1, 8);
    p.r_max_m = std::uniform_real_distribution<double>(1.0, 500.0)(rng);
    p.r_thr_m = std::uniform_real_distribution<double>(0.01, 0.5)(rng);
    p.mode = uniform(0, 1) == 0 ? RqMode::kNormal : RqMode::kResidualVector;
    const uint32_t key_count = 1u << (3 * p.l_n);
    const int max_groups = static_cast<int>(std::min<uint32_t>(key_count, 60));
    const int group_count = uniform(0, max_groups);
    std::set<uint32_t> used;
    Measurements m;
    m.t_k = common::Stamp{static_cast<int64_t>(rng()) << 20};
    while (static_cast<int>(m.groups.size()) < group_count) {
      const uint32_t key = std::uniform_int_distribution<uint32_t>(0, key_count - 1)(rng);
      if (!used.insert(key).second) continue;
      MeasurementGroup g;
      g.key = key;
      // sizes around the gamma code's length steps, and some larger ones
      const int kind = uniform(0, 3);
      const int n = kind == 0   ? 1
                    : kind == 1 ? (1 << uniform(1, 7)) - uniform(0, 1)
                                : uniform(1, 300);
      for (int i = 0; i < n; ++i) {
        QuantizedMember q;
        q.z_code = std::uniform_int_distribution<uint32_t>(0, (1u << p.l_z) - 1)(rng);
        for (uint32_t& c : q.p_code) {
          c = std::uniform_int_distribution<uint32_t>(0, (1u << p.l_p) - 1)(rng);
        }
        g.members.push_back(q);
      }
      m.groups.push_back(std::move(g));
    }
    total_members += measurement_count(m);
    Message msg;
    msg.header.type = MessageType::kMeasurements;
    msg.header.seq = static_cast<uint16_t>(trial);
    msg.header.scan_id = static_cast<uint32_t>(rng());
    msg.body = m;
    const std::vector<uint8_t> bytes = encode(msg, p);
    ASSERT_EQ(bytes.size(), expected_bytes(m, p)) << "trial " << trial;
    const DecodeResult r = decode(bytes, p);
    ASSERT_TRUE(r) << "trial " << trial << ": " << r.error;
    ASSERT_EQ(r.message->header, msg.header);
    ASSERT_EQ(std::get<Measurements>(r.message->body), m) << "trial " << trial;
    // one bit short of the stream (the last byte dropped) never decodes
    if (!m.groups.empty()) {
      const DecodeResult cut = decode(std::span(bytes).first(bytes.size() - 1), p);
      ASSERT_FALSE(cut) << "trial " << trial;
    }
  }
  EXPECT_GT(total_members, 10000u);  // the trials did exercise many members
}

}  // namespace
}  // namespace qlio::protocol
