#include "link/capture.hpp"

#include <fmt/format.h>
#include <pcap/pcap.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <iterator>
#include <limits>
#include <optional>

#include "common/stamp.hpp"
#include "link/little_endian.hpp"

namespace qlio::link {
namespace {

using common::kNsPerSec;
/// pcap stores seconds as u32.
constexpr int64_t kMaxPcapTimeNs = (int64_t{1} << 32) * kNsPerSec - 1;

constexpr uint32_t kSocketcanExtendedFlag = 0x80000000;
constexpr uint32_t kSocketcanRtrFlag = 0x40000000;
constexpr uint32_t kSocketcanErrorFlag = 0x20000000;
constexpr uint8_t kSocketcanFdBrs = 0x01;
constexpr uint8_t kSocketcanFdFdf = 0x04;
constexpr std::size_t kCanMtuBytes = 16;    // Linux CAN_MTU
constexpr std::size_t kCanFdMtuBytes = 72;  // Linux CANFD_MTU
constexpr std::size_t kClassicDataBytes = 8;

constexpr uint32_t kBlockSectionHeader = 0x0A0D0D0A;
constexpr uint32_t kBlockInterfaceDescription = 0x00000001;
constexpr uint32_t kBlockEnhancedPacket = 0x00000006;
constexpr uint32_t kByteOrderMagic = 0x1A2B3C4D;
constexpr uint16_t kOptEndOfOpt = 0;
constexpr uint16_t kOptComment = 1;
constexpr uint16_t kOptShbUserAppl = 4;
constexpr uint16_t kOptIfName = 2;
constexpr uint16_t kOptIfTsresol = 9;
constexpr uint16_t kOptIfTsoffset = 14;
constexpr uint8_t kTsresolNanoseconds = 9;
constexpr uint8_t kTsresolDefault = 6;
constexpr std::size_t kBlockOverheadBytes = 12;  // type, length, trailing length
constexpr std::size_t kMaxPacketBytes = std::size_t{1} << 24;

std::string errno_text() { return std::strerror(errno); }

void check_time(int64_t t_ns, int64_t max_ns, std::string_view path) {
  if (t_ns < 0 || t_ns > max_ns) {
    throw CaptureError(fmt::format("{}: time {} ns outside [0, {}] ns", path, t_ns, max_ns));
  }
}

void check_frame(const CanFrame& frame, std::string_view path) {
  if (!is_valid(frame)) {
    throw CaptureError(fmt::format("{}: invalid CAN frame (id 0x{:X}, extended {}, fd {}, len {})",
                                   path, frame.id, frame.extended, frame.fd, frame.len));
  }
}

void put_u32_be(std::vector<uint8_t>& out, uint32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) out.push_back(static_cast<uint8_t>(v >> shift));
}

uint32_t get_u32_be(const uint8_t* p) {
  return (uint32_t{p[0]} << 24) | (uint32_t{p[1]} << 16) | (uint32_t{p[2]} << 8) | p[3];
}

void pad_to_4(std::vector<uint8_t>& out) {
  while (out.size() % 4 != 0) out.push_back(0);
}

void put_option(std::vector<uint8_t>& out, uint16_t code, std::span<const uint8_t> value) {
  append_le16(out, code);
  append_le16(out, static_cast<uint16_t>(value.size()));
  out.insert(out.end(), value.begin(), value.end());
  pad_to_4(out);
}

void put_string_option(std::vector<uint8_t>& out, uint16_t code, std::string_view text) {
  if (text.size() > std::numeric_limits<uint16_t>::max()) {
    throw CaptureError(
        fmt::format("pcapng option {} of {} bytes exceeds 65535", code, text.size()));
  }
  put_option(out, code, {reinterpret_cast<const uint8_t*>(text.data()), text.size()});
}

void put_end_of_options(std::vector<uint8_t>& out) {
  append_le16(out, kOptEndOfOpt);
  append_le16(out, 0);
}

std::vector<uint8_t> socketcan_packet(const CanFrame& frame) {
  std::vector<uint8_t> packet;
  packet.reserve(kCanFdMtuBytes);
  put_u32_be(packet, frame.id | (frame.extended ? kSocketcanExtendedFlag : 0));
  packet.push_back(frame.len);
  packet.push_back(frame.fd
                       ? static_cast<uint8_t>(kSocketcanFdFdf | (frame.brs ? kSocketcanFdBrs : 0))
                       : uint8_t{0});
  packet.push_back(0);  // reserved
  packet.push_back(0);  // len8_dlc: a classic DLC above 8 is not represented
  packet.insert(packet.end(), frame.data.begin(), frame.data.begin() + frame.len);
  packet.resize(frame.fd ? kCanFdMtuBytes : kCanMtuBytes, 0);
  return packet;
}

}  // namespace

