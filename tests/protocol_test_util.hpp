#pragma once
// Wire helpers shared by the node tests: encode what the other end would send, decode what a
// node sent.

#include <stdexcept>
#include <vector>

#include "protocol/codec.hpp"
#include "protocol/messages.hpp"

namespace qlio::test {

inline std::vector<uint8_t> encode_message(protocol::Body body, uint32_t scan_id,
                                           const protocol::QuantizerParams& params,
                                           uint16_t seq = 0) {
  return protocol::encode(protocol::make_message(std::move(body), seq, scan_id), params);
}

/// Decodes one message or throws (a test failure with the decoder's error).
inline protocol::Message decode_message(const std::vector<uint8_t>& bytes,
                                        const protocol::QuantizerParams& params) {
  protocol::DecodeResult result = protocol::decode(bytes, params);
  if (!result) throw std::runtime_error("decode failed: " + result.error);
  return *result.message;
}

}  // namespace qlio::test
