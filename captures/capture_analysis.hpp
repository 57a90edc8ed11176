#pragma once
// Packet-capture analysis (docs/captures.md, "qlio capture analyze / compare"): what crossed the
// link, message by message and scan by scan. Sans-IO: analyze() takes capture records already
// parsed (link/capture.hpp's readers, parse_candump) and a config, and returns plain data; file
// reading and format detection are at the edge (read_capture). Every figure is counted from the
// frames in the capture: payload bits are QLIO message bytes x 8, on-wire bits come from the link
// timing models (sim_link/frame_timing.hpp) applied to each captured frame.

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "link/capture.hpp"
#include "protocol/messages.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::captures {

// ---- Input ------------------------------------------------------------------------------------

enum class CaptureFormat {
  kPcap,     ///< libpcap file (us or ns magic, either byte order); CAN frames
  kPcapng,   ///< pcapng; CAN frames (LINKTYPE_CAN_SOCKETCAN) or UART/SPI (pseudo-header)
  kCandump,  ///< candump -L text log; CAN frames
};

std::string_view to_string(CaptureFormat format);

/// The format from the file's first bytes (at least 4 for the binary formats): the pcap magics
/// a1b2c3d4 / a1b23c4d (and their byte swaps), the pcapng Section Header Block type 0a0d0d0a, a
/// candump line starting with "(". Throws link::CaptureError naming what was found otherwise.
CaptureFormat detect_capture_format(std::span<const uint8_t> head);

/// Parses candump -L log text (the format CandumpWriter writes and candump -L prints):
/// `(SECONDS.FRACTION) IFACE ID#DATA`, `ID##F DATA` for FD, 3 or 8 hex id digits. Blank lines
/// are skipped. Throws link::CaptureError naming the line number and the problem (no timestamp,
/// odd hex digits, a length invalid for the frame kind, RTR `R` frames, ...).
std::vector<link::CanCaptureRecord> parse_candump(std::string_view text);
/// The same, tolerant: a bad line is skipped and described in `problems` ("candump line 7: ...").
std::vector<link::CanCaptureRecord> parse_candump(std::string_view text,
                                                  std::vector<std::string>& problems);

/// The parsed records of one capture file. CAN captures fill `can`; UART/SPI pcapng fill
/// `packets` (each record's bytes are the QLIO link pseudo-header + data).
struct CaptureInput {
  CaptureFormat format = CaptureFormat::kPcap;
  std::vector<link::CanCaptureRecord> can;
  std::vector<link::PcapngRecord> packets;
  /// Records the reader could not parse and skipped, or where it stopped (a truncated pcap), in
  /// words; analyze() counts them as problems.packets_malformed.
  std::vector<std::string> read_problems;
};

/// Reads and parses a capture file (format by detect_capture_format). Bad CAN packets and candump
/// lines are skipped and a pcap cut inside a packet is read up to the cut (read_problems says
/// what); throws link::CaptureError (path and problem) for unreadable files, unknown formats and
/// a malformed pcapng.
CaptureInput read_capture(const std::string& path);

// ---- Configuration ----------------------------------------------------------------------------

/// What a capture record's timestamp marks on the wire.
enum class TimestampAt {
  kFrameEnd,    ///< the end of the frame (qlio-link's CAN and UART captures)
  kFrameStart,  ///< the start of the frame (the SPI master's transfer captures)
};

/// The timestamp convention of the project's own captures for a link kind: kFrameStart for SPI,
/// kFrameEnd otherwise.
TimestampAt default_timestamp_at(sim_link::LinkKind kind);

struct AnalysisConfig {
  /// The link's kind and rates (a capture does not carry them): parse_link_spec("can:1M"), ...
  /// CAN: bitrate_bps (FD: arbitration) and data_bitrate_bps; UART: the baud; SPI: f_sck.
  sim_link::LinkConfig link{};
  /// ISO-TP ids (normal addressing): the co-processor sends on 0x7E0, the host on 0x7E8.
  uint32_t coprocessor_can_id = 0x7E0;
  uint32_t host_can_id = 0x7E8;
  /// How the capture's timestamps are placed; unset: default_timestamp_at(link.kind).
  std::optional<TimestampAt> timestamp_at;
  /// Width of the utilization-over-time bins, seconds (> 0).
  double utilization_bin_s = 1.0;
  /// Quantizer parameters used to decode MEASUREMENTS until a HANDSHAKE is seen in the capture.
  protocol::QuantizerParams default_params{};
  /// Reassembled messages above this are dropped and counted (never trust a length field).
  std::size_t max_message_bytes = std::size_t{1} << 20;
  /// Keep every message's record in CaptureAnalysis::messages (the per-message table).
  bool keep_messages = true;
};

// ---- Results ----------------------------------------------------------------------------------

enum class Direction { kCoprocessorToHost, kHostToCoprocessor };
std::string_view to_string(Direction direction);

