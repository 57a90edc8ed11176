#pragma once
// The conversation the capture-analysis tests put on the links: messages encoded by
// protocol::encode with known types, scan ids, bucket keys and member counts (the oracle), and
// drivers that carry them over each link with the project's own senders (the ISO-TP engine, the
// UART framing, the SPI segmenter) into captures written by link/capture.hpp.

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "captures/capture_analysis.hpp"
#include "daemons/daemon_main.hpp"
#include "link/can_frame.hpp"
#include "link/isotp.hpp"
#include "link/spi_framing.hpp"
#include "link/uart_framing.hpp"
#include "protocol/codec.hpp"
#include "sim_link/frame_timing.hpp"

namespace qlio::captures::test {

/// Quantizer parameters that differ from the defaults: MEASUREMENTS decode only with the
/// handshake's.
inline protocol::QuantizerParams test_params() {
  protocol::QuantizerParams p;
  p.l_p = 9;
  p.l_n = 2;
  p.l_z = 3;
  return p;
}

struct SentMessage {
  Direction direction = Direction::kCoprocessorToHost;
  protocol::MessageType type = protocol::MessageType::kHeartbeat;
  uint32_t scan_id = 0;
  uint16_t seq = 0;
  std::vector<uint8_t> bytes;
  std::size_t measurements = 0;
  std::vector<BucketCount> buckets;  ///< key, members, 1
};

/// Members of group g (key keys[g]) of scan s: sizes chosen so that one scan's MEASUREMENTS
/// exceeds 4095 bytes (the FF_DL escape on CAN).
inline protocol::Measurements make_measurements(uint32_t scan, std::vector<uint32_t> keys,
                                                std::vector<std::size_t> members) {
  protocol::Measurements m;
  m.t_k = common::Stamp::from_ns(1'000'000 * scan);
  for (std::size_t g = 0; g < keys.size(); ++g) {
    protocol::MeasurementGroup group;
    group.key = keys[g];
    for (std::size_t i = 0; i < members[g]; ++i) {
      protocol::QuantizedMember member;
      member.z_code = static_cast<uint32_t>((i + g) % 8);
      member.p_code[0] = static_cast<uint32_t>((i * 7) % 512);
      member.p_code[1] = static_cast<uint32_t>((i * 13 + g) % 512);
      member.p_code[2] = static_cast<uint32_t>((i * 29 + scan) % 512);
      group.members.push_back(member);
    }
    m.groups.push_back(std::move(group));
  }
  return m;
}

/// HANDSHAKE, then per scan 1..3: POSE_REQUEST, POSE_RESPONSE, MEASUREMENTS, STATE_UPDATE, and a
/// HEARTBEAT. Scan 3's MEASUREMENTS is above 4095 bytes.
inline std::vector<SentMessage> conversation() {
  const protocol::QuantizerParams params = test_params();
  std::vector<SentMessage> out;
  uint16_t cop_seq = 0, host_seq = 0;
  auto add = [&](Direction d, protocol::Body body, uint32_t scan) {
    SentMessage s;
    s.direction = d;
    s.type = protocol::type_of(body);
    s.scan_id = scan;
    s.seq = d == Direction::kCoprocessorToHost ? cop_seq++ : host_seq++;
    if (const auto* m = std::get_if<protocol::Measurements>(&body)) {
      s.measurements = protocol::measurement_count(*m);
      for (const auto& g : m->groups) s.buckets.push_back({g.key, g.members.size(), 1});
    }
    s.bytes = protocol::encode(protocol::make_message(std::move(body), s.seq, scan), params);
    out.push_back(std::move(s));
  };
  add(Direction::kCoprocessorToHost, protocol::Handshake{params}, 0);
  const std::vector<std::vector<uint32_t>> keys = {{5, 17, 63}, {5, 40}, {0, 17, 33, 63}};
  const std::vector<std::vector<std::size_t>> members = {{3, 40, 1}, {120, 7}, {700, 500, 400, 9}};
  for (uint32_t scan = 1; scan <= 3; ++scan) {
    const common::Stamp t = common::Stamp::from_ns(1'000'000 * scan);
    add(Direction::kCoprocessorToHost, protocol::PoseRequest{t}, scan);
    protocol::PoseResponse response;
    response.t_k = t;
    add(Direction::kHostToCoprocessor, response, scan);
    add(Direction::kCoprocessorToHost, make_measurements(scan, keys[scan - 1], members[scan - 1]),
        scan);
    protocol::StateUpdate state;
    state.t_k = t;
    add(Direction::kHostToCoprocessor, state, scan);
  }
  add(Direction::kCoprocessorToHost, protocol::Heartbeat{common::Stamp::from_ns(5)}, 0);
  return out;
}

// ---- CAN: the ISO-TP engines of both ends on one bus ----

struct TimedFrame {
  int64_t t_end_ns = 0;
  int64_t t_start_ns = 0;
  link::CanFrame frame;
  bool flow_control = false;
  std::size_t message = 0;  ///< index into the conversation
};

/// Frame duration on the bus (the timing model the analyzer documents).
inline int64_t frame_ns(const link::CanFrame& f, const sim_link::LinkConfig& link) {
  double s = 0;
  if (f.fd) {
    s = sim_link::can_fd_frame_duration_s(
        sim_link::can_fd_frame_bits(f.len, f.extended, link.stuffing), link.bitrate_bps,
        link.data_bitrate_bps);
  } else {
    s = static_cast<double>(sim_link::can_frame_bits_exact(f.id, f.extended, f.payload())) /
        link.bitrate_bps;
  }
  return static_cast<int64_t>(std::llround(s * 1e9));
}

/// Sends every message with the sender's IsoTpEngine, the other end's engine receiving and
/// answering with flow control; frames back to back from t0_ns, plus gap_ns before each message.
inline std::vector<TimedFrame> can_frames(const std::vector<SentMessage>& messages, bool fd,
                                          const sim_link::LinkConfig& link, int64_t t0_ns,
                                          int64_t gap_ns) {
  // The daemons' own ISO-TP configuration (ids 0x7E0 / 0x7E8, padding, FD with BRS).
  link::IsoTpEngine cop(daemons::isotp_config(daemons::NodeRole::kCoprocessor, fd)),
      host(daemons::isotp_config(daemons::NodeRole::kHost, fd));
  std::vector<TimedFrame> out;
  int64_t t = t0_ns;
  for (std::size_t i = 0; i < messages.size(); ++i) {
    const bool from_cop = messages[i].direction == Direction::kCoprocessorToHost;
    link::IsoTpEngine& tx = from_cop ? cop : host;
    link::IsoTpEngine& rx = from_cop ? host : cop;
    t += gap_ns;
    if (tx.start_send(messages[i].bytes, 0.0)) throw std::runtime_error("start_send failed");
    for (int guard = 0; guard < 100000; ++guard) {
      std::optional<link::IsoTpTxFrame> f = rx.pop_frame(0.0);
      link::IsoTpEngine* to = &tx;
      if (!f) {
        f = tx.pop_frame(0.0);
        to = &rx;
      }
      if (!f) break;
      TimedFrame tf;
      tf.frame = f->frame;
      tf.flow_control = f->type == sim_link::IsoTpFrameType::kFlowControl;
      tf.message = i;
      tf.t_start_ns = t;
      t += frame_ns(f->frame, link);
      tf.t_end_ns = t;
      out.push_back(tf);
      to->on_frame(f->frame, 0.0);
    }
    if (!rx.take_message()) throw std::runtime_error("message not received");
  }
  return out;
}

// ---- UART ----

inline std::vector<uint8_t> uart_packet(const SentMessage& m) {
  link::LinkCapturePacket p;
  p.kind = link::CaptureLinkKind::kUart;
  p.direction = m.direction == Direction::kCoprocessorToHost
                    ? link::CaptureDirection::kCoprocessorToHost
                    : link::CaptureDirection::kHostToCoprocessor;
  p.flags = link::kCaptureFlagCrcOk;
  p.wire = link::encode_uart_frame(m.bytes);
  return link::encode_link_packet(p);
}

// ---- SPI ----

struct SpiTransfer {
  std::vector<uint8_t> mosi, miso;
  bool mosi_segment = false, miso_segment = false;
};

/// Both directions' messages through one SpiSegmenter each, transfer by transfer until both are
/// empty (MOSI: host -> co-processor, MISO: co-processor -> host).
inline std::vector<SpiTransfer> spi_transfers(const std::vector<SentMessage>& messages,
                                              std::size_t transfer_bytes) {
  link::SpiFramingConfig config;
  config.transfer_bytes = transfer_bytes;
  link::SpiSegmenter host(config), cop(config);
  for (const SentMessage& m : messages) {
    (m.direction == Direction::kCoprocessorToHost ? cop : host).push(m.bytes);
  }
  std::vector<SpiTransfer> out;
  while (host.has_pending() || cop.has_pending()) {
    const link::SpiOutgoingTransfer mosi = host.next_transfer(), miso = cop.next_transfer();
    out.push_back({mosi.bytes, miso.bytes, mosi.carries_segment, miso.carries_segment});
  }
  return out;
}

/// The transfer as the master captured it. `t` names the lines as if the host mastered; with the
/// co-processor as the master the lines swap (MOSI carries its segments) and so does the
/// pseudo-header's direction (MOSI's).
inline std::vector<uint8_t> spi_packet(const SpiTransfer& t, bool coprocessor_masters = false) {
  link::LinkCapturePacket p;
  p.kind = link::CaptureLinkKind::kSpi;
  p.direction = coprocessor_masters ? link::CaptureDirection::kCoprocessorToHost
                                    : link::CaptureDirection::kHostToCoprocessor;
  p.wire = coprocessor_masters ? t.miso : t.mosi;
  p.miso = coprocessor_masters ? t.mosi : t.miso;
  return link::encode_link_packet(p);
}

}  // namespace qlio::captures::test