int64_t seconds_to_ns(double t_s) {
  if (!std::isfinite(t_s) || std::abs(t_s) > 9.2e9) {
    throw CaptureError(fmt::format("time {} s is not representable in int64 nanoseconds", t_s));
  }
  return std::llround(t_s * 1e9);
}

// ---- CanPcapWriter ----

struct CanPcapWriter::Impl {
  std::string path;
  pcap_t* pcap = nullptr;
  pcap_dumper_t* dumper = nullptr;

  void close() {
    if (dumper != nullptr) {
      const bool flushed = pcap_dump_flush(dumper) == 0;
      pcap_dump_close(dumper);
      dumper = nullptr;
      if (!flushed) throw CaptureError(fmt::format("{}: write failed on close", path));
    }
    if (pcap != nullptr) {
      pcap_close(pcap);
      pcap = nullptr;
    }
  }
};

CanPcapWriter::CanPcapWriter(const std::string& path, CanPcapWriterConfig config)
    : impl_(std::make_unique<Impl>()) {
  impl_->path = path;
  impl_->pcap = pcap_open_dead_with_tstamp_precision(
      kLinkTypeCanSocketcan, static_cast<int>(config.snaplen_bytes), PCAP_TSTAMP_PRECISION_NANO);
  if (impl_->pcap == nullptr) throw CaptureError(path + ": libpcap could not create a dead handle");
  impl_->dumper = pcap_dump_open(impl_->pcap, path.c_str());
  if (impl_->dumper == nullptr) {
    const std::string reason = pcap_geterr(impl_->pcap);
    pcap_close(impl_->pcap);
    impl_->pcap = nullptr;
    throw CaptureError(fmt::format("cannot open '{}' for writing: {}", path, reason));
  }
}

CanPcapWriter::~CanPcapWriter() {
  try {
    close();
  } catch (const CaptureError&) {
    // Destructors do not throw; call close() to see the error.
  }
}

void CanPcapWriter::write_ns(int64_t t_ns, const CanFrame& frame) {
  if (impl_->dumper == nullptr) throw CaptureError(impl_->path + ": write after close");
  check_time(t_ns, kMaxPcapTimeNs, impl_->path);
  check_frame(frame, impl_->path);
  const std::vector<uint8_t> packet = socketcan_packet(frame);
  pcap_pkthdr header{};
  header.ts.tv_sec = static_cast<time_t>(t_ns / kNsPerSec);
  header.ts.tv_usec = static_cast<suseconds_t>(t_ns % kNsPerSec);  // ns with nano precision
  header.caplen = static_cast<bpf_u_int32>(packet.size());
  header.len = header.caplen;
  pcap_dump(reinterpret_cast<u_char*>(impl_->dumper), &header, packet.data());
  if (std::ferror(pcap_dump_file(impl_->dumper)) != 0) {
    throw CaptureError(fmt::format("{}: write failed: {}", impl_->path, errno_text()));
  }
}

void CanPcapWriter::close() { impl_->close(); }

// ---- CandumpWriter ----

CandumpWriter::CandumpWriter(const std::string& path, CandumpWriterConfig config)
    : path_(path), config_(std::move(config)), out_(path, std::ios::out | std::ios::trunc) {
  if (!out_)
    throw CaptureError(fmt::format("cannot open '{}' for writing: {}", path, errno_text()));
}

