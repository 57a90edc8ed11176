#pragma once
// Test payloads for the link tests: reproducible byte patterns and their concatenation.

#include <cstdint>
#include <initializer_list>
#include <random>
#include <vector>

#include "link/transport.hpp"

namespace qlio::link::test {

/// n pseudo-random bytes (zeros included), reproducible from seed.
inline Bytes pattern(std::size_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  Bytes out(n);
  for (auto& byte : out) byte = static_cast<uint8_t>(rng());
  return out;
}

/// n bytes without a zero: their UART frame has exactly sim_link::uart_frame_bytes(n) bytes
/// unless n % 254 is 251..253.
inline Bytes zero_free(std::size_t n) {
  Bytes out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<uint8_t>(i % 255 + 1);
  return out;
}

/// The parts one after the other.
inline Bytes concat(std::initializer_list<Bytes> parts) {
  Bytes out;
  for (const Bytes& part : parts) out.insert(out.end(), part.begin(), part.end());
  return out;
}

}  // namespace qlio::link::test
