#pragma once

#include <cstddef>
#include <cstdint>
#include <fstream>
#include <memory>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "link/can_frame.hpp"

/// Capture files of the links (format details: docs/captures.md): CAN frames as pcap
/// (LINKTYPE_CAN_SOCKETCAN) or candump -L logs, UART frames and SPI transfers as pcapng on the user
/// link types with the QLIO link pseudo-header. Times are the caller's (the emulator's on-wire
/// time), in integer nanoseconds or double seconds; they must be >= 0.
namespace qlio::link {

/// What the capture writers and readers throw: the path and the problem, e.g.
/// "capture.pcap: packet 3: CAN length 9 exceeds the 8 captured data bytes".
class CaptureError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

inline constexpr uint16_t kLinkTypeCanSocketcan = 227;
inline constexpr uint16_t kLinkTypeUser0 = 147;
inline constexpr uint16_t kLinkTypeUart = kLinkTypeUser0;     ///< UART frames (pseudo-header)
inline constexpr uint16_t kLinkTypeSpi = kLinkTypeUser0 + 1;  ///< SPI transfers (pseudo-header)
/// Bytes of the LINKTYPE_CAN_SOCKETCAN header before the data.
inline constexpr std::size_t kSocketcanHeaderBytes = 8;

/// Seconds to the nanoseconds the writers take (rounded to the nearest ns).
int64_t seconds_to_ns(double t_s);

struct CanPcapWriterConfig {
  /// The file's snapshot length: 8-byte header + 64 data bytes (Linux CANFD_MTU).
  uint32_t snaplen_bytes = 72;
};

/// Writes a pcap file of LINKTYPE_CAN_SOCKETCAN packets with nanosecond timestamps (magic
/// 0xa1b23c4d) through libpcap. Each packet is laid out as Linux captures it: 16 bytes for a
/// classic frame, 72 for an FD frame (data zero-padded), id and flags big-endian, FDF (and BRS)
/// set on FD frames. Throws CaptureError when the path cannot be opened, on an invalid frame or a
/// time outside [0, 2^32) s.
class CanPcapWriter {
 public:
  explicit CanPcapWriter(const std::string& path, CanPcapWriterConfig config = {});
  ~CanPcapWriter();
  CanPcapWriter(const CanPcapWriter&) = delete;
  CanPcapWriter& operator=(const CanPcapWriter&) = delete;

  void write_ns(int64_t t_ns, const CanFrame& frame);
  void write_sec(double t_s, const CanFrame& frame) { write_ns(seconds_to_ns(t_s), frame); }
  /// Flushes and closes the file (also done by the destructor). Idempotent.
  void close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct CandumpWriterConfig {
  std::string interface_name = "can0";
};

/// Writes candump -L log lines: `(1700000000.123456) can0 123#DEADBEEF`, extended ids as 8 hex
/// digits, FD frames as `123##<flags nibble><data>` (BRS = 1). Times are truncated to
/// microseconds (candump's resolution).
class CandumpWriter {
 public:
  explicit CandumpWriter(const std::string& path, CandumpWriterConfig config = {});

  void write_ns(int64_t t_ns, const CanFrame& frame);
  void write_sec(double t_s, const CanFrame& frame) { write_ns(seconds_to_ns(t_s), frame); }
  void close();

  /// One log line without the newline.
  static std::string format_line(int64_t t_ns, const CanFrame& frame,
                                 std::string_view interface_name);

 private:
  std::string path_;
  CandumpWriterConfig config_;
  std::ofstream out_;
};

struct PcapngWriterConfig {
  std::string application = "qlio";  ///< shb_userappl
};

/// Writes a pcapng file by hand: one Section Header Block, one Interface Description Block per
/// interface (its own link type, if_name, if_tsresol = 9, i.e. nanoseconds) and Enhanced Packet
/// Blocks with an optional opt_comment. Little-endian. Interfaces may be added at any time; a
/// packet names the interface by the id add_interface returned.
class PcapngWriter {
 public:
  explicit PcapngWriter(const std::string& path, PcapngWriterConfig config = {});