std::string CandumpWriter::format_line(int64_t t_ns, const CanFrame& frame,
                                       std::string_view interface_name) {
  check_time(t_ns, std::numeric_limits<int64_t>::max(), "candump");
  check_frame(frame, "candump");
  std::string line = fmt::format("({:010d}.{:06d}) {} ", t_ns / kNsPerSec,
                                 (t_ns % kNsPerSec) / 1000, interface_name);
  line += frame.extended ? fmt::format("{:08X}", frame.id) : fmt::format("{:03X}", frame.id);
  line += frame.fd ? fmt::format("##{:X}", frame.brs ? kSocketcanFdBrs : 0) : std::string("#");
  for (uint8_t byte : frame.payload()) line += fmt::format("{:02X}", byte);
  return line;
}

void CandumpWriter::write_ns(int64_t t_ns, const CanFrame& frame) {
  if (!out_.is_open()) throw CaptureError(path_ + ": write after close");
  out_ << format_line(t_ns, frame, config_.interface_name) << '\n';
  if (!out_) throw CaptureError(fmt::format("{}: write failed: {}", path_, errno_text()));
}

void CandumpWriter::close() {
  if (!out_.is_open()) return;
  out_.close();
  if (!out_) throw CaptureError(path_ + ": write failed on close");
}

// ---- PcapngWriter ----

PcapngWriter::PcapngWriter(const std::string& path, PcapngWriterConfig config)
    : path_(path), out_(path, std::ios::out | std::ios::binary | std::ios::trunc) {
  if (!out_)
    throw CaptureError(fmt::format("cannot open '{}' for writing: {}", path, errno_text()));
  std::vector<uint8_t> body;
  append_le32(body, kByteOrderMagic);
  append_le16(body, 1);           // major version
  append_le16(body, 0);           // minor version
  append_le32(body, 0xFFFFFFFF);  // section length -1: not given
  append_le32(body, 0xFFFFFFFF);
  if (!config.application.empty()) {
    put_string_option(body, kOptShbUserAppl, config.application);
    put_end_of_options(body);
  }
  write_block(kBlockSectionHeader, body);
}

uint32_t PcapngWriter::add_interface(uint16_t link_type, std::string_view name) {
  std::vector<uint8_t> body;
  append_le16(body, link_type);
  append_le16(body, 0);  // reserved
  append_le32(body, 0);  // snaplen: no limit
  if (!name.empty()) put_string_option(body, kOptIfName, name);
  const uint8_t tsresol = kTsresolNanoseconds;
  put_option(body, kOptIfTsresol, {&tsresol, 1});
  put_end_of_options(body);
  write_block(kBlockInterfaceDescription, body);
  return interfaces_++;
}

void PcapngWriter::write_packet(uint32_t interface_id, int64_t t_ns, std::span<const uint8_t> bytes,
                                std::string_view comment) {
  if (interface_id >= interfaces_) {
    throw CaptureError(fmt::format("{}: packet on interface {}, but only {} interfaces added",
                                   path_, interface_id, interfaces_));
  }
  check_time(t_ns, std::numeric_limits<int64_t>::max(), path_);
  if (bytes.size() > kMaxPacketBytes) {
    throw CaptureError(fmt::format("{}: packet of {} bytes too large", path_, bytes.size()));
  }
  const auto t = static_cast<uint64_t>(t_ns);
  std::vector<uint8_t> body;
  append_le32(body, interface_id);
  append_le32(body, static_cast<uint32_t>(t >> 32));
  append_le32(body, static_cast<uint32_t>(t));
  append_le32(body, static_cast<uint32_t>(bytes.size()));  // captured length
  append_le32(body, static_cast<uint32_t>(bytes.size()));  // original length
  body.insert(body.end(), bytes.begin(), bytes.end());
  pad_to_4(body);
  if (!comment.empty()) {
    put_string_option(body, kOptComment, comment);
    put_end_of_options(body);
  }
  write_block(kBlockEnhancedPacket, body);
}

