#pragma once
// Helpers of the capture and dissector tests: a scratch directory, running the peer tools
// (tshark, python-can) and parsing their output, and frame builders written from the reference
// layouts (ISO-TP: /work/shared/reference/links.md; UART: link/uart_framing.hpp) independently of
// the project's own ISO-TP engine and UART framing.

#include <gtest/gtest.h>
#include <stdlib.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <span>
#include <sstream>
#include <string>
#include <vector>

#include "link/can_frame.hpp"
#include "tests/test_util.hpp"

namespace qlio::link::test {

inline constexpr const char* kTshark = "/usr/bin/tshark";
inline constexpr const char* kPython = "/usr/bin/python3";
/// tshark's CAN heuristics (AUTOSAR NM, I-PduM, Signal PDU) claim some plain frames (e.g. id 0,
/// data 00 FF); disabled so that CAN data stays in data.data.
inline constexpr const char* kTsharkPlainCan =
    "--disable-protocol autosar-nm --disable-protocol ipdum --disable-protocol signal_pdu";

/// A fresh directory under the system temp dir, removed with its contents at scope exit.
class ScratchDir {
 public:
  ScratchDir() {
    std::string pattern = (std::filesystem::temp_directory_path() / "qlio-capture-XXXXXX").string();
    if (mkdtemp(pattern.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
    path_ = pattern;
  }
  ~ScratchDir() {
    std::error_code ignored;
    std::filesystem::remove_all(path_, ignored);
  }
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;

  std::string file(const std::string& name) const { return (path_ / name).string(); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

struct CommandResult {
  int exit_code = -1;
  std::string out;
  std::string err;
};

using qlio::test::read_text;

inline std::vector<uint8_t> read_bytes(const std::string& path) {
  const std::string text = read_text(path);
  return {text.begin(), text.end()};
}

inline void write_bytes(const std::string& path, std::span<const uint8_t> bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(bytes.data()),
            static_cast<std::streamsize>(bytes.size()));
}

/// Runs `command` with sh, stdout captured, stderr into a file next to `scratch`.
inline CommandResult run_command(const std::string& command, const ScratchDir& scratch) {
  const std::string err_path = scratch.file("stderr.txt");
  CommandResult result;
  FILE* pipe = popen((command + " 2>" + err_path).c_str(), "r");
  if (pipe == nullptr) return result;
  std::array<char, 4096> buffer;
  std::size_t n = 0;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0)
    result.out.append(buffer.data(), n);
  const int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  result.err = read_text(err_path);
  return result;
}

inline bool tool_present(const char* path) { return access(path, X_OK) == 0; }

/// Skips the test when tshark is missing; `role` (a string literal) says what tshark is to it.
#define QLIO_SKIP_WITHOUT_TSHARK(role)                                \
  if (!::qlio::link::test::tool_present(::qlio::link::test::kTshark)) \
  GTEST_SKIP() << ::qlio::link::test::kTshark << " is missing (apt-get install tshark); " role

inline bool python_can_present(const ScratchDir& scratch) {
  return tool_present(kPython) &&
         run_command(std::string(kPython) + " -c 'import can'", scratch).exit_code == 0;
}

/// The lines of `text` split at tabs (tshark -T fields output).
inline std::vector<std::vector<std::string>> split_rows(const std::string& text) {
  std::vector<std::vector<std::string>> rows;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    std::vector<std::string> cells;
    std::size_t start = 0;
    while (true) {
      const std::size_t tab = line.find('\t', start);
      cells.push_back(line.substr(start, tab - start));
      if (tab == std::string::npos) break;
      start = tab + 1;
    }
    rows.push_back(cells);
  }
  return rows;
}

/// tshark -r FILE [args] -T fields -e F1 -e F2 ...: one row per packet. The personal Wireshark
/// configuration is replaced by an empty one so that only `args` set preferences. Running as
/// root makes tshark warn on stderr; stderr is only shown when tshark fails.
inline std::vector<std::vector<std::string>> tshark_fields(const ScratchDir& scratch,
                                                           const std::string& file,
                                                           const std::vector<std::string>& fields,
                                                           const std::string& args = "") {
  const std::string config = scratch.file("wireshark-config");
  std::filesystem::create_directories(config);
  std::string command = "WIRESHARK_CONFIG_DIR=" + config + " " + kTshark + " -r " + file + " " +
                        args + " -T fields -E occurrence=a -E aggregator=,";
  for (const std::string& field : fields) command += " -e " + field;
  const CommandResult result = run_command(command, scratch);
  EXPECT_EQ(result.exit_code, 0) << command << "\n" << result.err;
  return split_rows(result.out);
}

inline std::string hex(std::span<const uint8_t> bytes) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string out;
  for (uint8_t b : bytes) {
    out += kDigits[b >> 4];
    out += kDigits[b & 0xF];
  }
  return out;
}

/// "1700000000.123456789" for t_ns (tshark's frame.time_epoch at ns resolution).
inline std::string epoch_ns_text(int64_t t_ns) {
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%lld.%09lld", static_cast<long long>(t_ns / 1000000000),
                static_cast<long long>(t_ns % 1000000000));
  return buffer;
}