  /// Writes an IDB; returns the interface id (0, 1, ...).
  uint32_t add_interface(uint16_t link_type, std::string_view name);
  void write_packet(uint32_t interface_id, int64_t t_ns, std::span<const uint8_t> bytes,
                    std::string_view comment = {});
  void close();

 private:
  void write_block(uint32_t type, const std::vector<uint8_t>& body);

  std::string path_;
  std::ofstream out_;
  uint32_t interfaces_ = 0;
};

// ---- The QLIO link pseudo-header (LINKTYPE_USER0 UART, LINKTYPE_USER1 SPI) ----

inline constexpr uint8_t kLinkPseudoHeaderVersion = 1;
inline constexpr std::size_t kLinkPseudoHeaderBytes = 8;

enum class CaptureLinkKind : uint8_t { kUart = 1, kSpi = 2 };

/// Which way the bytes (UART) or the message a transfer carries (SPI) travel.
enum class CaptureDirection : uint8_t { kCoprocessorToHost = 0, kHostToCoprocessor = 1 };

inline constexpr uint8_t kCaptureFlagCrcOk = 0x01;    ///< the frame's CRC-32C matched
inline constexpr uint8_t kCaptureFlagAltered = 0x02;  ///< the link emulator altered the bytes

/// One UART frame or SPI transfer with its pseudo-header fields. UART: `wire` is the frame as it
/// crossed (COBS bytes and the 0x00 delimiter), `miso` is empty. SPI: `wire` is MOSI, `miso` MISO,
/// of equal length.
struct LinkCapturePacket {
  CaptureLinkKind kind = CaptureLinkKind::kUart;
  CaptureDirection direction = CaptureDirection::kCoprocessorToHost;
  uint8_t flags = 0;
  std::vector<uint8_t> wire;
  std::vector<uint8_t> miso;

  bool operator==(const LinkCapturePacket&) const = default;
};

/// Pseudo-header + data: version, kind, direction, flags, u32 big-endian length, then the bytes.
/// Throws CaptureError for an SPI packet whose MOSI and MISO lengths differ.
std::vector<uint8_t> encode_link_packet(const LinkCapturePacket& packet);
/// The inverse; throws CaptureError naming the problem (unknown version or kind, a length that
/// does not match the bytes present).
LinkCapturePacket decode_link_packet(std::span<const uint8_t> bytes);

// ---- Readers ----

struct CanCaptureRecord {
  int64_t t_ns = 0;
  CanFrame frame;
};

/// Reads a LINKTYPE_CAN_SOCKETCAN pcap (us or ns) through libpcap. Throws CaptureError on another
/// link type, a truncated file, or a packet whose lengths or flags are inconsistent (RTR and
/// error frames included: CanFrame carries data frames only).
std::vector<CanCaptureRecord> read_can_pcap(const std::string& path);
/// The same, tolerant of bad packets (for analysis): a packet that breaks the format is skipped and
/// described in `problems` ("packet 3: RTR frame (not a data frame)"), and a file cut inside a
/// packet ends the records there, the truncation described. Still throws CaptureError when the file
/// cannot be opened or is not LINKTYPE_CAN_SOCKETCAN.
std::vector<CanCaptureRecord> read_can_pcap(const std::string& path,
                                            std::vector<std::string>& problems);

struct PcapngRecord {
  uint32_t interface_id = 0;
  uint16_t link_type = 0;
  int64_t t_ns = 0;
  std::vector<uint8_t> bytes;
  std::string comment;  ///< the first opt_comment, if any
};

/// Parses a pcapng image (either byte order, several sections, if_tsresol powers of 10 or 2).
/// Enhanced Packet Blocks become records; other blocks are skipped. Every length is checked
/// against the bytes present; throws CaptureError naming the block offset and the problem.
std::vector<PcapngRecord> parse_pcapng(std::span<const uint8_t> image);
std::vector<PcapngRecord> read_pcapng(const std::string& path);

}  // namespace qlio::link
