#include "daemons/run_end.hpp"

#include <random>

#include "protocol/codec.hpp"

namespace qlio::daemons {

std::vector<uint8_t> encode_end(uint16_t seq, const protocol::End& end) {
  return protocol::encode(protocol::make_message(end, seq, 0), {});
}

std::optional<protocol::End> decode_end(std::span<const uint8_t> bytes) {
  const std::optional<protocol::Header> header = protocol::decode_header(bytes);
  if (!header || header->type != protocol::MessageType::kEnd) return std::nullopt;
  const protocol::DecodeResult decoded = protocol::decode(bytes, {});
  if (!decoded.message) return std::nullopt;
  return std::get<protocol::End>(decoded.message->body);
}

uint32_t random_session() {
  std::random_device device;
  uint32_t session = 0;
  while (session == 0) session = device();
  return session;
}

}  // namespace qlio::daemons
