// The edge of the capture analysis: format detection, the candump reader, reading files.

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>

#include "captures/capture_analysis.hpp"
#include "common/stamp.hpp"

namespace qlio::captures {
namespace {

constexpr uint32_t kPcapMagicUs = 0xA1B2C3D4;
constexpr uint32_t kPcapMagicNs = 0xA1B23C4D;
constexpr uint32_t kPcapngSectionHeader = 0x0A0D0D0A;
constexpr std::size_t kMagicBytes = 4;
constexpr uint8_t kCandumpFdBrs = 0x01;
constexpr uint8_t kCandumpFdEsi = 0x02;
using common::kNsPerSec;

uint32_t read_u32_be(std::span<const uint8_t> b) {
  return (uint32_t{b[0]} << 24) | (uint32_t{b[1]} << 16) | (uint32_t{b[2]} << 8) | b[3];
}

uint32_t byte_swap(uint32_t v) {
  return ((v & 0xFF) << 24) | ((v & 0xFF00) << 8) | ((v >> 8) & 0xFF00) | (v >> 24);
}

std::optional<uint8_t> hex_digit(char c) {
  if (c >= '0' && c <= '9') return static_cast<uint8_t>(c - '0');
  if (c >= 'a' && c <= 'f') return static_cast<uint8_t>(c - 'a' + 10);
  if (c >= 'A' && c <= 'F') return static_cast<uint8_t>(c - 'A' + 10);
  return std::nullopt;
}

/// Hex digits -> value; nullopt on an empty string, a non-hex digit or more than 8 digits.
std::optional<uint32_t> parse_hex_u32(std::string_view text) {
  if (text.empty() || text.size() > 8) return std::nullopt;
  uint32_t value = 0;
  for (char c : text) {
    const auto digit = hex_digit(c);
    if (!digit) return std::nullopt;
    value = (value << 4) | *digit;
  }
  return value;
}

/// "(SECONDS.FRACTION)" -> ns; the fraction may have 1..9 digits.
std::optional<int64_t> parse_candump_time(std::string_view text) {
  if (text.size() < 3 || text.front() != '(' || text.back() != ')') return std::nullopt;
  text = text.substr(1, text.size() - 2);
  const std::size_t dot = text.find('.');
  const std::string_view whole = text.substr(0, dot);
  const std::string_view fraction = dot == std::string_view::npos ? "" : text.substr(dot + 1);
  if (whole.empty() || whole.size() > 10 || fraction.size() > 9) return std::nullopt;
  int64_t seconds = 0;
  auto [end, ec] = std::from_chars(whole.data(), whole.data() + whole.size(), seconds);
  if (ec != std::errc() || end != whole.data() + whole.size() || seconds < 0) return std::nullopt;
  int64_t ns = 0;
  for (std::size_t i = 0; i < 9; ++i) {
    int64_t digit = 0;
    if (i < fraction.size()) {
      if (!std::isdigit(static_cast<unsigned char>(fraction[i]))) return std::nullopt;
      digit = fraction[i] - '0';
    }
    ns = ns * 10 + digit;
  }
  return seconds * kNsPerSec + ns;
}

/// One candump frame "ID#DATA" / "ID##FDATA"; throws CaptureError (without the line prefix).
link::CanFrame parse_candump_frame(std::string_view text) {
  const std::size_t hash = text.find('#');
  if (hash == std::string_view::npos) throw link::CaptureError("no '#' between id and data");
  const std::string_view id_text = text.substr(0, hash);
  link::CanFrame frame;
  if (id_text.size() != 3 && id_text.size() != 8) {
    throw link::CaptureError(
        fmt::format("id '{}' must have 3 (11-bit) or 8 (29-bit) hex digits", id_text));
  }
  const auto id = parse_hex_u32(id_text);
  if (!id) throw link::CaptureError(fmt::format("id '{}' is not hex", id_text));
  frame.extended = id_text.size() == 8;
  frame.id = *id;
  if (frame.id > (frame.extended ? link::kCanExtendedIdMask : link::kCanStandardIdMask)) {
    throw link::CaptureError(fmt::format("id '{}' out of range", id_text));
  }
  std::string_view data = text.substr(hash + 1);
  if (!data.empty() && (data.front() == 'R' || data.front() == 'r')) {
    throw link::CaptureError("RTR frame (not a data frame)");
  }
  if (!data.empty() && data.front() == '#') {
    frame.fd = true;
    if (data.size() < 2) throw link::CaptureError("FD frame without its flags digit");
    const auto flags = hex_digit(data[1]);
    if (!flags || (*flags & ~(kCandumpFdBrs | kCandumpFdEsi)) != 0) {
      throw link::CaptureError(fmt::format("FD flags '{}' invalid", data[1]));
    }
    frame.brs = (*flags & kCandumpFdBrs) != 0;
    data = data.substr(2);
  }
  const std::size_t max_bytes = frame.fd ? frame.data.size() : 8;
  if (data.size() % 2 != 0) {
    throw link::CaptureError(fmt::format("odd number ({}) of data hex digits", data.size()));
  }
  if (data.size() / 2 > max_bytes) {
    throw link::CaptureError(fmt::format("{} data bytes, at most {} in a {} frame", data.size() / 2,
                                         max_bytes, frame.fd ? "CAN FD" : "classic"));
  }
  for (std::size_t i = 0; i < data.size(); i += 2) {
    const auto hi = hex_digit(data[i]), lo = hex_digit(data[i + 1]);
    if (!hi || !lo) throw link::CaptureError(fmt::format("data '{}' is not hex", data));
    frame.data[i / 2] = static_cast<uint8_t>((*hi << 4) | *lo);
  }
  frame.len = static_cast<uint8_t>(data.size() / 2);
  if (!link::is_valid(frame)) {
    throw link::CaptureError(fmt::format("length {} is not a valid {} length", frame.len,
                                         frame.fd ? "CAN FD" : "classic CAN"));
  }
  return frame;
}

/// Enough to tell the formats apart: a magic number, or a candump line's leading blanks and '('.
constexpr std::size_t kFormatProbeBytes = 4096;

/// The file's bytes, its first max_bytes only when given.
std::vector<uint8_t> read_file_bytes(
    const std::string& path, std::size_t max_bytes = std::numeric_limits<std::size_t>::max()) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw link::CaptureError(fmt::format("cannot open '{}'", path));
  std::vector<uint8_t> bytes;
  for (std::istreambuf_iterator<char> it(in), end; it != end && bytes.size() < max_bytes; ++it) {
    bytes.push_back(static_cast<uint8_t>(*it));
  }
  if (in.bad()) throw link::CaptureError(fmt::format("{}: read failed", path));
  return bytes;
}

std::vector<link::CanCaptureRecord> parse_candump_lines(std::string_view text,
                                                        std::vector<std::string>* problems);

}  // namespace