/// Measurements carried under one rQ bucket key (the group key of quantized MEASUREMENTS).
struct BucketCount {
  uint32_t key = 0;
  uint64_t measurements = 0;  ///< members of the groups with this key
  uint64_t groups = 0;        ///< groups with this key (one per message at most)
};

/// One reassembled QLIO message.
struct MessageRecord {
  Direction direction = Direction::kCoprocessorToHost;
  bool decoded = false;     ///< the whole message decoded (protocol::decode)
  bool has_header = false;  ///< at least the 8-byte header is valid (type, seq, scan id below)
  std::string error;        ///< why it did not decode (empty when decoded)
  protocol::MessageType type = protocol::MessageType::kHeartbeat;
  uint16_t seq = 0;
  uint32_t scan_id = 0;
  std::size_t bytes = 0;       ///< QLIO message bytes
  std::size_t frames = 0;      ///< the sender's link frames (CAN frames, UART frames, SPI segments)
  std::size_t fc_frames = 0;   ///< ISO-TP flow-control frames the receiver sent for it
  uint64_t link_bytes = 0;     ///< link-level bytes of those frames (CAN data bytes incl. PCI
                               ///< and padding, UART wire bytes, SPI transfer bytes)
  uint64_t payload_bits = 0;   ///< 8 x bytes
  uint64_t wire_bits = 0;      ///< on-wire bits of its frames (FC frames included)
  uint64_t overhead_bits = 0;  ///< wire_bits - payload_bits
  double busy_s = 0.0;         ///< medium time of its frames
  double t_start_s = 0.0;      ///< start of its first frame on the wire
  double t_end_s = 0.0;        ///< end of its last frame
  std::size_t measurements = 0;      ///< MEASUREMENTS: members + floats
  std::size_t groups = 0;            ///< MEASUREMENTS: quantized groups
  std::vector<BucketCount> buckets;  ///< MEASUREMENTS: key and member count of each group
};

/// Figures summed over a set of messages (one type, one scan, the whole capture).
struct TrafficStats {
  uint64_t messages = 0;
  uint64_t message_bytes = 0;  ///< QLIO bytes
  uint64_t frames = 0;         ///< data frames / segments carrying them
  uint64_t fc_frames = 0;
  uint64_t link_bytes = 0;
  uint64_t payload_bits = 0;
  uint64_t overhead_bits = 0;
  uint64_t wire_bits = 0;
  double busy_s = 0.0;
  uint64_t measurements = 0;
};

struct TypeStats {
  protocol::MessageType type = protocol::MessageType::kHeartbeat;
  TrafficStats traffic;
};

/// One scan: the messages whose header carries its scan id (scan id 0, "no scan", excluded).
struct ScanStats {
  uint32_t scan_id = 0;
  TrafficStats traffic;
  uint64_t groups = 0;
  double t_first_s = 0.0;  ///< start of the scan's first frame
  double t_last_s = 0.0;   ///< end of its last frame
  /// Start of the first POSE_REQUEST frame to the end of the last STATE_UPDATE frame (unset when
  /// either is missing from the capture).
  std::optional<double> latency_s;
  double bits_per_measurement = 0.0;  ///< wire_bits / measurements (0 without measurements)
  double payload_bits_per_measurement = 0.0;
  double overhead_share = 0.0;      ///< overhead_bits / wire_bits
  std::vector<TypeStats> per_type;  ///< types present, in MessageType order
};

/// Medium busy time in one bin of the capture's time line.
struct UtilizationBin {
  double t_start_s = 0.0;  ///< relative to CaptureAnalysis::t0_s
  double busy_s = 0.0;
  uint64_t wire_bits = 0;    ///< bits of the frames that end in this bin
  double utilization = 0.0;  ///< busy_s / (bin width x channels)
};

/// What could not be attributed or decoded: counted, never fatal.
struct CaptureProblems {
  uint64_t frames_other_id = 0;       ///< CAN frames on ids other than the two ISO-TP ids
  uint64_t frames_fd_on_classic = 0;  ///< CAN FD frames in a capture analysed as classic CAN
  uint64_t frames_malformed = 0;      ///< bad PCI, impossible lengths, bad SPI segments
  uint64_t frames_unexpected = 0;     ///< CF without FF, wrong sequence number, stray FC
  uint64_t frames_crc_mismatch = 0;   ///< UART frames / SPI segments whose CRC-32C failed
  uint64_t frames_lost = 0;           ///< UART frames the emulator marked lost (comment "lost")
  uint64_t packets_malformed = 0;     ///< pcapng packets whose pseudo-header did not decode
  uint64_t packets_other_link = 0;    ///< pcapng packets on other link types
  uint64_t messages_incomplete = 0;   ///< receptions abandoned (interrupted, truncated capture)
  uint64_t messages_oversize = 0;     ///< announced above max_message_bytes
  uint64_t messages_undecodable = 0;  ///< reassembled but protocol::decode failed
  uint64_t spi_idle_lines = 0;        ///< SPI transfer sides that carried no segment
  /// The first few problems in words ("frame 12 (t 0.004 s): CF sequence 3, expected 2").
  std::vector<std::string> notes;
  uint64_t total() const;
};