void PcapngWriter::write_block(uint32_t type, const std::vector<uint8_t>& body) {
  if (!out_.is_open()) throw CaptureError(path_ + ": write after close");
  std::vector<uint8_t> block;
  const auto total = static_cast<uint32_t>(body.size() + kBlockOverheadBytes);
  append_le32(block, type);
  append_le32(block, total);
  block.insert(block.end(), body.begin(), body.end());
  append_le32(block, total);
  out_.write(reinterpret_cast<const char*>(block.data()),
             static_cast<std::streamsize>(block.size()));
  if (!out_) throw CaptureError(fmt::format("{}: write failed: {}", path_, errno_text()));
}

void PcapngWriter::close() {
  if (!out_.is_open()) return;
  out_.close();
  if (!out_) throw CaptureError(path_ + ": write failed on close");
}

// ---- Link pseudo-header ----

std::vector<uint8_t> encode_link_packet(const LinkCapturePacket& packet) {
  const bool spi = packet.kind == CaptureLinkKind::kSpi;
  if (spi && packet.miso.size() != packet.wire.size()) {
    throw CaptureError(fmt::format("SPI transfer: MOSI {} bytes, MISO {} bytes (must be equal)",
                                   packet.wire.size(), packet.miso.size()));
  }
  if (!spi && !packet.miso.empty()) throw CaptureError("UART packet with MISO bytes");
  std::vector<uint8_t> out = {kLinkPseudoHeaderVersion, static_cast<uint8_t>(packet.kind),
                              static_cast<uint8_t>(packet.direction), packet.flags};
  put_u32_be(out, static_cast<uint32_t>(packet.wire.size()));
  out.insert(out.end(), packet.wire.begin(), packet.wire.end());
  out.insert(out.end(), packet.miso.begin(), packet.miso.end());
  return out;
}

LinkCapturePacket decode_link_packet(std::span<const uint8_t> bytes) {
  if (bytes.size() < kLinkPseudoHeaderBytes) {
    throw CaptureError(fmt::format("link packet of {} bytes is shorter than the {}-byte header",
                                   bytes.size(), kLinkPseudoHeaderBytes));
  }
  if (bytes[0] != kLinkPseudoHeaderVersion) {
    throw CaptureError(fmt::format("link packet: unknown pseudo-header version {}", bytes[0]));
  }
  if (bytes[1] != static_cast<uint8_t>(CaptureLinkKind::kUart) &&
      bytes[1] != static_cast<uint8_t>(CaptureLinkKind::kSpi)) {
    throw CaptureError(fmt::format("link packet: unknown link kind {}", bytes[1]));
  }
  if (bytes[2] > static_cast<uint8_t>(CaptureDirection::kHostToCoprocessor)) {
    throw CaptureError(fmt::format("link packet: unknown direction {}", bytes[2]));
  }
  LinkCapturePacket packet;
  packet.kind = static_cast<CaptureLinkKind>(bytes[1]);
  packet.direction = static_cast<CaptureDirection>(bytes[2]);
  packet.flags = bytes[3];
  const uint64_t length = get_u32_be(&bytes[4]);
  const uint64_t sides = packet.kind == CaptureLinkKind::kSpi ? 2 : 1;
  const std::size_t present = bytes.size() - kLinkPseudoHeaderBytes;
  if (length * sides != present) {
    throw CaptureError(fmt::format(
        "link packet: length {} x {} does not match the {} bytes present", length, sides, present));
  }
  const auto data = bytes.subspan(kLinkPseudoHeaderBytes);
  packet.wire.assign(data.begin(), data.begin() + static_cast<std::ptrdiff_t>(length));
  if (sides == 2)
    packet.miso.assign(data.begin() + static_cast<std::ptrdiff_t>(length), data.end());
  return packet;
}

// ---- read_can_pcap ----

