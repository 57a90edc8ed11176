#pragma once
// The end of a daemon run (docs/daemons.md, "The end of a run"): the co-processor sends END once
// its run ended normally and the host echoes it. Neither a serial line nor a CAN bus tells a
// peer that the other end went away, so the END is what lets the host tell a co-processor that
// finished from one that died.

#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "protocol/messages.hpp"

namespace qlio::daemons {

/// An END with its sender's sequence number (the echo carries the END's, as a pong its ping's).
struct EndMessage {
  uint16_t seq = 0;
  protocol::End end;
};

std::vector<uint8_t> encode_end(uint16_t seq, const protocol::End& end);
/// The END these bytes carry; nullopt for any other message (or a malformed END).
std::optional<EndMessage> decode_end(std::span<const uint8_t> bytes);

}  // namespace qlio::daemons