/// Capture-wide totals.
struct CaptureTotals {
  /// Link frames in the capture: CAN frames (FC included); UART frames; SPI transfers.
  uint64_t frames = 0;
  /// Their data bytes: CAN data bytes (PCI, padding); UART wire bytes (COBS, CRC, delimiter);
  /// SPI bytes clocked on MOSI plus MISO.
  uint64_t payload_bytes = 0;
  uint64_t fc_frames = 0;      ///< ISO-TP flow-control frames
  uint64_t messages = 0;       ///< reassembled QLIO messages
  uint64_t message_bytes = 0;  ///< their bytes
  uint64_t measurements = 0;
  uint64_t payload_bits = 0;   ///< 8 x message_bytes
  uint64_t wire_bits = 0;      ///< on-wire bits of every frame in the capture
  uint64_t overhead_bits = 0;  ///< wire_bits - payload_bits (unattributed frames included)
  double busy_s = 0.0;         ///< medium time of every frame (summed over channels)
  double span_s = 0.0;         ///< start of the first frame to the end of the last
  /// Medium channels: 1 on a CAN bus and SPI (one transfer clocks both lines), 2 on UART (full
  /// duplex: one wire per direction).
  int channels = 1;
  double utilization = 0.0;           ///< busy_s / (span_s x channels)
  double overhead_share = 0.0;        ///< overhead_bits / wire_bits
  double bits_per_measurement = 0.0;  ///< wire_bits / measurements
  /// Per direction, the sender's figures (what its TransportStats would count as sent).
  TrafficStats coprocessor_to_host, host_to_coprocessor;
  uint64_t frames_coprocessor_to_host = 0, frames_host_to_coprocessor = 0;  ///< all frames sent
  uint64_t payload_bytes_coprocessor_to_host = 0, payload_bytes_host_to_coprocessor = 0;
};

/// Times in the analysis (t_start_s, t_end_s, t_first_s, bins) are seconds after t0_s, the start
/// of the capture's first frame.
struct CaptureAnalysis {
  std::string link;  ///< sim_link::to_string(config.link)
  sim_link::LinkKind kind = sim_link::LinkKind::kCan;
  CaptureFormat format = CaptureFormat::kPcap;
  TimestampAt timestamp_at = TimestampAt::kFrameEnd;
  double t0_s = 0.0;  ///< start of the first frame (capture time, seconds)
  CaptureTotals totals;
  std::vector<ScanStats> scans;     ///< by scan id, ascending
  std::vector<TypeStats> per_type;  ///< types present, in MessageType order
  std::vector<UtilizationBin> utilization;
  double utilization_bin_s = 1.0;
  std::vector<BucketCount> buckets;     ///< measurements per rQ key over the capture, by key
  std::vector<MessageRecord> messages;  ///< in completion order (config.keep_messages)
  /// The quantizer parameters of the last HANDSHAKE seen (unset: config.default_params used).
  std::optional<protocol::QuantizerParams> handshake_params;
  CaptureProblems problems;
};

/// Analyses one capture. Never throws on the records' content: malformed frames, bad CRCs and
/// undecodable messages are counted in `problems`. Throws std::invalid_argument for an invalid
/// config (sim_link::validate, a non-positive bin width, equal CAN ids) or input that does not
/// fit the link kind (CAN records for a UART link, ...).
CaptureAnalysis analyze(const CaptureInput& input, const AnalysisConfig& config);

// ---- Comparison -------------------------------------------------------------------------------

/// One scan present in both captures.
struct ScanComparison {
  uint32_t scan_id = 0;
  ScanStats a, b;
  double wire_bits_diff = 0.0;           ///< b - a
  double overhead_share_diff = 0.0;      ///< b - a
  std::optional<double> latency_diff_s;  ///< b - a, when both have a latency
};

struct CaptureComparison {
  std::string link_a, link_b;
  std::vector<ScanComparison> scans;  ///< matched by scan id, ascending
  uint64_t scans_only_a = 0, scans_only_b = 0;
  CaptureTotals totals_a, totals_b;
  /// Means over the matched scans.
  double mean_wire_bits_a = 0.0, mean_wire_bits_b = 0.0;
  double mean_overhead_share_a = 0.0, mean_overhead_share_b = 0.0;
  std::optional<double> mean_latency_a_s, mean_latency_b_s;
};

CaptureComparison compare(const CaptureAnalysis& a, const CaptureAnalysis& b);

}  // namespace qlio::captures