namespace {

struct PcapCloser {
  void operator()(pcap_t* p) const { pcap_close(p); }
};

CanFrame parse_socketcan_packet(const pcap_pkthdr& header, const uint8_t* data) {
  if (header.caplen < header.len) {
    throw CaptureError(
        fmt::format("packet truncated to {} of {} bytes", header.caplen, header.len));
  }
  if (header.caplen < kSocketcanHeaderBytes) {
    throw CaptureError(
        fmt::format("{} bytes, shorter than the 8-byte SocketCAN header", header.caplen));
  }
  const uint32_t id_word = get_u32_be(data);
  if ((id_word & kSocketcanErrorFlag) != 0) throw CaptureError("error frame (not a data frame)");
  if ((id_word & kSocketcanRtrFlag) != 0) throw CaptureError("RTR frame (not a data frame)");
  CanFrame frame;
  frame.extended = (id_word & kSocketcanExtendedFlag) != 0;
  frame.id = id_word & kCanExtendedIdMask;
  frame.len = data[4];
  frame.fd = (data[5] & kSocketcanFdFdf) != 0 || header.caplen == kCanFdMtuBytes;
  frame.brs = frame.fd && (data[5] & kSocketcanFdBrs) != 0;
  const std::size_t data_bytes = header.caplen - kSocketcanHeaderBytes;
  if (frame.len > data_bytes || frame.len > frame.data.size()) {
    throw CaptureError(
        fmt::format("CAN length {} exceeds the {} captured data bytes", frame.len, data_bytes));
  }
  if (!frame.fd && frame.len > kClassicDataBytes) {
    throw CaptureError(fmt::format("classic frame with length {}", frame.len));
  }
  std::copy(data + kSocketcanHeaderBytes, data + kSocketcanHeaderBytes + frame.len,
            frame.data.begin());
  if (!is_valid(frame)) {
    throw CaptureError(fmt::format("invalid frame (id 0x{:X}, len {})", frame.id, frame.len));
  }
  return frame;
}

}  // namespace

namespace {

/// Reads the pcap; with `problems` bad packets and a truncation are described there, else thrown.
std::vector<CanCaptureRecord> read_can_pcap_impl(const std::string& path,
                                                 std::vector<std::string>* problems) {
  char errbuf[PCAP_ERRBUF_SIZE] = {};
  std::unique_ptr<pcap_t, PcapCloser> pcap(
      pcap_open_offline_with_tstamp_precision(path.c_str(), PCAP_TSTAMP_PRECISION_NANO, errbuf));
  if (!pcap) throw CaptureError(fmt::format("{}: {}", path, errbuf));
  if (pcap_datalink(pcap.get()) != kLinkTypeCanSocketcan) {
    throw CaptureError(fmt::format("{}: link type {}, expected {} (LINKTYPE_CAN_SOCKETCAN)", path,
                                   pcap_datalink(pcap.get()), kLinkTypeCanSocketcan));
  }
  std::vector<CanCaptureRecord> records;
  pcap_pkthdr* header = nullptr;
  const u_char* data = nullptr;
  int rc = 0;
  std::size_t index = 0;
  for (; (rc = pcap_next_ex(pcap.get(), &header, &data)) == 1; ++index) {
    try {
      const int64_t t_ns = static_cast<int64_t>(header->ts.tv_sec) * kNsPerSec +
                           static_cast<int64_t>(header->ts.tv_usec);
      records.push_back({t_ns, parse_socketcan_packet(*header, data)});
    } catch (const CaptureError& e) {
      const std::string what = fmt::format("{}: packet {}: {}", path, index, e.what());
      if (problems == nullptr) throw CaptureError(what);
      problems->push_back(what);
    }
  }
  if (rc == PCAP_ERROR) {
    const std::string what =
        fmt::format("{}: after packet {}: {}", path, index, pcap_geterr(pcap.get()));
    if (problems == nullptr) throw CaptureError(what);
    problems->push_back(what);
  }
  return records;
}

}  // namespace

std::vector<CanCaptureRecord> read_can_pcap(const std::string& path) {
  return read_can_pcap_impl(path, nullptr);
}

std::vector<CanCaptureRecord> read_can_pcap(const std::string& path,
                                            std::vector<std::string>& problems) {
  return read_can_pcap_impl(path, &problems);
}

// ---- parse_pcapng ----

namespace {

struct PcapngInterface {
  uint16_t link_type = 0;
  uint8_t tsresol = kTsresolDefault;
  int64_t tsoffset_s = 0;
};

/// Reads the integers of one section in its byte order.
struct ByteOrder {
  bool big_endian = false;

