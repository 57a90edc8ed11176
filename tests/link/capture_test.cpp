// Capture writers against the peer tools (tshark, python-can, editcap) and the readers against
// the writers and against files the peer tools wrote.
#include "link/capture.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "protocol/codec.hpp"
#include "tests/link/capture_test_util.hpp"

namespace qlio::link {
namespace {

using test::epoch_ns_text;
using test::hex;
using test::make_frame;
using test::ScratchDir;

constexpr int64_t kT0Ns = 1'700'000'000'123'456'789;

/// Classic, extended, empty, and FD frames with and without BRS, at times with every ns digit.
struct TimedFrame {
  int64_t t_ns;
  CanFrame frame;
};

std::vector<TimedFrame> mixed_frames() {
  return {
      {kT0Ns, make_frame(0x123, {0xDE, 0xAD, 0xBE, 0xEF})},
      {kT0Ns + 1, make_frame(0x1ABCDEF0, {1, 2, 3, 4, 5, 6, 7, 8}, true)},
      {kT0Ns + 1'000'000'001, make_frame(0x7FF, {})},
      {kT0Ns + 2'000'000'000,
       make_frame(0x456, {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11}, false, true, true)},
      {kT0Ns + 2'999'999'999,
       make_frame(0x00000001, std::vector<uint8_t>(64, 0xA5), true, true, false)},
      {kT0Ns + 3'000'000'000, make_frame(0x000, {0x00, 0xFF}, false, true, true)},
  };
}

void write_pcap(const std::string& path, const std::vector<TimedFrame>& frames) {
  CanPcapWriter writer(path);
  for (const TimedFrame& f : frames) writer.write_ns(f.t_ns, f.frame);
  writer.close();
}

std::vector<uint8_t> encoded(protocol::Body body, uint16_t seq, uint32_t scan_id) {
  return protocol::encode(protocol::make_message(std::move(body), seq, scan_id),
                          protocol::QuantizerParams{});
}

TEST(CapturePcap, TsharkReadsIdsLengthsFlagsDataAndNanosecondTimes) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  const std::vector<TimedFrame> frames = mixed_frames();
  write_pcap(path, frames);

  const auto rows = test::tshark_fields(scratch, path,
                                        {"frame.time_epoch", "can.id", "can.flags.xtd", "can.len",
                                         "canfd.flags.brs", "data.data", "frame.cap_len"},
                                        test::kTsharkPlainCan);
  ASSERT_EQ(rows.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const CanFrame& frame = frames[i].frame;
    SCOPED_TRACE("frame " + std::to_string(i));
    ASSERT_EQ(rows[i].size(), 7u);
    EXPECT_EQ(rows[i][0], epoch_ns_text(frames[i].t_ns));
    EXPECT_EQ(rows[i][1], std::to_string(frame.id));
    EXPECT_EQ(rows[i][2], frame.extended ? "1" : "0");
    EXPECT_EQ(rows[i][3], std::to_string(frame.len));
    // canfd.flags.brs exists only in the CAN FD dissection.
    EXPECT_EQ(rows[i][4], frame.fd ? (frame.brs ? "1" : "0") : "");
    EXPECT_EQ(rows[i][5], hex(frame.payload()));
    EXPECT_EQ(rows[i][6], frame.fd ? "72" : "16");  // Linux CANFD_MTU / CAN_MTU
  }
}

TEST(CapturePcap, FileHeaderIsNanosecondPcapOfLinkType227) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  write_pcap(path, mixed_frames());
  const std::vector<uint8_t> bytes = test::read_bytes(path);
  ASSERT_GE(bytes.size(), 24u);
  // Little-endian host: the ns magic 0xa1b23c4d as written by libpcap, link type at offset 20.
  EXPECT_EQ(hex(std::span(bytes).first(4)), "4d3cb2a1");
  EXPECT_EQ(bytes[20] | (bytes[21] << 8), 227);
  const test::CommandResult info =
      test::run_command("/usr/bin/capinfos -t -E -i -c " + path, scratch);
  ASSERT_EQ(info.exit_code, 0) << info.err;
  EXPECT_NE(info.out.find("SocketCAN"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("nanosecond pcap"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("Number of packets:   6"), std::string::npos) << info.out;
}

TEST(CapturePcap, SecondsAreRoundedToTheNearestNanosecond) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  const std::string path = scratch.file("sec.pcap");
  {
    CanPcapWriter writer(path);
    writer.write_sec(12.5, make_frame(0x10, {1}));
    writer.write_sec(0.000000002, make_frame(0x11, {2}));
  }
  const auto rows = test::tshark_fields(scratch, path, {"frame.time_epoch"});
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[0][0], "12.500000000");
  EXPECT_EQ(rows[1][0], "0.000000002");
}

/// A POSE_RESPONSE (136 bytes) over classic ISO-TP and a larger message over CAN FD, each with
/// the receiver's flow control on the reply id.
TEST(CapturePcap, TsharkReassemblesHandBuiltIsoTpMessages) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  protocol::PoseResponse response;
  response.t_k = common::Stamp::from_ns(5'000'000'000);
  response.t_prev = common::Stamp::from_ns(4'900'000'000);
  response.T_prev_k.translation() << 0.1, -0.2, 0.3;
  const std::vector<uint8_t> classic_message = encoded(response, 3, 42);
  std::vector<uint8_t> fd_message;
  for (int i = 0; i < 300; ++i) fd_message.push_back(static_cast<uint8_t>(i * 7));

  for (const bool fd : {false, true}) {
    SCOPED_TRACE(fd ? "CAN FD, extended ids" : "classic CAN, 11-bit ids");
    const std::vector<uint8_t>& message = fd ? fd_message : classic_message;
    const uint32_t tx = fd ? 0x18DA00F1 : 0x7E0, rx = fd ? 0x18DAF100 : 0x7E8;
    std::vector<CanFrame> frames = test::isotp_frames(message, tx, fd, fd);
    frames.insert(frames.begin() + 1, test::flow_control_frame(rx, fd, fd));
    const std::string path = scratch.file(fd ? "isotp-fd.pcap" : "isotp.pcap");
    {
      CanPcapWriter writer(path);
      for (std::size_t i = 0; i < frames.size(); ++i) writer.write_ns(kT0Ns + 1000 * i, frames[i]);
    }
    const std::string ids = std::string(test::kTsharkPlainCan) +
                            (fd ? " -o iso15765.can.extended_ids:0x18DA00F1,0x18DAF100"
                                : " -o iso15765.can.ids:0x7E0,0x7E8");
    const auto rows = test::tshark_fields(scratch, path,
                                          {"iso15765.message_type", "iso15765.sequence_number",
                                           "iso15765.reassembled.length", "data.data"},
                                          ids);
    ASSERT_EQ(rows.size(), frames.size());
    EXPECT_EQ(rows[0][0], "0x01");  // FF
    EXPECT_EQ(rows[1][0], "0x03");  // FC
    for (std::size_t i = 2; i < rows.size(); ++i) {
      EXPECT_EQ(rows[i][0], "0x02");  // CF
      char sn[8];
      std::snprintf(sn, sizeof(sn), "0x%02zx", (i - 1) % 16);
      EXPECT_EQ(rows[i][1], sn);
    }
    EXPECT_EQ(rows.back()[2], std::to_string(message.size()));
    EXPECT_EQ(rows.back()[3], hex(message));
  }
}

TEST(CaptureCandump, LinesFollowTheCandumpLogFormat) {
  EXPECT_EQ(CandumpWriter::format_line(1'700'000'000'123'456'999,
                                       make_frame(0x123, {0xDE, 0xAD, 0xBE, 0xEF}), "vcan0"),
            "(1700000000.123456) vcan0 123#DEADBEEF");
  EXPECT_EQ(CandumpWriter::format_line(5'000, make_frame(0xABC, {1, 2}, true, true, true), "can1"),
            "(0000000000.000005) can1 00000ABC##10102");
  EXPECT_EQ(CandumpWriter::format_line(0, make_frame(0x7, {}, false, true, false), "can0"),
            "(0000000000.000000) can0 007##0");
}

TEST(CaptureCandump, PythonCanReadsIdsDataFdFlagsAndTimesBack) {
  ScratchDir scratch;
  if (!test::python_can_present(scratch)) {
    GTEST_SKIP() << test::kPython << " with python-can is missing (apt-get install python3-can)";
  }
  const std::string path = scratch.file("can.log");
  const std::vector<TimedFrame> frames = mixed_frames();
  {
    CandumpWriter writer(path, {.interface_name = "vcan0"});
    for (const TimedFrame& f : frames) writer.write_ns(f.t_ns, f.frame);
  }
  const std::string script = scratch.file("read.py");
  {
    std::ofstream out(script);
    out << "import sys, can\n"
           "for m in can.io.CanutilsLogReader(sys.argv[1]):\n"
           "    print('%.6f %d %d %d %d %s %s' % (m.timestamp, m.arbitration_id, "
           "m.is_extended_id,\n"
           "          m.is_fd, m.bitrate_switch, m.channel, bytes(m.data).hex() or '-'))\n";
  }
  const test::CommandResult result =
      test::run_command(std::string(test::kPython) + " " + script + " " + path, scratch);
  ASSERT_EQ(result.exit_code, 0) << result.err;
  std::istringstream lines(result.out);
  for (const TimedFrame& f : frames) {
    std::string t, id, ext, fd, brs, channel, data;
    ASSERT_TRUE(lines >> t >> id >> ext >> fd >> brs >> channel >> data);
    const int64_t us = f.t_ns / 1000;  // candump's resolution: truncated to us
    char expected_t[32];
    std::snprintf(expected_t, sizeof(expected_t), "%lld.%06lld",
                  static_cast<long long>(us / 1'000'000), static_cast<long long>(us % 1'000'000));
    EXPECT_EQ(t, expected_t);
    EXPECT_EQ(id, std::to_string(f.frame.id));
    EXPECT_EQ(ext, f.frame.extended ? "1" : "0");
    EXPECT_EQ(fd, f.frame.fd ? "1" : "0");
    EXPECT_EQ(brs, f.frame.brs ? "1" : "0");
    EXPECT_EQ(channel, "vcan0");
    EXPECT_EQ(data, f.frame.len == 0 ? "-" : hex(f.frame.payload()));
  }
  std::string extra;
  EXPECT_FALSE(lines >> extra) << "more messages than written: " << extra;
}

struct PcapngFixture {
  std::vector<PcapngRecord> expected;
};

/// UART, SPI and CAN interfaces in one pcapng, with comments on some packets.
PcapngFixture write_mixed_pcapng(const std::string& path) {
  PcapngWriter writer(path);
  const uint32_t uart = writer.add_interface(kLinkTypeUart, "uart0");
  const uint32_t spi = writer.add_interface(kLinkTypeSpi, "spi0");
  const uint32_t can = writer.add_interface(kLinkTypeCanSocketcan, "can0");
  PcapngFixture fixture;
  auto add = [&](uint32_t iface, uint16_t link_type, int64_t t_ns, std::vector<uint8_t> bytes,
                 std::string comment) {
    writer.write_packet(iface, t_ns, bytes, comment);
    fixture.expected.push_back({iface, link_type, t_ns, std::move(bytes), std::move(comment)});
  };
  LinkCapturePacket uart_packet{CaptureLinkKind::kUart,
                                CaptureDirection::kCoprocessorToHost,
                                kCaptureFlagCrcOk,
                                test::reference_uart_frame(encoded(protocol::Heartbeat{}, 1, 0)),
                                {}};
  add(uart, kLinkTypeUart, kT0Ns, encode_link_packet(uart_packet), "first heartbeat");
  LinkCapturePacket spi_packet{CaptureLinkKind::kSpi,
                               CaptureDirection::kHostToCoprocessor,
                               0,
                               {1, 2, 3, 4, 5},
                               {0xA0, 0xA1, 0xA2, 0xA3, 0xA4}};
  add(spi, kLinkTypeSpi, kT0Ns + 7, encode_link_packet(spi_packet), "");
  add(can, kLinkTypeCanSocketcan, kT0Ns + 1'000'000'000, {0, 0, 1, 0x23, 1, 0, 0, 0, 0x55}, "");
  add(uart, kLinkTypeUart, kT0Ns + 2'000'000'003, {1, 2, 3}, std::string(300, 'x'));
  writer.close();
  return fixture;
}

TEST(CapturePcapng, TsharkReadsInterfacesLinkTypesTimesBytesAndComments) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  const std::string path = scratch.file("links.pcapng");
  const PcapngFixture fixture = write_mixed_pcapng(path);
  // -T fields has no raw-bytes field; the hex dump (-x) is read from JSON output instead.
  const auto rows =
      test::tshark_fields(scratch, path,
                          {"frame.interface_id", "frame.interface_name", "frame.time_epoch",
                           "frame.len", "frame.cap_len", "frame.comment"});
  ASSERT_EQ(rows.size(), fixture.expected.size());
  const char* names[] = {"uart0", "spi0", "can0"};
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const PcapngRecord& e = fixture.expected[i];
    SCOPED_TRACE("packet " + std::to_string(i));
    EXPECT_EQ(rows[i][0], std::to_string(e.interface_id));
    EXPECT_EQ(rows[i][1], names[e.interface_id]);
    EXPECT_EQ(rows[i][2], epoch_ns_text(e.t_ns));
    EXPECT_EQ(rows[i][3], std::to_string(e.bytes.size()));
    EXPECT_EQ(rows[i][4], std::to_string(e.bytes.size()));
    EXPECT_EQ(rows[i][5], e.comment);
  }
  // The bytes: tshark's JSON with -x carries each frame's raw hex as "frame_raw": ["<hex>", ...].
  const std::string config = scratch.file("wireshark-config");
  const test::CommandResult json = test::run_command(
      "WIRESHARK_CONFIG_DIR=" + config + " " + test::kTshark + " -r " + path + " -T json -x",
      scratch);
  ASSERT_EQ(json.exit_code, 0) << json.err;
  std::size_t at = 0;
  for (const PcapngRecord& e : fixture.expected) {
    at = json.out.find("\"frame_raw\"", at);
    ASSERT_NE(at, std::string::npos);
    const std::size_t quote = json.out.find('"', json.out.find('[', at)) + 1;
    EXPECT_EQ(json.out.substr(quote, json.out.find('"', quote) - quote), hex(e.bytes));
    at = quote;
  }
  const test::CommandResult info = test::run_command("/usr/bin/capinfos " + path, scratch);
  ASSERT_EQ(info.exit_code, 0) << info.err;
  EXPECT_NE(info.out.find("Number of interfaces in file: 3"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("USER 0"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("USER 1"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("SocketCAN"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("Time precision = nanoseconds (9)"), std::string::npos) << info.out;
}

TEST(CaptureReaders, CanPcapRoundTripsTheWriter) {
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  const std::vector<TimedFrame> frames = mixed_frames();
  write_pcap(path, frames);
  const std::vector<CanCaptureRecord> records = read_can_pcap(path);
  ASSERT_EQ(records.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(records[i].t_ns, frames[i].t_ns);
    EXPECT_EQ(records[i].frame, frames[i].frame) << i;
  }
}

TEST(CaptureReaders, PcapngRoundTripsTheWriterAndPseudoHeaders) {
  ScratchDir scratch;
  const std::string path = scratch.file("links.pcapng");
  const PcapngFixture fixture = write_mixed_pcapng(path);
  const std::vector<PcapngRecord> records = read_pcapng(path);
  ASSERT_EQ(records.size(), fixture.expected.size());
  for (std::size_t i = 0; i < records.size(); ++i) {
    const PcapngRecord& e = fixture.expected[i];
    EXPECT_EQ(records[i].interface_id, e.interface_id);
    EXPECT_EQ(records[i].link_type, e.link_type);
    EXPECT_EQ(records[i].t_ns, e.t_ns);
    EXPECT_EQ(records[i].bytes, e.bytes);
    EXPECT_EQ(records[i].comment, e.comment);
  }
  const LinkCapturePacket spi = decode_link_packet(records[1].bytes);
  EXPECT_EQ(spi.kind, CaptureLinkKind::kSpi);
  EXPECT_EQ(spi.direction, CaptureDirection::kHostToCoprocessor);
  EXPECT_EQ(spi.wire, (std::vector<uint8_t>{1, 2, 3, 4, 5}));
  EXPECT_EQ(spi.miso, (std::vector<uint8_t>{0xA0, 0xA1, 0xA2, 0xA3, 0xA4}));
  // The pseudo-header bytes as docs/captures.md lays them out.
  EXPECT_EQ(hex(std::span(records[1].bytes).first(8)), "0102010000000005");
}

/// Readers against files another writer produced: editcap's pcapng (from our pcap) and its
/// microsecond pcap.
TEST(CaptureReaders, ReadFilesEditcapWrote) {
  QLIO_SKIP_WITHOUT_TSHARK("the oracle of this test");
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  const std::vector<TimedFrame> frames = mixed_frames();
  write_pcap(path, frames);
  const std::string ng = scratch.file("can.pcapng"), us = scratch.file("can-us.pcap");
  ASSERT_EQ(test::run_command("/usr/bin/editcap -F pcapng " + path + " " + ng, scratch).exit_code,
            0);
  ASSERT_EQ(test::run_command("/usr/bin/editcap -F pcap " + path + " " + us, scratch).exit_code, 0);

  const std::vector<PcapngRecord> records = read_pcapng(ng);
  const std::vector<CanCaptureRecord> us_records = read_can_pcap(us);
  const std::vector<CanCaptureRecord> ng_via_libpcap = read_can_pcap(ng);
  ASSERT_EQ(records.size(), frames.size());
  ASSERT_EQ(us_records.size(), frames.size());
  ASSERT_EQ(ng_via_libpcap.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const CanFrame& f = frames[i].frame;
    EXPECT_EQ(records[i].link_type, kLinkTypeCanSocketcan);
    EXPECT_EQ(records[i].t_ns, frames[i].t_ns);
    ASSERT_EQ(records[i].bytes.size(), f.fd ? 72u : 16u);
    EXPECT_EQ(records[i].bytes[4], f.len);
    EXPECT_EQ(hex(std::span(records[i].bytes).subspan(8, f.len)), hex(f.payload()));
    EXPECT_EQ(us_records[i].t_ns, frames[i].t_ns / 1000 * 1000);
    EXPECT_EQ(us_records[i].frame, f);
    EXPECT_EQ(ng_via_libpcap[i].frame, f);
  }
}

void expect_error(const std::function<void()>& action, const std::string& needle) {
  try {
    action();
    ADD_FAILURE() << "no CaptureError; expected one containing '" << needle << "'";
  } catch (const CaptureError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(CaptureReaders, RejectCorruptOrTruncatedCanPcap) {
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  write_pcap(path, mixed_frames());
  const std::vector<uint8_t> good = test::read_bytes(path);
  const std::string bad = scratch.file("bad.pcap");
  // Cut inside the second packet's data (24 file + 16 record + 16 packet + 16 record + 3).
  test::write_bytes(bad, std::span(good).first(24 + 32 + 16 + 3));
  expect_error([&] { read_can_pcap(bad); }, "truncated");
  // First packet's CAN length byte (offset 24 + 16 + 4) beyond its 8 data bytes.
  std::vector<uint8_t> long_len = good;
  long_len[44] = 9;
  test::write_bytes(bad, long_len);
  expect_error([&] { read_can_pcap(bad); }, "packet 0: CAN length 9 exceeds the 8 captured");
  // RTR flag on the first packet.
  std::vector<uint8_t> rtr = good;
  rtr[40] |= 0x40;
  test::write_bytes(bad, rtr);
  expect_error([&] { read_can_pcap(bad); }, "packet 0: RTR frame");
  // A packet shorter than the SocketCAN header: caplen = len = 5.
  std::vector<uint8_t> short_packet(good.begin(), good.begin() + 24 + 16 + 5);
  short_packet[32] = short_packet[36] = 5;
  test::write_bytes(bad, short_packet);
  expect_error([&] { read_can_pcap(bad); }, "shorter than the 8-byte SocketCAN header");
  // Another link type, and no file at all.
  const std::string ng = scratch.file("uart.pcapng");
  {
    PcapngWriter writer(ng);
    writer.write_packet(writer.add_interface(kLinkTypeUart, "uart0"), 0, std::vector<uint8_t>{1});
  }
  expect_error([&] { read_can_pcap(ng); }, "link type 147, expected 227");
  expect_error([&] { read_can_pcap(scratch.file("missing.pcap")); }, "missing.pcap");
}

void put_u32_le_at(std::vector<uint8_t>& bytes, std::size_t at, uint32_t value) {
  for (int i = 0; i < 4; ++i) bytes[at + i] = static_cast<uint8_t>(value >> (8 * i));
}

TEST(CaptureReaders, RejectCorruptOrTruncatedPcapng) {
  ScratchDir scratch;
  const std::string path = scratch.file("links.pcapng");
  write_mixed_pcapng(path);
  const std::vector<uint8_t> good = test::read_bytes(path);
  // Block boundaries: walk the (trusted, our own) lengths.
  std::vector<std::size_t> boundaries = {0};
  while (boundaries.back() < good.size()) {
    const std::size_t at = boundaries.back();
    boundaries.push_back(at + (good[at + 4] | (good[at + 5] << 8) | (good[at + 6] << 16)));
  }
  ASSERT_EQ(boundaries.back(), good.size());
  ASSERT_EQ(boundaries.size(), 1u + 1 + 3 + 4);  // SHB, 3 IDBs, 4 EPBs
  // Every cut inside a block is rejected; a cut at a boundary is a shorter valid file.
  for (std::size_t cut = 0; cut < good.size(); ++cut) {
    const bool at_boundary =
        std::find(boundaries.begin(), boundaries.end(), cut) != boundaries.end();
    if (at_boundary && cut != 0) {
      EXPECT_NO_THROW(parse_pcapng(std::span(good).first(cut))) << cut;
    } else {
      EXPECT_THROW(parse_pcapng(std::span(good).first(cut)), CaptureError) << cut;
    }
  }
  const std::size_t epb = boundaries[4];  // first Enhanced Packet Block
  std::vector<uint8_t> bad = good;
  put_u32_le_at(bad, epb + 4, 0x7FFFFFF0);
  expect_error([&] { parse_pcapng(bad); }, "block length 2147483632 invalid");
  bad = good;
  put_u32_le_at(bad, boundaries[5] - 4, 8);
  expect_error([&] { parse_pcapng(bad); }, "trailing block length 8 differs");
  bad = good;
  put_u32_le_at(bad, epb + 20, 100000);  // captured length
  expect_error([&] { parse_pcapng(bad); }, "captured length 100000 exceeds");
  bad = good;
  put_u32_le_at(bad, epb + 8, 9);  // interface id
  expect_error([&] { parse_pcapng(bad); }, "packet on interface 9, but 3 interfaces");
  bad = good;
  bad[8] = 0x11;  // byte-order magic
  expect_error([&] { parse_pcapng(bad); }, "bad byte-order magic");
  bad = good;
  // The comment option's length (after the 28 bytes of EPB header and the padded packet).
  const std::size_t packet_bytes = good[epb + 20] | (good[epb + 21] << 8);
  const std::size_t option = epb + 28 + (packet_bytes + 3) / 4 * 4;
  bad[option + 2] = 0xF0;
  expect_error([&] { parse_pcapng(bad); }, "overruns the block");
  expect_error([&] { parse_pcapng(std::span(good).subspan(boundaries[1])); },
               "no Section Header Block");
  expect_error([&] { read_pcapng(scratch.file("missing.pcapng")); }, "cannot open");
}

TEST(CaptureReaders, LinkPseudoHeaderRejectsInconsistentPackets) {
  const LinkCapturePacket uart{CaptureLinkKind::kUart,
                               CaptureDirection::kHostToCoprocessor,
                               kCaptureFlagCrcOk | kCaptureFlagAltered,
                               {9, 8, 7, 0},
                               {}};
  std::vector<uint8_t> bytes = encode_link_packet(uart);
  EXPECT_EQ(hex(bytes),
            "0101010300000004090807"
            "00");
  EXPECT_EQ(decode_link_packet(bytes), uart);
  bytes.pop_back();
  expect_error([&] { decode_link_packet(bytes); }, "length 4 x 1 does not match the 3 bytes");
  bytes = encode_link_packet(uart);
  bytes[0] = 2;
  expect_error([&] { decode_link_packet(bytes); }, "unknown pseudo-header version 2");
  bytes[0] = 1;
  bytes[1] = 7;
  expect_error([&] { decode_link_packet(bytes); }, "unknown link kind 7");
  expect_error([&] { decode_link_packet(std::span(bytes).first(5)); }, "shorter than the 8-byte");
  LinkCapturePacket spi{
      CaptureLinkKind::kSpi, CaptureDirection::kCoprocessorToHost, 0, {1, 2}, {3}};
  expect_error([&] { encode_link_packet(spi); }, "MOSI 2 bytes, MISO 1 bytes");
}

TEST(CaptureWriters, ReportUnwritablePathsInvalidFramesAndTimes) {
  ScratchDir scratch;
  const std::string nowhere = scratch.file("no-such-dir/x");
  expect_error([&] { CanPcapWriter writer(nowhere + ".pcap"); }, "cannot open '" + nowhere);
  expect_error([&] { CandumpWriter writer(nowhere + ".log"); }, "cannot open '" + nowhere);
  expect_error([&] { PcapngWriter writer(nowhere + ".pcapng"); }, "cannot open '" + nowhere);
  CanPcapWriter writer(scratch.file("ok.pcap"));
  expect_error([&] { writer.write_ns(0, make_frame(0x800, {})); }, "invalid CAN frame (id 0x800");
  expect_error([&] { writer.write_ns(-1, make_frame(0x1, {})); }, "time -1 ns outside");
  expect_error([&] { writer.write_sec(std::nan(""), make_frame(0x1, {})); }, "not representable");
  PcapngWriter ng(scratch.file("ok.pcapng"));
  expect_error([&] { ng.write_packet(0, 0, std::vector<uint8_t>{1}); },
               "packet on interface 0, but only 0 interfaces added");
}

}  // namespace
}  // namespace qlio::link
