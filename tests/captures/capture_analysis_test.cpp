// The capture analyzer on captures written by link/capture.hpp carrying messages encoded by
// protocol::encode and sent by the project's senders: the oracle is what the test put in (the
// messages, their scan ids, keys and member counts, the frames and their times), and for the
// counts the peer tools (tshark, python-can).

#include "captures/capture_analysis.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <numeric>
#include <random>
#include <sstream>

#include "captures/capture_report.hpp"
#include "tests/captures/capture_test_support.hpp"
#include "tests/link/capture_test_util.hpp"

namespace qlio::captures {
namespace {

using link::test::ScratchDir;
using test::SentMessage;
using test::TimedFrame;

constexpr int64_t kT0Ns = 1'700'000'000'000'000'000;
constexpr int64_t kGapNs = 2'000'000;  // 2 ms before each message

AnalysisConfig config_for(const std::string& spec) {
  AnalysisConfig c;
  c.link = sim_link::parse_link_spec(spec);
  return c;
}

void write_pcap(const std::string& path, const std::vector<TimedFrame>& frames) {
  link::CanPcapWriter writer(path);
  for (const TimedFrame& f : frames) writer.write_ns(f.t_end_ns, f.frame);
}

/// The analysis reproduces the conversation: every message, in order, with its header and
/// measurement content; per-scan sums equal the sums of the messages put in.
void expect_conversation(const CaptureAnalysis& a, const std::vector<SentMessage>& sent) {
  EXPECT_EQ(a.problems.total(), 0u) << ::testing::PrintToString(a.problems.notes);
  ASSERT_EQ(a.messages.size(), sent.size());
  // Per direction the order is the sender's.
  for (Direction d : {Direction::kCoprocessorToHost, Direction::kHostToCoprocessor}) {
    std::vector<const SentMessage*> s;
    std::vector<const MessageRecord*> r;
    for (const auto& m : sent)
      if (m.direction == d) s.push_back(&m);
    for (const auto& m : a.messages)
      if (m.direction == d) r.push_back(&m);
    ASSERT_EQ(s.size(), r.size());
    for (std::size_t i = 0; i < s.size(); ++i) {
      EXPECT_TRUE(r[i]->decoded) << r[i]->error;
      EXPECT_EQ(r[i]->type, s[i]->type);
      EXPECT_EQ(r[i]->seq, s[i]->seq);
      EXPECT_EQ(r[i]->scan_id, s[i]->scan_id);
      EXPECT_EQ(r[i]->bytes, s[i]->bytes.size());
      EXPECT_EQ(r[i]->payload_bits, 8 * s[i]->bytes.size());
      EXPECT_EQ(r[i]->measurements, s[i]->measurements);
      ASSERT_EQ(r[i]->buckets.size(), s[i]->buckets.size());
      for (std::size_t g = 0; g < s[i]->buckets.size(); ++g) {
        EXPECT_EQ(r[i]->buckets[g].key, s[i]->buckets[g].key);
        EXPECT_EQ(r[i]->buckets[g].measurements, s[i]->buckets[g].measurements);
      }
    }
  }
  ASSERT_TRUE(a.handshake_params.has_value());
  EXPECT_EQ(*a.handshake_params, test::test_params());
  // Scans 1..3 (scan id 0 is "no scan").
  ASSERT_EQ(a.scans.size(), 3u);
  uint64_t total_bytes = 0, total_measurements = 0;
  std::map<uint32_t, BucketCount> keys;
  for (const auto& m : sent) {
    total_bytes += m.bytes.size();
    total_measurements += m.measurements;
    for (const auto& b : m.buckets) {
      keys[b.key].key = b.key;
      keys[b.key].measurements += b.measurements;
      keys[b.key].groups += 1;
    }
  }
  for (const ScanStats& s : a.scans) {
    uint64_t bytes = 0, measurements = 0, messages = 0;
    for (const auto& m : sent) {
      if (m.scan_id != s.scan_id) continue;
      bytes += m.bytes.size();
      measurements += m.measurements;
      ++messages;
    }
    EXPECT_EQ(s.traffic.messages, messages);
    EXPECT_EQ(s.traffic.message_bytes, bytes);
    EXPECT_EQ(s.traffic.payload_bits, 8 * bytes);
    EXPECT_EQ(s.traffic.measurements, measurements);
    EXPECT_EQ(s.traffic.wire_bits, s.traffic.payload_bits + s.traffic.overhead_bits);
    EXPECT_GT(s.traffic.overhead_bits, 0u);
    EXPECT_NEAR(s.bits_per_measurement,
                static_cast<double>(s.traffic.wire_bits) / static_cast<double>(measurements), 1e-9);
    EXPECT_EQ(s.per_type.size(), 4u);
  }
  EXPECT_EQ(a.totals.messages, sent.size());
  EXPECT_EQ(a.totals.message_bytes, total_bytes);
  EXPECT_EQ(a.totals.payload_bits, 8 * total_bytes);
  EXPECT_EQ(a.totals.measurements, total_measurements);
  EXPECT_EQ(a.totals.wire_bits, a.totals.payload_bits + a.totals.overhead_bits);
  ASSERT_EQ(a.buckets.size(), keys.size());
  for (const BucketCount& b : a.buckets) {
    EXPECT_EQ(b.measurements, keys[b.key].measurements) << "key " << b.key;
    EXPECT_EQ(b.groups, keys[b.key].groups) << "key " << b.key;
  }
}

/// The CAN-level oracle: frames, data bytes, flow-control frames and on-wire bits of the frames
/// written, per direction.
void expect_can_totals(const CaptureAnalysis& a, const std::vector<TimedFrame>& frames,
                       const sim_link::LinkConfig& link) {
  uint64_t bytes = 0, fc = 0, bits = 0, cop_frames = 0, cop_bytes = 0;
  for (const TimedFrame& f : frames) {
    bytes += f.frame.len;
    fc += f.flow_control;
    bits += f.frame.fd ? sim_link::can_fd_frame_bits(f.frame.len, false, link.stuffing).total_bits()
                       : sim_link::can_frame_bits_exact(f.frame.id, false, f.frame.payload());
    if (f.frame.id == 0x7E0) {
      ++cop_frames;
      cop_bytes += f.frame.len;
    }
  }
  EXPECT_EQ(a.totals.frames, frames.size());
  EXPECT_EQ(a.totals.payload_bytes, bytes);
  EXPECT_EQ(a.totals.fc_frames, fc);
  EXPECT_EQ(a.totals.wire_bits, bits);
  EXPECT_EQ(a.totals.frames_coprocessor_to_host, cop_frames);
  EXPECT_EQ(a.totals.payload_bytes_coprocessor_to_host, cop_bytes);
  EXPECT_EQ(a.totals.frames_host_to_coprocessor, frames.size() - cop_frames);
  EXPECT_EQ(a.totals.payload_bytes_host_to_coprocessor, bytes - cop_bytes);
  // Every frame is some message's: its data frames, or the flow control its receiver sent.
  uint64_t message_frames = 0, message_fc = 0, message_bits = 0;
  for (const MessageRecord& m : a.messages) {
    message_frames += m.frames;
    message_fc += m.fc_frames;
    message_bits += m.wire_bits;
  }
  EXPECT_EQ(message_frames + message_fc, frames.size());
  EXPECT_EQ(message_fc, fc);
  EXPECT_EQ(message_bits, bits);
}

class CanCapture : public ::testing::TestWithParam<bool> {};  // FD?

TEST_P(CanCapture, ReassemblesDecodesAndCountsEveryFrame) {
  const bool fd = GetParam();
  const std::string spec = fd ? "canfd:1M/5M" : "can:1M";
  const AnalysisConfig config = config_for(spec);
  const auto sent = test::conversation();
  const auto frames = test::can_frames(sent, fd, config.link, kT0Ns, kGapNs);
  ScratchDir scratch;
  const std::string path = scratch.file("can.pcap");
  write_pcap(path, frames);
  const CaptureInput input = read_capture(path);
  EXPECT_EQ(input.format, CaptureFormat::kPcap);
  const CaptureAnalysis a = analyze(input, config);
  EXPECT_EQ(a.link, spec);
  expect_conversation(a, sent);
  expect_can_totals(a, frames, config.link);
  // Scan 3's MEASUREMENTS needs the >4095-byte FF_DL escape.
  const auto big = std::find_if(a.messages.begin(), a.messages.end(), [](const auto& m) {
    return m.type == protocol::MessageType::kMeasurements && m.scan_id == 3;
  });
  ASSERT_NE(big, a.messages.end());
  EXPECT_GT(big->bytes, 4095u);
  EXPECT_EQ(big->fc_frames, 1u);

  // Times: the frames were put back to back after a 2 ms gap per message, timestamps at the
  // frame ends. Latency = end of STATE_UPDATE's last frame - start of POSE_REQUEST's first.
  const double t_first_start_s = static_cast<double>(frames.front().t_start_ns - kT0Ns) * 1e-9;
  EXPECT_NEAR(a.t0_s, static_cast<double>(frames.front().t_start_ns) * 1e-9, 1e-6);
  for (const ScanStats& s : a.scans) {
    int64_t request_start = -1, update_end = -1;
    for (const TimedFrame& f : frames) {
      const SentMessage& m = sent[f.message];
      if (m.scan_id != s.scan_id) continue;
      if (m.type == protocol::MessageType::kPoseRequest && request_start < 0)
        request_start = f.t_start_ns;
      if (m.type == protocol::MessageType::kStateUpdate) update_end = f.t_end_ns;
    }
    ASSERT_TRUE(s.latency_s.has_value());
    EXPECT_NEAR(*s.latency_s, static_cast<double>(update_end - request_start) * 1e-9, 2e-9);
    EXPECT_NEAR(s.t_first_s, static_cast<double>(request_start - kT0Ns) * 1e-9 - t_first_start_s,
                2e-9);
  }
  // Busy time: the frames' durations; the span from the first start to the last end.
  int64_t busy_ns = 0;
  for (const TimedFrame& f : frames) busy_ns += f.t_end_ns - f.t_start_ns;
  EXPECT_NEAR(a.totals.busy_s, static_cast<double>(busy_ns) * 1e-9, 1e-7);  // ns rounding
  const double span_s =
      static_cast<double>(frames.back().t_end_ns - frames.front().t_start_ns) * 1e-9;
  EXPECT_NEAR(a.totals.span_s, span_s, 1e-8);
  EXPECT_NEAR(a.totals.utilization, static_cast<double>(busy_ns) * 1e-9 / span_s, 1e-6);
  // The bins hold all the busy time and all the bits.
  double bin_busy = 0;
  uint64_t bin_bits = 0;
  for (const auto& b : a.utilization) {
    bin_busy += b.busy_s;
    bin_bits += b.wire_bits;
    EXPECT_LE(b.utilization, 1.0 + 1e-9);
  }
  EXPECT_NEAR(bin_busy, a.totals.busy_s, 1e-9);
  EXPECT_EQ(bin_bits, a.totals.wire_bits);
}

TEST_P(CanCapture, CandumpLogGivesTheSameAnalysisAsThePcap) {
  const bool fd = GetParam();
  const AnalysisConfig config = config_for(fd ? "canfd:1M/5M" : "can:1M");
  const auto sent = test::conversation();
  const auto frames = test::can_frames(sent, fd, config.link, kT0Ns, kGapNs);
  ScratchDir scratch;
  const std::string path = scratch.file("can.log");
  {
    link::CandumpWriter writer(path);
    for (const TimedFrame& f : frames) writer.write_ns(f.t_end_ns, f.frame);
  }
  const CaptureInput input = read_capture(path);
  EXPECT_EQ(input.format, CaptureFormat::kCandump);
  ASSERT_EQ(input.can.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(input.can[i].frame, frames[i].frame) << i;
    EXPECT_EQ(input.can[i].t_ns, frames[i].t_end_ns / 1000 * 1000) << i;  // candump: us
  }
  const CaptureAnalysis a = analyze(input, config);
  expect_conversation(a, sent);
  expect_can_totals(a, frames, config.link);
}

TEST_P(CanCapture, FrameAndByteCountsAgreeWithTshark) {
  ScratchDir scratch;
  if (!link::test::tool_present(link::test::kTshark)) {
    GTEST_SKIP() << link::test::kTshark << " is missing (apt-get install tshark)";
  }
  const bool fd = GetParam();
  const AnalysisConfig config = config_for(fd ? "canfd:1M/5M" : "can:1M");
  const auto frames = test::can_frames(test::conversation(), fd, config.link, kT0Ns, kGapNs);
  const std::string path = scratch.file("can.pcap");
  write_pcap(path, frames);
  const CaptureAnalysis a = analyze(read_capture(path), config);
  const auto rows =
      link::test::tshark_fields(scratch, path, {"can.id", "can.len"}, link::test::kTsharkPlainCan);
  uint64_t bytes = 0, cop_frames = 0;
  for (const auto& row : rows) {
    ASSERT_EQ(row.size(), 2u);
    bytes += std::stoull(row[1]);
    cop_frames += std::stoul(row[0], nullptr, 0) == 0x7E0;
  }
  EXPECT_EQ(a.totals.frames, rows.size());
  EXPECT_EQ(a.totals.payload_bytes, bytes);
  EXPECT_EQ(a.totals.frames_coprocessor_to_host, cop_frames);
}

TEST_P(CanCapture, CandumpCountsAgreeWithPythonCan) {
  ScratchDir scratch;
  if (!link::test::python_can_present(scratch)) {
    GTEST_SKIP() << link::test::kPython << " with python-can is missing (apt-get install "
                 << "python3-can)";
  }
  const bool fd = GetParam();
  const AnalysisConfig config = config_for(fd ? "canfd:1M/5M" : "can:1M");
  const auto frames = test::can_frames(test::conversation(), fd, config.link, kT0Ns, kGapNs);
  const std::string path = scratch.file("can.log");
  {
    link::CandumpWriter writer(path);
    for (const TimedFrame& f : frames) writer.write_ns(f.t_end_ns, f.frame);
  }
  const CaptureAnalysis a = analyze(read_capture(path), config);
  const std::string command =
      std::string(link::test::kPython) +
      " -c \"import sys, can\nn = b = c = fd = 0\n"
      "for m in can.io.CanutilsLogReader(sys.argv[1]):\n"
      "    n += 1; b += len(m.data); c += m.arbitration_id == 0x7E0; fd += m.is_fd\n"
      "print(n, b, c, fd)\" " +
      path;
  const auto result = link::test::run_command(command, scratch);
  ASSERT_EQ(result.exit_code, 0) << result.err;
  std::istringstream in(result.out);
  uint64_t n = 0, bytes = 0, cop = 0, fd_frames = 0;
  ASSERT_TRUE(in >> n >> bytes >> cop >> fd_frames) << result.out;
  EXPECT_EQ(a.totals.frames, n);
  EXPECT_EQ(a.totals.payload_bytes, bytes);
  EXPECT_EQ(a.totals.frames_coprocessor_to_host, cop);
  EXPECT_EQ(fd_frames, fd ? n : 0u);
}

INSTANTIATE_TEST_SUITE_P(ClassicAndFd, CanCapture, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Fd" : "Classic"; });

TEST(CanCaptureProblems, BrokenSequencesAreCountedNotFatal) {
  const AnalysisConfig config = config_for("can:500k");
  const auto sent = test::conversation();
  auto frames = test::can_frames(sent, false, config.link, kT0Ns, kGapNs);
  // Scan 2's MEASUREMENTS (multi-frame): drop its 3rd CF, so the 4th arrives out of sequence.
  std::vector<std::size_t> cf;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const auto& m = sent[frames[i].message];
    if (m.type == protocol::MessageType::kMeasurements && m.scan_id == 2 &&
        (frames[i].frame.data[0] >> 4) == 2)
      cf.push_back(i);
  }
  ASSERT_GT(cf.size(), 5u);
  const std::size_t dropped_cfs_after = cf.size() - 3;  // the CFs after the gap
  frames.erase(frames.begin() + static_cast<std::ptrdiff_t>(cf[2]));
  // A frame on another id, a stray CF, and a truncated capture (the last message's tail cut).
  // (Both before the first message: no reception is in progress.)
  TimedFrame other = frames.front(), stray = frames.front();
  other.frame.id = 0x123;
  stray.frame.data[0] = 0x21;
  frames.insert(frames.begin(), other);
  frames.insert(frames.begin(), stray);
  // Cut the capture inside scan 3's MEASUREMENTS.
  std::size_t cut = 0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const auto& m = sent[frames[i].message];
    if (m.type == protocol::MessageType::kMeasurements && m.scan_id == 3) cut = i;
  }
  frames.resize(cut - 10);
  std::vector<link::CanCaptureRecord> records;
  for (const auto& f : frames) records.push_back({f.t_end_ns, f.frame});
  CaptureInput input;
  input.can = records;
  const CaptureAnalysis a = analyze(input, config);
  EXPECT_EQ(a.totals.frames, frames.size());  // every frame is counted on the wire
  EXPECT_EQ(a.problems.frames_other_id, 1u);
  // The stray CF, the out-of-sequence CF and the scan-2 CFs after it (no reception in progress).
  EXPECT_EQ(a.problems.frames_unexpected, 1u + dropped_cfs_after);
  EXPECT_EQ(a.problems.messages_incomplete, 2u);  // scan 2's and the cut scan 3's MEASUREMENTS
  for (const auto& m : a.messages) EXPECT_TRUE(m.decoded) << m.error;
  const std::size_t expected_messages =
      static_cast<std::size_t>(std::count_if(sent.begin(), sent.end(), [](const auto& m) {
        return !(m.type == protocol::MessageType::kMeasurements && m.scan_id >= 2) &&
               !(m.scan_id == 3 && m.type == protocol::MessageType::kStateUpdate) &&
               !(m.scan_id == 0 && m.type == protocol::MessageType::kHeartbeat);
      }));
  EXPECT_EQ(a.messages.size(), expected_messages);
  EXPECT_FALSE(a.problems.notes.empty());
}

TEST(CanCaptureProblems, AnOversizeAnnouncementIsRefusedAndItsFramesSkipped) {
  AnalysisConfig config = config_for("can:1M");
  config.max_message_bytes = 1000;  // scan 3's MEASUREMENTS announces more
  const auto sent = test::conversation();
  const auto frames = test::can_frames(sent, false, config.link, kT0Ns, kGapNs);
  CaptureInput input;
  for (const auto& f : frames) input.can.push_back({f.t_end_ns, f.frame});
  const CaptureAnalysis a = analyze(input, config);
  std::size_t oversize = 0;
  for (const auto& m : sent) oversize += m.bytes.size() > 1000;
  EXPECT_EQ(a.problems.messages_oversize, oversize);
  EXPECT_EQ(a.messages.size(), sent.size() - oversize);
  EXPECT_EQ(a.totals.frames, frames.size());
}

TEST(CanCaptureProblems, RandomFramesNeverCrashAndAreAllCounted) {
  std::mt19937 rng(7);
  const AnalysisConfig config = config_for("canfd:1M/5M");
  CaptureInput input;
  const uint8_t fd_lengths[] = {0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64};
  for (int i = 0; i < 5000; ++i) {
    link::CanFrame f;
    f.id = (rng() % 2) ? 0x7E0 : 0x7E8;
    f.fd = rng() % 2;
    f.brs = f.fd && rng() % 2;
    f.len = f.fd ? fd_lengths[rng() % 11] : static_cast<uint8_t>(rng() % 9);
    for (auto& b : f.data) b = static_cast<uint8_t>(rng());
    // Mostly plausible PCIs with random lengths.
    f.data[0] = static_cast<uint8_t>((rng() % 4) << 4 | (rng() % 16));
    input.can.push_back({static_cast<int64_t>(i) * 100'000, f});
  }
  const CaptureAnalysis a = analyze(input, config);
  EXPECT_EQ(a.totals.frames, input.can.size());
  EXPECT_GT(a.problems.total(), 0u);
}

// ---- UART ----

TEST(UartCapture, DeframesChecksCrcsAndCountsWireBytes) {
  const AnalysisConfig config = config_for("uart:921600");
  const auto sent = test::conversation();
  ScratchDir scratch;
  const std::string path = scratch.file("uart.pcapng");
  uint64_t wire_bytes = 0, cop_bytes = 0, frames = 0;
  {
    link::PcapngWriter writer(path);
    const uint32_t iface = writer.add_interface(link::kLinkTypeUart, "uart");
    int64_t t = kT0Ns;
    for (std::size_t i = 0; i < sent.size(); ++i) {
      const auto wire = link::encode_uart_frame(sent[i].bytes);
      t += kGapNs + static_cast<int64_t>(wire.size()) * 10 * 1'000'000'000 / 921600;
      writer.write_packet(iface, t, test::uart_packet(sent[i]));
      wire_bytes += wire.size();
      cop_bytes += sent[i].direction == Direction::kCoprocessorToHost ? wire.size() : 0;
      ++frames;
    }
    // A frame altered on the way (CRC fails) and a packet with a broken pseudo-header.
    link::LinkCapturePacket bad;
    bad.flags = link::kCaptureFlagAltered;
    bad.wire = link::encode_uart_frame(sent[1].bytes);
    bad.wire[bad.wire.size() / 2] ^= 0x10;
    if (bad.wire[bad.wire.size() / 2] == 0) bad.wire[bad.wire.size() / 2] = 0x77;
    writer.write_packet(iface, t + kGapNs, link::encode_link_packet(bad));
    wire_bytes += bad.wire.size();
    cop_bytes += bad.wire.size();
    ++frames;
    std::vector<uint8_t> broken = link::encode_link_packet(bad);
    broken[0] = 9;  // unknown version
    writer.write_packet(iface, t + 2 * kGapNs, broken);
  }
  const CaptureInput input = read_capture(path);
  EXPECT_EQ(input.format, CaptureFormat::kPcapng);
  CaptureAnalysis a = analyze(input, config);
  EXPECT_EQ(a.problems.frames_crc_mismatch + a.problems.frames_malformed, 1u);
  EXPECT_EQ(a.problems.packets_malformed, 1u);
  EXPECT_EQ(a.totals.frames, frames);
  EXPECT_EQ(a.totals.payload_bytes, wire_bytes);
  EXPECT_EQ(a.totals.wire_bits, 10 * wire_bytes);  // 8N1
  EXPECT_EQ(a.totals.payload_bytes_coprocessor_to_host, cop_bytes);
  EXPECT_EQ(a.totals.channels, 2);
  a.problems = {};
  expect_conversation(a, sent);
}

// ---- SPI ----

class SpiCapture : public ::testing::TestWithParam<bool> {};

INSTANTIATE_TEST_SUITE_P(Master, SpiCapture, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Coprocessor" : "Host"; });

TEST_P(SpiCapture, ReassemblesSegmentsOfBothLines) {
  const bool coprocessor_masters = GetParam();
  const AnalysisConfig config = config_for("spi:10M");
  const auto sent = test::conversation();
  constexpr std::size_t kTransfer = 256;
  const auto transfers = test::spi_transfers(sent, kTransfer);
  ScratchDir scratch;
  const std::string path = scratch.file("spi.pcapng");
  uint64_t mosi_segments = 0, miso_segments = 0;
  {
    link::PcapngWriter writer(path);
    const uint32_t iface = writer.add_interface(link::kLinkTypeSpi, "spi");
    int64_t t = kT0Ns;
    for (const auto& tr : transfers) {
      writer.write_packet(iface, t, test::spi_packet(tr, coprocessor_masters));
      t += 300'000;  // a transfer (~207 us at 10 MHz) and a gap
      mosi_segments += tr.mosi_segment;
      miso_segments += tr.miso_segment;
    }
  }
  const CaptureAnalysis a = analyze(read_capture(path), config);
  CaptureAnalysis checked = a;
  checked.problems.spi_idle_lines = 0;
  expect_conversation(checked, sent);
  EXPECT_EQ(a.problems.spi_idle_lines, 2 * transfers.size() - mosi_segments - miso_segments);
  EXPECT_EQ(a.totals.frames, transfers.size());
  EXPECT_EQ(a.totals.payload_bytes, 2 * kTransfer * transfers.size());
  EXPECT_EQ(a.totals.wire_bits, 16 * kTransfer * transfers.size());
  EXPECT_EQ(a.totals.frames_host_to_coprocessor, mosi_segments);
  EXPECT_EQ(a.totals.frames_coprocessor_to_host, miso_segments);
  uint64_t message_frames = 0;
  for (const auto& m : a.messages) message_frames += m.frames;
  EXPECT_EQ(message_frames, mosi_segments + miso_segments);
  // The transfer time: cs setup + 8 x 256 / 10 MHz + cs hold per transfer.
  EXPECT_NEAR(a.totals.busy_s, static_cast<double>(transfers.size()) * (2e-6 + 2048 / 10e6), 1e-9);
}

// ---- formats and errors ----

TEST(CaptureFormat, DetectedByMagicBytes) {
  const auto bytes = [](std::initializer_list<uint8_t> b) { return std::vector<uint8_t>(b); };
  EXPECT_EQ(detect_capture_format(bytes({0xD4, 0xC3, 0xB2, 0xA1})), CaptureFormat::kPcap);
  EXPECT_EQ(detect_capture_format(bytes({0xA1, 0xB2, 0xC3, 0xD4})), CaptureFormat::kPcap);
  EXPECT_EQ(detect_capture_format(bytes({0x4D, 0x3C, 0xB2, 0xA1})), CaptureFormat::kPcap);
  EXPECT_EQ(detect_capture_format(bytes({0x0A, 0x0D, 0x0D, 0x0A})), CaptureFormat::kPcapng);
  const std::string line = "(1700000000.000001) can0 123#00";
  EXPECT_EQ(detect_capture_format({reinterpret_cast<const uint8_t*>(line.data()), line.size()}),
            CaptureFormat::kCandump);
  try {
    detect_capture_format(bytes({'G', 'I', 'F', '8'}));
    FAIL() << "no error";
  } catch (const link::CaptureError& e) {
    EXPECT_NE(std::string(e.what()).find("unknown capture format (first bytes 47494638)"),
              std::string::npos)
        << e.what();
  }
  EXPECT_THROW(detect_capture_format({}), link::CaptureError);
}

TEST(CaptureFormat, CandumpErrorsNameTheLine) {
  const auto error_of = [](const std::string& text) -> std::string {
    try {
      parse_candump(text);
    } catch (const link::CaptureError& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(error_of("(1.0) can0 123#00\n(2.0) can0 123#0\n").find("candump line 2: odd number"),
            std::string::npos);
  EXPECT_NE(error_of("(1.0) can0 123#001122334455667788").find("9 data bytes"), std::string::npos);
  EXPECT_NE(error_of("(1.0) can0 123##1" + std::string(18, 'A')).find("not a valid CAN FD"),
            std::string::npos);
  EXPECT_NE(error_of("1.0 can0 123#00").find("timestamp"), std::string::npos);
  EXPECT_NE(error_of("(1.0) can0 123#R").find("RTR"), std::string::npos);
  EXPECT_NE(error_of("(1.0) can0 12345#00").find("3 (11-bit) or 8"), std::string::npos);
  const auto records = parse_candump("\n(0000000001.500000) vcan0 00000ABC##3 0102\n");
  ASSERT_EQ(records.size(), 1u);  // " 0102" after the data: ignored as candump -L's extra field
  EXPECT_EQ(records[0].t_ns, 1'500'000'000);
  EXPECT_TRUE(records[0].frame.extended);
  EXPECT_TRUE(records[0].frame.fd);
  EXPECT_TRUE(records[0].frame.brs);
  EXPECT_EQ(records[0].frame.len, 0);
}

TEST(CaptureFormat, TruncatedFilesAndMismatchedLinksAreClearErrors) {
  ScratchDir scratch;
  const auto frames = test::can_frames(test::conversation(), false,
                                       sim_link::parse_link_spec("can:1M"), kT0Ns, kGapNs);
  const std::string path = scratch.file("can.pcap");
  write_pcap(path, frames);
  auto bytes = link::test::read_bytes(path);
  bytes.resize(bytes.size() - 5);
  const std::string cut = scratch.file("cut.pcap");
  link::test::write_bytes(cut, bytes);
  // A pcap cut inside its last packet (an emulator killed mid-write): read up to the cut.
  const CaptureInput cut_input = read_capture(cut);
  ASSERT_EQ(cut_input.read_problems.size(), 1u);
  EXPECT_NE(cut_input.read_problems[0].find("truncated"), std::string::npos)
      << cut_input.read_problems[0];
  EXPECT_EQ(cut_input.can.size(), frames.size() - 1);
  const CaptureAnalysis cut_analysis = analyze(cut_input, config_for("can:1M"));
  EXPECT_EQ(cut_analysis.problems.packets_malformed, 1u);
  EXPECT_EQ(cut_analysis.totals.frames, frames.size() - 1);
  // A candump log with a broken line: the line is skipped and named.
  const std::string log = scratch.file("bad.log");
  {
    link::CandumpWriter writer(log);
    for (const TimedFrame& f : frames) writer.write_ns(f.t_end_ns, f.frame);
  }
  std::string text = link::test::read_text(log);
  text.insert(text.find('\n') + 1, "(1700000000.000000) can0 7E0#ABC\n");
  link::test::write_bytes(log, {reinterpret_cast<const uint8_t*>(text.data()), text.size()});
  const CaptureInput log_input = read_capture(log);
  ASSERT_EQ(log_input.read_problems.size(), 1u);
  EXPECT_NE(log_input.read_problems[0].find("candump line 2: odd number"), std::string::npos)
      << log_input.read_problems[0];
  EXPECT_EQ(log_input.can.size(), frames.size());
  EXPECT_THROW(read_capture(scratch.file("missing.pcap")), link::CaptureError);
  try {
    analyze(read_capture(path), config_for("uart:921600"));
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("holds CAN frames but the link is uart:921600"),
              std::string::npos)
        << e.what();
  }
}

// ---- comparison and views ----

TEST(CaptureCompare, MatchesScansAndDiffersByTheLinksOverhead) {
  const auto sent = test::conversation();
  const AnalysisConfig classic = config_for("can:1M"), fd = config_for("canfd:1M/5M");
  CaptureInput a_in, b_in;
  for (const auto& f : test::can_frames(sent, false, classic.link, kT0Ns, kGapNs))
    a_in.can.push_back({f.t_end_ns, f.frame});
  for (const auto& f : test::can_frames(sent, true, fd.link, kT0Ns, kGapNs))
    b_in.can.push_back({f.t_end_ns, f.frame});
  const CaptureAnalysis a = analyze(a_in, classic), b = analyze(b_in, fd);
  const CaptureComparison c = compare(a, b);
  ASSERT_EQ(c.scans.size(), 3u);
  EXPECT_EQ(c.scans_only_a, 0u);
  EXPECT_EQ(c.scans_only_b, 0u);
  for (std::size_t i = 0; i < 3; ++i) {
    const ScanComparison& s = c.scans[i];
    EXPECT_EQ(s.scan_id, i + 1);
    // Same messages: same payload; the link changes only the overhead.
    EXPECT_EQ(s.a.traffic.payload_bits, s.b.traffic.payload_bits);
    EXPECT_DOUBLE_EQ(s.wire_bits_diff, static_cast<double>(b.scans[i].traffic.wire_bits) -
                                           static_cast<double>(a.scans[i].traffic.wire_bits));
    ASSERT_TRUE(s.latency_diff_s.has_value());
    EXPECT_DOUBLE_EQ(*s.latency_diff_s, *b.scans[i].latency_s - *a.scans[i].latency_s);
  }
  // 64-byte FD frames carry a multi-frame message with fewer header bits than 8-byte frames.
  EXPECT_LT(c.scans[2].b.traffic.overhead_bits, c.scans[2].a.traffic.overhead_bits);
  const nlohmann::json j = to_json(c);
  EXPECT_EQ(j["scans"].size(), 3u);
  EXPECT_EQ(j["link_b"], "canfd:1M/5M");
  EXPECT_NE(format_comparison(c).find("3 scans matched"), std::string::npos);
}

TEST(CaptureReport, JsonAndCsvCarryTheTotalsAndOneRowPerScan) {
  const AnalysisConfig config = config_for("can:1M");
  CaptureInput input;
  for (const auto& f : test::can_frames(test::conversation(), false, config.link, kT0Ns, kGapNs))
    input.can.push_back({f.t_end_ns, f.frame});
  const CaptureAnalysis a = analyze(input, config);
  const nlohmann::json j = to_json(a);
  EXPECT_EQ(j["totals"]["frames"], a.totals.frames);
  EXPECT_EQ(j["totals"]["payload_bytes"], a.totals.payload_bytes);
  EXPECT_EQ(j["totals"]["wire_bits"], a.totals.wire_bits);
  EXPECT_EQ(j["scans"].size(), 3u);
  EXPECT_EQ(j["scans"][2]["wire_bits"], a.scans[2].traffic.wire_bits);
  EXPECT_EQ(j["per_type"]["MEASUREMENTS"]["measurements"], a.totals.measurements);
  EXPECT_EQ(j["handshake"]["l_p"], test::test_params().l_p);
  EXPECT_FALSE(j.contains("messages"));
  EXPECT_EQ(to_json(a, true)["messages"].size(), a.messages.size());
  const std::string csv = format_scan_csv(a);
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 4);
  EXPECT_EQ(csv.rfind("scan_id,", 0), 0u);
  EXPECT_NE(csv.find(std::to_string(a.scans[1].traffic.wire_bits)), std::string::npos);
  const std::string table = format_scan_table(a);
  EXPECT_EQ(std::count(table.begin(), table.end(), '\n'), 4);
  EXPECT_NE(format_summary(a).find("problems           0"), std::string::npos);
}

}  // namespace
}  // namespace qlio::captures