  uint16_t u16(const uint8_t* p) const {
    return big_endian ? static_cast<uint16_t>((p[0] << 8) | p[1])
                      : static_cast<uint16_t>((p[1] << 8) | p[0]);
  }
  uint32_t u32(const uint8_t* p) const {
    return big_endian
               ? get_u32_be(p)
               : (uint32_t{p[3]} << 24) | (uint32_t{p[2]} << 16) | (uint32_t{p[1]} << 8) | p[0];
  }
  uint64_t u64(const uint8_t* p) const {
    const uint64_t first = u32(p), second = u32(p + 4);
    return big_endian ? (first << 32) | second : (second << 32) | first;
  }
};

struct PcapngOption {
  uint16_t code = 0;
  std::span<const uint8_t> value;
};

/// The options of a block body from `offset` on; throws when one overruns the body.
std::vector<PcapngOption> parse_options(std::span<const uint8_t> body, std::size_t offset,
                                        const ByteOrder& order) {
  std::vector<PcapngOption> options;
  while (offset + 4 <= body.size()) {
    const uint16_t code = order.u16(&body[offset]);
    const std::size_t length = order.u16(&body[offset + 2]);
    if (code == kOptEndOfOpt) break;
    const std::size_t padded = (length + 3) / 4 * 4;
    if (padded > body.size() - offset - 4) {
      throw CaptureError(fmt::format("option {} of {} bytes overruns the block", code, length));
    }
    options.push_back({code, body.subspan(offset + 4, length)});
    offset += 4 + padded;
  }
  return options;
}

int64_t pcapng_time_ns(uint64_t ts, const PcapngInterface& iface) {
  const bool power_of_two = (iface.tsresol & 0x80) != 0;
  const int exponent = iface.tsresol & 0x7F;
  if ((!power_of_two && exponent > 19) || (power_of_two && exponent > 63)) {
    throw CaptureError(fmt::format("unsupported if_tsresol 0x{:02X}", iface.tsresol));
  }
  unsigned __int128 units_per_s = 1;
  for (int i = 0; i < exponent; ++i) units_per_s *= power_of_two ? 2 : 10;
  const unsigned __int128 ns = static_cast<unsigned __int128>(ts) * kNsPerSec / units_per_s;
  const __int128 t =
      static_cast<__int128>(ns) + static_cast<__int128>(iface.tsoffset_s) * kNsPerSec;
  if (t > std::numeric_limits<int64_t>::max() || t < std::numeric_limits<int64_t>::min()) {
    throw CaptureError("timestamp does not fit int64 nanoseconds");
  }
  return static_cast<int64_t>(t);
}

class PcapngParser {
 public:
  explicit PcapngParser(std::span<const uint8_t> image) : image_(image) {}

  std::vector<PcapngRecord> parse() {
    std::size_t offset = 0;
    while (offset < image_.size()) {
      try {
        offset += parse_block(offset);
      } catch (const CaptureError& e) {
        throw CaptureError(fmt::format("pcapng block at offset {}: {}", offset, e.what()));
      }
    }
    if (!in_section_) throw CaptureError("pcapng: empty file (no Section Header Block)");
    return std::move(records_);
  }

 private:
  /// Parses the block at `offset`; returns its total length.
  std::size_t parse_block(std::size_t offset) {
    const std::size_t left = image_.size() - offset;
    if (left < kBlockOverheadBytes) {
      throw CaptureError(fmt::format("truncated: {} bytes left, a block needs at least 12", left));
    }
    const uint8_t* p = &image_[offset];
    const bool section = ByteOrder{}.u32(p) == kBlockSectionHeader;
    if (section) start_section(p, left);
    if (!in_section_) throw CaptureError("not a pcapng file (no Section Header Block first)");
    const uint32_t type = order_.u32(p);
    const std::size_t total = order_.u32(p + 4);
    if (total < kBlockOverheadBytes || total % 4 != 0 || total > left) {
      throw CaptureError(fmt::format("block length {} invalid ({} bytes left)", total, left));
    }
    if (order_.u32(p + total - 4) != total) {
      throw CaptureError(fmt::format("trailing block length {} differs from {}",
                                     order_.u32(p + total - 4), total));
    }
    const auto body = image_.subspan(offset + 8, total - kBlockOverheadBytes);
    if (type == kBlockSectionHeader) parse_section_body(body);
    if (type == kBlockInterfaceDescription) parse_interface(body);
    if (type == kBlockEnhancedPacket) parse_packet(body);
    return total;
  }