inline CanFrame make_frame(uint32_t id, std::vector<uint8_t> data, bool extended = false,
                           bool fd = false, bool brs = false) {
  CanFrame frame;
  frame.id = id;
  frame.extended = extended;
  frame.fd = fd;
  frame.brs = brs;
  frame.len = static_cast<uint8_t>(data.size());
  std::copy(data.begin(), data.end(), frame.data.begin());
  return frame;
}

// ---- ISO-TP frames by hand (normal addressing, links.md table) ----

inline std::size_t next_fd_length(std::size_t n) {
  for (std::size_t length : {8, 12, 16, 20, 24, 32, 48, 64}) {
    if (n <= length) return length;
  }
  return 64;
}

/// The frames of one message, padded with 0xCC: classic (tx_dl 8) or CAN FD (tx_dl 64, BRS).
/// Only the data frames; the flow control is flow_control_frame().
inline std::vector<CanFrame> isotp_frames(std::span<const uint8_t> message, uint32_t id,
                                          bool extended, bool fd) {
  const std::size_t tx_dl = fd ? 64 : 8;
  std::vector<std::vector<uint8_t>> contents;
  const std::size_t n = message.size();
  if (n <= 7) {
    contents.push_back({static_cast<uint8_t>(n)});
    contents.back().insert(contents.back().end(), message.begin(), message.end());
  } else if (n <= tx_dl - 2) {
    contents.push_back({0x00, static_cast<uint8_t>(n)});
    contents.back().insert(contents.back().end(), message.begin(), message.end());
  } else {
    const std::size_t first = tx_dl - 2;
    contents.push_back({static_cast<uint8_t>(0x10 | (n >> 8)), static_cast<uint8_t>(n & 0xFF)});
    contents.back().insert(contents.back().end(), message.begin(), message.begin() + first);
    uint8_t sn = 1;
    for (std::size_t at = first; at < n; at += tx_dl - 1) {
      const std::size_t take = std::min(tx_dl - 1, n - at);
      contents.push_back({static_cast<uint8_t>(0x20 | sn)});
      contents.back().insert(contents.back().end(), message.begin() + at,
                             message.begin() + at + take);
      sn = static_cast<uint8_t>((sn + 1) & 0x0F);
    }
  }
  std::vector<CanFrame> frames;
  for (std::vector<uint8_t>& data : contents) {
    data.resize(fd ? next_fd_length(data.size()) : 8, 0xCC);
    frames.push_back(make_frame(id, data, extended, fd, fd));
  }
  return frames;
}

/// FC "continue to send", BS 0, STmin 0, padded to 8 bytes.
inline CanFrame flow_control_frame(uint32_t id, bool extended, bool fd) {
  return make_frame(id, {0x30, 0x00, 0x00, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC}, extended, fd, fd);
}

// ---- UART framing by hand: COBS(payload || CRC-32C little-endian) || 0x00 ----

inline uint32_t reference_crc32c(std::span<const uint8_t> data) {
  uint32_t crc = 0xFFFFFFFF;
  for (uint8_t byte : data) {
    crc ^= byte;
    for (int bit = 0; bit < 8; ++bit) crc = (crc & 1) ? (crc >> 1) ^ 0x82F63B78 : crc >> 1;
  }
  return ~crc;
}

/// COBS as Cheshire & Baker describe it: blocks of a code byte and up to 254 non-zero bytes; a
/// full block implies no zero and ends the encoding when the data ends with it.
inline std::vector<uint8_t> reference_cobs(std::span<const uint8_t> data) {
  std::vector<uint8_t> out = {0};
  std::size_t code_at = 0;
  uint8_t code = 1;
  for (std::size_t i = 0; i < data.size(); ++i) {
    if (data[i] == 0) {
      out[code_at] = code;
      code_at = out.size();
      out.push_back(0);
      code = 1;
      continue;
    }
    out.push_back(data[i]);
    if (++code == 0xFF) {
      out[code_at] = code;
      if (i + 1 == data.size()) return out;
      code_at = out.size();
      out.push_back(0);
      code = 1;
    }
  }
  out[code_at] = code;
  return out;
}

inline std::vector<uint8_t> reference_uart_frame(std::span<const uint8_t> payload,
                                                 uint32_t crc_xor = 0) {
  std::vector<uint8_t> raw(payload.begin(), payload.end());
  const uint32_t crc = reference_crc32c(payload) ^ crc_xor;
  for (int shift = 0; shift < 32; shift += 8) raw.push_back(static_cast<uint8_t>(crc >> shift));
  std::vector<uint8_t> frame = reference_cobs(raw);
  frame.push_back(0x00);
  return frame;
}

}  // namespace qlio::link::test