std::string_view to_string(CaptureFormat format) {
  switch (format) {
    case CaptureFormat::kPcap:
      return "pcap";
    case CaptureFormat::kPcapng:
      return "pcapng";
    case CaptureFormat::kCandump:
      return "candump";
  }
  return "?";
}

CaptureFormat detect_capture_format(std::span<const uint8_t> head) {
  if (head.size() >= kMagicBytes) {
    const uint32_t magic = read_u32_be(head);
    for (uint32_t m : {kPcapMagicUs, kPcapMagicNs}) {
      if (magic == m || magic == byte_swap(m)) return CaptureFormat::kPcap;
    }
    if (magic == kPcapngSectionHeader) return CaptureFormat::kPcapng;
  }
  std::size_t i = 0;
  while (i < head.size() && std::isspace(head[i])) ++i;
  if (i < head.size() && head[i] == '(') return CaptureFormat::kCandump;
  std::string shown;
  for (std::size_t k = 0; k < std::min<std::size_t>(head.size(), kMagicBytes); ++k) {
    shown += fmt::format("{:02x}", head[k]);
  }
  throw link::CaptureError(
      head.empty() ? std::string("empty file: not a capture")
                   : fmt::format("unknown capture format (first bytes {}): expected pcap, pcapng "
                                 "or a candump -L log",
                                 shown));
}

