#include "daemons/run_end.hpp"

#include "protocol/codec.hpp"

namespace qlio::daemons {

std::vector<uint8_t> encode_end(uint16_t seq, const protocol::End& end) {
  return protocol::encode(protocol::make_message(end, seq, 0), {});
}

std::optional<EndMessage> decode_end(std::span<const uint8_t> bytes) {
  const std::optional<protocol::Header> header = protocol::decode_header(bytes);
  if (!header || header->type != protocol::MessageType::kEnd) return std::nullopt;
  const protocol::DecodeResult decoded = protocol::decode(bytes, {});
  if (!decoded.message) return std::nullopt;
  return EndMessage{header->seq, std::get<protocol::End>(decoded.message->body)};
}

}  // namespace qlio::daemons
