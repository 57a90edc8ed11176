#pragma once
// The socket messages of the SPI emulation (sans-IO; docs/links.md, "SPI emulation"): type (u8),
// length (u32 little-endian), body. Shared by SpiMasterTransport / SpiSlaveTransport
// (link/spi_transport.hpp) and the link emulator's SpiBridge (link/spi_bridge.hpp).
//   0x01 SELECT    master -> slave, empty: chip select asserted, the transfer starts
//   0x02 DESELECT  master -> slave, transfer_bytes MOSI bytes: the transfer ended
//   0x03 MISO      slave -> master, transfer_bytes: the armed reply, sent when SELECT arrives
//   0x04 READY     slave -> master, 1 byte: the data-ready level (the slave sends 1 when it rose)

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace qlio::link {

inline constexpr uint8_t kSpiSocketSelect = 0x01;
inline constexpr uint8_t kSpiSocketDeselect = 0x02;
inline constexpr uint8_t kSpiSocketMiso = 0x03;
inline constexpr uint8_t kSpiSocketReady = 0x04;
inline constexpr std::size_t kSpiSocketHeaderBytes = 5;  ///< type, u32 little-endian length

/// "SELECT", "DESELECT", "MISO", "READY", or "type 0x07".
std::string spi_socket_type_name(uint8_t type);

/// Header and body of one socket message.
std::vector<uint8_t> encode_spi_socket_message(uint8_t type, std::span<const uint8_t> body);

struct SpiSocketMessage {
  uint8_t type = 0;
  std::vector<uint8_t> body;
};

/// Splits a socket byte stream into messages. The length field is checked against the type (and
/// transfer_bytes) before any body byte is waited for; a message breaking the format stops the
/// decoder for good, error() naming the problem.
class SpiSocketDecoder {
 public:
  explicit SpiSocketDecoder(std::size_t transfer_bytes) : transfer_bytes_(transfer_bytes) {}

  void append(std::span<const uint8_t> bytes);
  /// The next complete message; nothing when more bytes are needed or the stream is malformed.
  std::optional<SpiSocketMessage> next();

  bool failed() const { return !error_.empty(); }
  /// e.g. "unknown message type 0x07", "MISO of 12 bytes, expected 256 (transfer_bytes differ?)"
  const std::string& error() const { return error_; }
  /// Bytes received but not yet part of a complete message.
  std::size_t buffered_bytes() const { return rx_.size() - pos_; }

 private:
  std::size_t transfer_bytes_;
  std::vector<uint8_t> rx_;
  std::size_t pos_ = 0;
  std::string error_;
};

}  // namespace qlio::link
