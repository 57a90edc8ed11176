// The libFuzzer property (fuzz/decode_fuzz_body.hpp) on a deterministic, seeded set of mutated
// valid messages, so that it runs under any compiler: no crash (ASan/UBSan in the sanitizer
// build), every failure carries an error, every success re-encodes consistently.

#include <gtest/gtest.h>

#include <random>

#include "fuzz/decode_fuzz_body.hpp"

namespace qlio::protocol {
namespace {

TEST(DecodeFuzzRegression, SeedsSatisfyThePropertyAndDecode) {
  const auto seeds = fuzz::seed_messages();
  ASSERT_EQ(seeds.size(), 16u);
  for (const auto& seed : seeds) {
    std::size_t decoded = 0;
    EXPECT_EQ(fuzz::check_input_all(seed, &decoded), "");
    EXPECT_GE(decoded, 1u);  // every seed is valid under at least one params
  }
}

TEST(DecodeFuzzRegression, MutatedMessagesNeverBreakTheProperty) {
  const auto seeds = fuzz::seed_messages();
  std::mt19937 rng(99);
  auto below = [&](std::size_t n) {
    return std::uniform_int_distribution<std::size_t>(0, n - 1)(rng);
  };
  std::size_t inputs = 0;
  std::size_t decoded = 0;
  auto check = [&](const std::vector<uint8_t>& input) {
    ++inputs;
    const std::string failure = fuzz::check_input_all(input, &decoded);
    ASSERT_EQ(failure, "") << "input " << inputs << " of " << input.size() << " bytes";
  };
  for (const auto& seed : seeds) {
    for (std::size_t n = 0; n <= seed.size(); ++n) {  // every truncation
      check(std::vector<uint8_t>(seed.begin(), seed.begin() + static_cast<std::ptrdiff_t>(n)));
    }
    for (std::size_t bit = 0; bit < 8 * seed.size(); ++bit) {  // every single bit flip
      std::vector<uint8_t> m = seed;
      m[bit / 8] = static_cast<uint8_t>(m[bit / 8] ^ (0x80u >> (bit % 8)));
      check(m);
    }
  }
  while (inputs < 20000) {
    const auto& seed = seeds[below(seeds.size())];
    std::vector<uint8_t> m = seed;
    switch (below(4)) {
      case 0:  // a few random byte overwrites
        for (std::size_t k = 0, n = 1 + below(4); k < n; ++k) {
          m[below(m.size())] = static_cast<uint8_t>(rng());
        }
        break;
      case 1:  // random bytes inserted or appended
        for (std::size_t k = 0, n = 1 + below(8); k < n; ++k) {
          m.insert(m.begin() + static_cast<std::ptrdiff_t>(below(m.size() + 1)),
                   static_cast<uint8_t>(rng()));
        }
        break;
      case 2:  // a valid header followed by random bytes
        m.resize(8 + below(64));
        for (std::size_t k = 8; k < m.size(); ++k) m[k] = static_cast<uint8_t>(rng());
        break;
      default:  // bit flips and a truncation
        for (std::size_t k = 0, n = 1 + below(3); k < n; ++k) {
          m[below(m.size())] ^= static_cast<uint8_t>(1u << below(8));
        }
        m.resize(below(m.size()) + 1);
        break;
    }
    check(m);
    if (HasFatalFailure()) return;
  }
  EXPECT_GE(inputs, 20000u);
  EXPECT_GT(decoded, 1000u);  // mutations that stay valid re-encode identically, and are many
}

}  // namespace
}  // namespace qlio::protocol