std::vector<link::CanCaptureRecord> parse_candump(std::string_view text) {
  return parse_candump_lines(text, nullptr);
}

std::vector<link::CanCaptureRecord> parse_candump(std::string_view text,
                                                  std::vector<std::string>& problems) {
  return parse_candump_lines(text, &problems);
}

namespace {

std::vector<link::CanCaptureRecord> parse_candump_lines(std::string_view text,
                                                        std::vector<std::string>* problems) {
  std::vector<link::CanCaptureRecord> records;
  std::size_t line_number = 0;
  while (!text.empty()) {
    const std::size_t eol = text.find('\n');
    std::string_view line = text.substr(0, eol);
    text = eol == std::string_view::npos ? std::string_view{} : text.substr(eol + 1);
    ++line_number;
    while (!line.empty() && std::isspace(static_cast<unsigned char>(line.back()))) {
      line.remove_suffix(1);
    }
    while (!line.empty() && std::isspace(static_cast<unsigned char>(line.front()))) {
      line.remove_prefix(1);
    }
    if (line.empty()) continue;
    try {
      std::array<std::string_view, 3> fields;
      std::size_t count = 0;
      std::string_view rest = line;
      while (!rest.empty() && count < fields.size()) {
        const std::size_t space = rest.find_first_of(" \t");
        fields[count++] = rest.substr(0, space);
        rest = space == std::string_view::npos ? std::string_view{} : rest.substr(space);
        while (!rest.empty() && (rest.front() == ' ' || rest.front() == '\t'))
          rest.remove_prefix(1);
      }
      if (count < 3) throw link::CaptureError("expected '(TIME) IFACE ID#DATA'");
      // candump -L may append " R" / " T" (direction) after the frame: ignored.
      const auto t_ns = parse_candump_time(fields[0]);
      if (!t_ns) throw link::CaptureError(fmt::format("timestamp '{}' invalid", fields[0]));
      records.push_back({*t_ns, parse_candump_frame(fields[2])});
    } catch (const link::CaptureError& e) {
      const std::string what = fmt::format("candump line {}: {}", line_number, e.what());
      if (problems == nullptr) throw link::CaptureError(what);
      problems->push_back(what);
    }
  }
  return records;
}

}  // namespace

CaptureInput read_capture(const std::string& path) {
  CaptureInput input;
  try {
    // From the first bytes alone, so that a file of another kind is named at once, not after
    // reading all of it (a bag of gigabytes, /dev/zero).
    input.format = detect_capture_format(read_file_bytes(path, kFormatProbeBytes));
  } catch (const link::CaptureError& e) {
    throw link::CaptureError(fmt::format("{}: {}", path, e.what()));
  }
  // libpcap reads a pcap itself; the other formats are parsed from memory.
  const std::vector<uint8_t> bytes =
      input.format == CaptureFormat::kPcap ? std::vector<uint8_t>{} : read_file_bytes(path);
  switch (input.format) {
    case CaptureFormat::kPcap:
      input.can = link::read_can_pcap(path, input.read_problems);
      break;
    case CaptureFormat::kPcapng: {
      try {
        input.packets = link::parse_pcapng(bytes);
      } catch (const link::CaptureError& e) {
        throw link::CaptureError(fmt::format("{}: {}", path, e.what()));
      }
      const bool can = std::any_of(input.packets.begin(), input.packets.end(), [](const auto& r) {
        return r.link_type == link::kLinkTypeCanSocketcan;
      });
      if (can) {  // CAN frames in pcapng: libpcap reads them as it reads a pcap
        input.packets.clear();
        input.can = link::read_can_pcap(path, input.read_problems);
      }
      break;
    }
    case CaptureFormat::kCandump:
      try {
        input.can = parse_candump(
            std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()),
            input.read_problems);
      } catch (const link::CaptureError& e) {
        throw link::CaptureError(fmt::format("{}: {}", path, e.what()));
      }
      break;
  }
  return input;
}

}  // namespace qlio::captures