  void start_section(const uint8_t* p, std::size_t left) {
    if (left < 12) throw CaptureError("truncated Section Header Block");
    const uint32_t magic = ByteOrder{false}.u32(p + 8);
    if (magic == kByteOrderMagic) {
      order_.big_endian = false;
    } else if (ByteOrder{true}.u32(p + 8) == kByteOrderMagic) {
      order_.big_endian = true;
    } else {
      throw CaptureError(fmt::format("bad byte-order magic 0x{:08X}", magic));
    }
    in_section_ = true;
    interfaces_.clear();
  }

  void parse_section_body(std::span<const uint8_t> body) {
    if (body.size() < 16) throw CaptureError("Section Header Block shorter than 28 bytes");
    const uint16_t major = order_.u16(&body[4]);
    if (major != 1) throw CaptureError(fmt::format("unsupported pcapng major version {}", major));
  }

  void parse_interface(std::span<const uint8_t> body) {
    if (body.size() < 8) throw CaptureError("Interface Description Block shorter than 20 bytes");
    PcapngInterface iface;
    iface.link_type = order_.u16(&body[0]);
    for (const PcapngOption& option : parse_options(body, 8, order_)) {
      if (option.code == kOptIfTsresol && option.value.size() == 1) iface.tsresol = option.value[0];
      if (option.code == kOptIfTsoffset && option.value.size() == 8) {
        iface.tsoffset_s = static_cast<int64_t>(order_.u64(option.value.data()));
      }
    }
    interfaces_.push_back(iface);
  }

  void parse_packet(std::span<const uint8_t> body) {
    if (body.size() < 20) throw CaptureError("Enhanced Packet Block shorter than 32 bytes");
    const uint32_t interface_id = order_.u32(&body[0]);
    if (interface_id >= interfaces_.size()) {
      throw CaptureError(fmt::format("packet on interface {}, but {} interfaces are described",
                                     interface_id, interfaces_.size()));
    }
    const std::size_t caplen = order_.u32(&body[12]);
    if (caplen > body.size() - 20) {
      throw CaptureError(fmt::format("captured length {} exceeds the {} bytes of the block", caplen,
                                     body.size() - 20));
    }
    const PcapngInterface& iface = interfaces_[interface_id];
    const uint64_t ts = (uint64_t{order_.u32(&body[4])} << 32) | order_.u32(&body[8]);
    PcapngRecord record;
    record.interface_id = interface_id;
    record.link_type = iface.link_type;
    record.t_ns = pcapng_time_ns(ts, iface);
    record.bytes.assign(body.begin() + 20, body.begin() + 20 + static_cast<std::ptrdiff_t>(caplen));
    const std::size_t options_at = 20 + (caplen + 3) / 4 * 4;
    if (options_at > body.size()) throw CaptureError("packet data padding overruns the block");
    for (const PcapngOption& option : parse_options(body, options_at, order_)) {
      if (option.code == kOptComment && record.comment.empty()) {
        record.comment.assign(option.value.begin(), option.value.end());
      }
    }
    records_.push_back(std::move(record));
  }

  std::span<const uint8_t> image_;
  ByteOrder order_;
  bool in_section_ = false;
  std::vector<PcapngInterface> interfaces_;
  std::vector<PcapngRecord> records_;
};

}  // namespace

std::vector<PcapngRecord> parse_pcapng(std::span<const uint8_t> image) {
  return PcapngParser(image).parse();
}

std::vector<PcapngRecord> read_pcapng(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw CaptureError(fmt::format("cannot open '{}': {}", path, errno_text()));
  const std::vector<uint8_t> image((std::istreambuf_iterator<char>(in)),
                                   std::istreambuf_iterator<char>());
  if (in.bad()) throw CaptureError(fmt::format("{}: read failed", path));
  try {
    return parse_pcapng(image);
  } catch (const CaptureError& e) {
    throw CaptureError(fmt::format("{}: {}", path, e.what()));
  }
}

}  // namespace qlio::link
