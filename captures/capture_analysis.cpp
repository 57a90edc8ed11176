#include "captures/capture_analysis.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <stdexcept>

#include "link/can_bus_wire.hpp"
#include "link/errors.hpp"
#include "link/isotp.hpp"
#include "link/spi_framing.hpp"
#include "link/uart_framing.hpp"
#include "protocol/codec.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"

namespace qlio::captures {
namespace {

using link::LinkErrc;
using protocol::MessageType;

constexpr std::size_t kMaxNotes = 20;
constexpr std::size_t kMaxUtilizationBins = 1'000'000;
constexpr uint8_t kPciFlowControl = 0x3;
constexpr double kNoTimeout_s = 1e12;  // the passive ISO-TP receivers never time out

/// One link frame of the capture on the time line (times relative to the first record).
struct WireFrame {
  double t_start_s = 0.0, t_end_s = 0.0;
  double busy_s = 0.0;
  uint64_t wire_bits = 0;
  uint64_t data_bytes = 0;
};

/// A share of one frame that a message used (SPI: one line of a transfer).
struct Contribution {
  std::size_t frame = 0;
  uint64_t wire_bits = 0;
  uint64_t link_bytes = 0;
  double busy_s = 0.0;
  bool flow_control = false;
};

using Contributions = std::vector<Contribution>;

void add(TrafficStats& to, const MessageRecord& m) {
  to.messages += 1;
  to.message_bytes += m.bytes;
  to.frames += m.frames;
  to.fc_frames += m.fc_frames;
  to.link_bytes += m.link_bytes;
  to.payload_bits += m.payload_bits;
  to.overhead_bits += m.overhead_bits;
  to.wire_bits += m.wire_bits;
  to.busy_s += m.busy_s;
  to.measurements += m.measurements;
}

double ratio(double num, double den) { return den > 0 ? num / den : 0.0; }

class Analyzer {
 public:
  Analyzer(const CaptureInput& input, const AnalysisConfig& config)
      : input_(input), config_(config) {
    sim_link::validate(config_.link);
    if (!(config_.utilization_bin_s > 0) || !std::isfinite(config_.utilization_bin_s)) {
      throw std::invalid_argument(
          fmt::format("utilization bin {} s: must be positive", config_.utilization_bin_s));
    }
    if (config_.coprocessor_can_id == config_.host_can_id) {
      throw std::invalid_argument("the co-processor and host CAN ids must differ");
    }
    if (config_.max_message_bytes == 0) throw std::invalid_argument("max_message_bytes is 0");
    const auto kind = config_.link.kind;
    const bool can_link = kind == sim_link::LinkKind::kCan || kind == sim_link::LinkKind::kCanFd;
    if (kind == sim_link::LinkKind::kIdeal) {
      throw std::invalid_argument(
          "link 'ideal': a capture needs a real link (can, canfd, uart, spi)");
    }
    if (can_link && !input_.packets.empty()) {
      throw std::invalid_argument(
          fmt::format("the capture holds UART/SPI packets but the link is {}",
                      sim_link::to_string(config_.link)));
    }
    if (!can_link && !input_.can.empty()) {
      throw std::invalid_argument(fmt::format("the capture holds CAN frames but the link is {}",
                                              sim_link::to_string(config_.link)));
    }
    result_.link = sim_link::to_string(config_.link);
    result_.kind = kind;
    result_.format = input_.format;
    result_.timestamp_at = config_.timestamp_at.value_or(default_timestamp_at(kind));
    result_.totals.channels = kind == sim_link::LinkKind::kUart ? 2 : 1;
  }

  CaptureAnalysis run() {
    base_ns_ = find_base_ns();
    result_.problems.packets_malformed += input_.read_problems.size();
    for (const std::string& problem : input_.read_problems) note(problem);
    switch (config_.link.kind) {
      case sim_link::LinkKind::kCan:
      case sim_link::LinkKind::kCanFd:
        run_can();
        break;
      case sim_link::LinkKind::kUart:
        run_uart();
        break;
      case sim_link::LinkKind::kSpi:
        run_spi();
        break;
      case sim_link::LinkKind::kIdeal:
        break;
    }
    finish();
    return std::move(result_);
  }

 private:
  int64_t find_base_ns() const {
    int64_t base = std::numeric_limits<int64_t>::max();
    for (const auto& r : input_.can) base = std::min(base, r.t_ns);
    for (const auto& r : input_.packets) base = std::min(base, r.t_ns);
    return base == std::numeric_limits<int64_t>::max() ? 0 : base;
  }

  void note(std::string text) {
    if (result_.problems.notes.size() < kMaxNotes)
      result_.problems.notes.push_back(std::move(text));
  }

  /// Places a frame of busy_s on the time line from its capture timestamp.
  std::size_t add_frame(int64_t t_ns, double busy_s, uint64_t wire_bits, uint64_t data_bytes) {
    const double t_s = static_cast<double>(t_ns - base_ns_) * 1e-9;
    WireFrame f;
    f.busy_s = busy_s;
    f.wire_bits = wire_bits;
    f.data_bytes = data_bytes;
    if (result_.timestamp_at == TimestampAt::kFrameEnd) {
      f.t_end_s = t_s;
      f.t_start_s = t_s - busy_s;
    } else {
      f.t_start_s = t_s;
      f.t_end_s = t_s + busy_s;
    }
    frames_.push_back(f);
    return frames_.size() - 1;
  }

  Contribution whole(std::size_t frame, bool flow_control = false) const {
    const WireFrame& f = frames_[frame];
    return {frame, f.wire_bits, f.data_bytes, f.busy_s, flow_control};
  }

  // ---- messages ----

  void add_message(Direction direction, std::span<const uint8_t> bytes,
                   const Contributions& parts) {
    MessageRecord m;
    m.direction = direction;
    m.bytes = bytes.size();
    m.payload_bits = 8 * static_cast<uint64_t>(bytes.size());
    m.t_start_s = std::numeric_limits<double>::infinity();
    m.t_end_s = -std::numeric_limits<double>::infinity();
    for (const Contribution& c : parts) {
      (c.flow_control ? m.fc_frames : m.frames) += 1;
      m.link_bytes += c.link_bytes;
      m.wire_bits += c.wire_bits;
      m.busy_s += c.busy_s;
      m.t_start_s = std::min(m.t_start_s, frames_[c.frame].t_start_s);
      m.t_end_s = std::max(m.t_end_s, frames_[c.frame].t_end_s);
    }
    if (parts.empty()) m.t_start_s = m.t_end_s = 0.0;
    m.overhead_bits = m.wire_bits >= m.payload_bits ? m.wire_bits - m.payload_bits : 0;
    decode_message(bytes, m);
    messages_.push_back(std::move(m));
  }

  void decode_message(std::span<const uint8_t> bytes, MessageRecord& m) {
    std::string error;
    const std::optional<protocol::Header> header = protocol::decode_header(bytes, &error);
    if (!header) {
      m.error = error.empty() ? "invalid header" : error;
      ++result_.problems.messages_undecodable;
      note(fmt::format("message of {} bytes at t {:.6f} s: {}", m.bytes, m.t_start_s, m.error));
      return;
    }
    m.has_header = true;
    m.type = header->type;
    m.seq = header->seq;
    m.scan_id = header->scan_id;
    const protocol::DecodeResult decoded =
        protocol::decode(bytes, result_.handshake_params.value_or(config_.default_params));
    if (!decoded) {
      m.error = decoded.error;
      ++result_.problems.messages_undecodable;
      note(fmt::format("{} seq {} scan {}: {}", protocol::to_string(m.type), m.seq, m.scan_id,
                       m.error));
      return;
    }
    m.decoded = true;
    if (const auto* hs = std::get_if<protocol::Handshake>(&decoded.message->body)) {
      result_.handshake_params = hs->params;
    }
    if (const auto* meas = std::get_if<protocol::Measurements>(&decoded.message->body)) {
      m.measurements = protocol::measurement_count(*meas);
      m.groups = meas->groups.size();
      m.buckets.reserve(meas->groups.size());
      for (const auto& g : meas->groups) m.buckets.push_back({g.key, g.members.size(), 1});
    }
  }

  // ---- CAN: ISO-TP in both directions ----

  struct IsoTpSide {
    std::unique_ptr<link::IsoTpEngine> engine;
    Contributions pending;
  };

  link::IsoTpConfig passive_config(uint32_t sender_id, uint32_t other_id) const {
    link::IsoTpConfig c;
    c.rx_id = sender_id;
    c.tx_id = other_id;
    c.extended_id = config_.link.extended_id;
    c.fd = true;  // accepts classic and FD frames
    c.tx_dl = 64;
    c.max_message_bytes = std::min<std::size_t>(config_.max_message_bytes, 0xFFFFFFFF);
    c.n_bs_timeout_s = kNoTimeout_s;
    c.n_cr_timeout_s = kNoTimeout_s;
    return c;
  }

  /// On-wire bits and bus time of a frame: the bus model's (classic frames stuffed exactly on
  /// their real bits, CAN FD by the length formula), intermission included.
  std::pair<uint64_t, double> can_bits(const link::CanFrame& frame) const {
    const sim_link::CanBusFrame bus_frame = link::to_bus_frame(frame);
    return {sim_link::can_bus_frame_bits(can_bus_, bus_frame),
            sim_link::can_bus_frame_duration_s(can_bus_, bus_frame)};
  }

  void drain_receive_errors(IsoTpSide& side) {
    while (const auto error = side.engine->take_receive_error()) {
      if (*error == LinkErrc::kMessageTooLarge) {
        ++result_.problems.messages_oversize;
      } else {
        ++result_.problems.messages_incomplete;
      }
    }
  }

  void run_can() {
    can_bus_ = sim_link::can_bus_config(config_.link);
    can_bus_.fd = true;  // an FD frame in a classic-CAN capture is counted, not refused
    can_bus_.stuffing = config_.link.stuffing == sim_link::Stuffing::kNone
                            ? sim_link::CanBusStuffing::kNone
                            : sim_link::CanBusStuffing::kExact;
    std::array<IsoTpSide, 2> sides;
    const uint32_t ids[2] = {config_.coprocessor_can_id, config_.host_can_id};
    sides[0].engine = std::make_unique<link::IsoTpEngine>(passive_config(ids[0], ids[1]));
    sides[1].engine = std::make_unique<link::IsoTpEngine>(passive_config(ids[1], ids[0]));
    CaptureTotals& totals = result_.totals;
    for (std::size_t i = 0; i < input_.can.size(); ++i) {
      const link::CanCaptureRecord& record = input_.can[i];
      const link::CanFrame& frame = record.frame;
      if (!link::is_valid(frame)) {
        ++result_.problems.frames_malformed;
        note(
            fmt::format("frame {}: invalid CAN frame (id 0x{:X}, len {})", i, frame.id, frame.len));
        continue;
      }
      if (frame.fd && config_.link.kind == sim_link::LinkKind::kCan) {
        // Timed and decoded all the same, but the link spec is likely wrong.
        if (result_.problems.frames_fd_on_classic++ == 0) {
          note(
              fmt::format("frame {}: a CAN FD frame, but the link is {} (classic CAN), not "
                          "canfd:ARB/DATA",
                          i, sim_link::to_string(config_.link)));
        }
      }
      const auto [bits, busy_s] = can_bits(frame);
      const std::size_t index = add_frame(record.t_ns, busy_s, bits, frame.len);
      ++totals.frames;
      totals.payload_bytes += frame.len;
      std::optional<std::size_t> from;
      for (std::size_t s = 0; s < 2; ++s) {
        if (frame.id == ids[s] && frame.extended == config_.link.extended_id) from = s;
      }
      if (!from) {
        ++result_.problems.frames_other_id;
        continue;
      }
      (*from == 0 ? totals.frames_coprocessor_to_host : totals.frames_host_to_coprocessor) += 1;
      (*from == 0 ? totals.payload_bytes_coprocessor_to_host
                  : totals.payload_bytes_host_to_coprocessor) += frame.len;
      if (frame.len > 0 && (frame.data[0] >> 4) == kPciFlowControl) {
        // The receiver's flow control: overhead of the message the other side is sending.
        ++totals.fc_frames;
        IsoTpSide& other = sides[1 - *from];
        if (other.engine->receiving()) {
          other.pending.push_back(whole(index, true));
        } else {
          ++result_.problems.frames_unexpected;
          note(
              fmt::format("frame {} (t {:.6f} s): flow control on 0x{:X} with no message in "
                          "progress the other way",
                          i, frames_[index].t_end_s, frame.id));
        }
        continue;
      }
      IsoTpSide& side = sides[*from];
      const uint8_t pci = frame.len > 0 ? frame.data[0] >> 4 : 0xF;
      const link::IsoTpFrameResult r = side.engine->on_frame(frame, 0.0);
      while (side.engine->pop_frame(0.0)) {
      }  // the flow control it would send: the real receiver's is in the capture
      if (r.status == link::IsoTpFrameStatus::kDropped) {
        if (r.error == LinkErrc::kMalformedFrame) {
          ++result_.problems.frames_malformed;
        } else {
          ++result_.problems.frames_unexpected;
        }
        note(fmt::format("frame {} (t {:.6f} s) on 0x{:X}: {}", i, frames_[index].t_end_s, frame.id,
                         r.error.message()));
      } else if (pci <= 1) {  // SF or FF: a new message starts with this frame
        side.pending.clear();
        side.pending.push_back(whole(index));
      } else {
        side.pending.push_back(whole(index));
      }
      drain_receive_errors(side);
      if (auto message = side.engine->take_message()) {
        add_message(*from == 0 ? Direction::kCoprocessorToHost : Direction::kHostToCoprocessor,
                    *message, side.pending);
        side.pending.clear();
      } else if (!side.engine->receiving()) {
        side.pending.clear();  // refused or abandoned: its frames stay unattributed
      }
    }
    for (IsoTpSide& side : sides) {
      if (side.engine->receiving()) {
        ++result_.problems.messages_incomplete;
        note("capture ends inside an ISO-TP message");
      }
    }
  }

  // ---- UART: one COBS frame per packet ----

  /// Packet i's pseudo-header and data when it is of this link; counted as a problem otherwise.
  std::optional<link::LinkCapturePacket> link_packet(std::size_t i, uint16_t link_type,
                                                     link::CaptureLinkKind kind) {
    const link::PcapngRecord& record = input_.packets[i];
    if (record.link_type != link_type) {
      ++result_.problems.packets_other_link;
      return std::nullopt;
    }
    try {
      link::LinkCapturePacket packet = link::decode_link_packet(record.bytes);
      if (packet.kind == kind) return packet;
      ++result_.problems.packets_other_link;
    } catch (const link::CaptureError& e) {
      ++result_.problems.packets_malformed;
      note(fmt::format("packet {}: {}", i, e.what()));
    }
    return std::nullopt;
  }

  void run_uart() {
    CaptureTotals& totals = result_.totals;
    const sim_link::UartConfig& uart = config_.link.uart;
    for (std::size_t i = 0; i < input_.packets.size(); ++i) {
      const link::PcapngRecord& record = input_.packets[i];
      const auto decoded = link_packet(i, link::kLinkTypeUart, link::CaptureLinkKind::kUart);
      if (!decoded) continue;
      const link::LinkCapturePacket& packet = *decoded;
      const uint64_t bits = packet.wire.size() * uart.bits_per_byte;
      const std::size_t index =
          add_frame(record.t_ns, static_cast<double>(bits) / config_.link.bitrate_bps, bits,
                    packet.wire.size());
      const Direction direction = packet.direction == link::CaptureDirection::kCoprocessorToHost
                                      ? Direction::kCoprocessorToHost
                                      : Direction::kHostToCoprocessor;
      ++totals.frames;
      totals.payload_bytes += packet.wire.size();
      (direction == Direction::kCoprocessorToHost ? totals.frames_coprocessor_to_host
                                                  : totals.frames_host_to_coprocessor) += 1;
      (direction == Direction::kCoprocessorToHost ? totals.payload_bytes_coprocessor_to_host
                                                  : totals.payload_bytes_host_to_coprocessor) +=
          packet.wire.size();
      if (record.comment == "lost") ++result_.problems.frames_lost;
      if (packet.wire.empty() || packet.wire.back() != link::kUartDelimiter) {
        ++result_.problems.frames_malformed;
        note(fmt::format("packet {}: UART frame without its 0x00 delimiter", i));
        continue;
      }
      std::vector<uint8_t> payload;
      const std::span<const uint8_t> body(packet.wire.data(), packet.wire.size() - 1);
      const std::error_code ec = link::decode_uart_frame(body, config_.max_message_bytes, payload);
      if (ec) {
        if (ec == LinkErrc::kCrcMismatch) {
          ++result_.problems.frames_crc_mismatch;
        } else if (ec == LinkErrc::kMessageTooLarge) {
          ++result_.problems.messages_oversize;
        } else {
          ++result_.problems.frames_malformed;
        }
        note(fmt::format("packet {} (t {:.6f} s): {}", i, frames_[index].t_end_s, ec.message()));
        continue;
      }
      add_message(direction, payload, {whole(index)});
    }
  }

  // ---- SPI: segments on MOSI (master -> slave: the pseudo-header's direction) and MISO ----

  struct SpiSide {
    std::optional<link::SpiReassembler> reassembler;
    Contributions pending;
  };

  void run_spi() {
    CaptureTotals& totals = result_.totals;
    std::array<SpiSide, 2> sides;  // [0] co-processor -> host, [1] host -> co-processor
    std::optional<std::size_t> transfer_bytes;
    for (std::size_t i = 0; i < input_.packets.size(); ++i) {
      const link::PcapngRecord& record = input_.packets[i];
      const auto decoded = link_packet(i, link::kLinkTypeSpi, link::CaptureLinkKind::kSpi);
      if (!decoded) continue;
      const link::LinkCapturePacket& packet = *decoded;
      const std::size_t n = packet.wire.size();
      if (!transfer_bytes) {
        transfer_bytes = n;
        link::SpiFramingConfig framing;
        framing.transfer_bytes = n;
        framing.max_message_bytes = config_.max_message_bytes;
        try {
          link::validate(framing);
          for (SpiSide& side : sides) side.reassembler.emplace(framing);
        } catch (const std::invalid_argument& e) {
          note(fmt::format("packet {}: SPI transfer of {} bytes: {}", i, n, e.what()));
        }
      }
      sim_link::SpiConfig spi = config_.link.spi;
      spi.transfer_bytes = n;
      const double busy_s = sim_link::spi_transfer_duration_s(spi, config_.link.bitrate_bps);
      const uint64_t line_bits = 8 * static_cast<uint64_t>(n);
      const std::size_t index = add_frame(record.t_ns, busy_s, 2 * line_bits, 2 * n);
      ++totals.frames;
      totals.payload_bytes += 2 * n;
      totals.payload_bytes_coprocessor_to_host += n;
      totals.payload_bytes_host_to_coprocessor += n;
      // MOSI goes the way the pseudo-header says (master to slave), MISO the other way.
      const bool mosi_to_host = packet.direction == link::CaptureDirection::kCoprocessorToHost;
      const std::span<const uint8_t> lines[2] = {mosi_to_host ? packet.wire : packet.miso,
                                                 mosi_to_host ? packet.miso : packet.wire};
      const char* line_names[2] = {mosi_to_host ? "MOSI" : "MISO", mosi_to_host ? "MISO" : "MOSI"};
      const bool carries[2] = {n > 0 && (lines[0][0] & link::kSpiStatusValid) != 0,
                               n > 0 && (lines[1][0] & link::kSpiStatusValid) != 0};
      totals.frames_coprocessor_to_host += carries[0];
      totals.frames_host_to_coprocessor += carries[1];
      const int carrying = int{carries[0]} + int{carries[1]};
      for (std::size_t s = 0; s < 2; ++s) {
        if (!carries[s]) ++result_.problems.spi_idle_lines;
        SpiSide& side = sides[s];
        if (!side.reassembler) {
          if (carries[s]) ++result_.problems.frames_malformed;
          continue;
        }
        const link::SpiReassemblerStats before = side.reassembler->stats();
        std::optional<std::vector<uint8_t>> message = side.reassembler->feed(lines[s]);
        const link::SpiReassemblerStats& after = side.reassembler->stats();
        result_.problems.frames_malformed +=
            (after.malformed - before.malformed) + (after.oversize - before.oversize);
        result_.problems.frames_crc_mismatch += after.crc_mismatch - before.crc_mismatch;
        result_.problems.frames_unexpected +=
            (after.unexpected - before.unexpected) + (after.skipped - before.skipped);
        result_.problems.messages_incomplete +=
            after.messages_discarded - before.messages_discarded;
        if (after.dropped() != before.dropped()) {
          note(fmt::format("packet {} (t {:.6f} s): {} segment dropped", i,
                           frames_[index].t_start_s, line_names[s]));
        }
        if (after.segments_accepted != before.segments_accepted) {
          side.pending.push_back({index, line_bits, n, busy_s / std::max(1, carrying), false});
        }
        if (message) {
          add_message(s == 0 ? Direction::kCoprocessorToHost : Direction::kHostToCoprocessor,
                      *message, side.pending);
          side.pending.clear();
        } else if (side.reassembler->pending_bytes() == 0) {
          side.pending.clear();
        }
      }
    }
    for (SpiSide& side : sides) {
      if (side.reassembler && side.reassembler->pending_bytes() > 0) {
        ++result_.problems.messages_incomplete;
        note("capture ends inside an SPI message");
      }
    }
  }

  // ---- aggregation ----

  void finish() {
    CaptureTotals& totals = result_.totals;
    double t0 = std::numeric_limits<double>::infinity(), t1 = -t0;
    for (const WireFrame& f : frames_) {
      t0 = std::min(t0, f.t_start_s);
      t1 = std::max(t1, f.t_end_s);
      totals.wire_bits += f.wire_bits;
      totals.busy_s += f.busy_s;
    }
    if (frames_.empty()) t0 = t1 = 0.0;
    // Times relative to the start of the first frame.
    for (WireFrame& f : frames_) {
      f.t_start_s -= t0;
      f.t_end_s -= t0;
    }
    for (MessageRecord& m : messages_) {
      m.t_start_s -= t0;
      m.t_end_s -= t0;
    }
    result_.t0_s = static_cast<double>(base_ns_) * 1e-9 + t0;
    totals.span_s = t1 - t0;

    std::map<MessageType, TrafficStats> per_type;
    std::map<uint32_t, BucketCount> buckets;
    struct ScanAccum {
      ScanStats stats;
      std::map<MessageType, TrafficStats> per_type;
      std::optional<double> request_s, update_s;
      bool first = true;
    };
    std::map<uint32_t, ScanAccum> scans;
    for (const MessageRecord& m : messages_) {
      add(m.direction == Direction::kCoprocessorToHost ? totals.coprocessor_to_host
                                                       : totals.host_to_coprocessor,
          m);
      totals.messages += 1;
      totals.message_bytes += m.bytes;
      totals.measurements += m.measurements;
      for (const BucketCount& b : m.buckets) {
        BucketCount& to = buckets[b.key];
        to.key = b.key;
        to.measurements += b.measurements;
        to.groups += b.groups;
      }
      if (!m.has_header) continue;
      add(per_type[m.type], m);
      if (m.scan_id == 0) continue;
      ScanAccum& scan = scans[m.scan_id];
      scan.stats.scan_id = m.scan_id;
      add(scan.stats.traffic, m);
      add(scan.per_type[m.type], m);
      scan.stats.groups += m.groups;
      if (scan.first) {
        scan.stats.t_first_s = m.t_start_s;
        scan.stats.t_last_s = m.t_end_s;
        scan.first = false;
      }
      scan.stats.t_first_s = std::min(scan.stats.t_first_s, m.t_start_s);
      scan.stats.t_last_s = std::max(scan.stats.t_last_s, m.t_end_s);
      if (m.type == MessageType::kPoseRequest) {
        scan.request_s = std::min(scan.request_s.value_or(m.t_start_s), m.t_start_s);
      }
      if (m.type == MessageType::kStateUpdate) {
        scan.update_s = std::max(scan.update_s.value_or(m.t_end_s), m.t_end_s);
      }
    }
    totals.payload_bits = 8 * totals.message_bytes;
    totals.overhead_bits =
        totals.wire_bits >= totals.payload_bits ? totals.wire_bits - totals.payload_bits : 0;
    totals.utilization = ratio(totals.busy_s, totals.span_s * totals.channels);
    totals.overhead_share =
        ratio(static_cast<double>(totals.overhead_bits), static_cast<double>(totals.wire_bits));
    totals.bits_per_measurement =
        ratio(static_cast<double>(totals.wire_bits), static_cast<double>(totals.measurements));
    for (const auto& [type, traffic] : per_type) result_.per_type.push_back({type, traffic});
    for (const auto& [key, count] : buckets) result_.buckets.push_back(count);
    for (auto& [id, scan] : scans) {
      ScanStats& s = scan.stats;
      for (const auto& [type, traffic] : scan.per_type) s.per_type.push_back({type, traffic});
      if (scan.request_s && scan.update_s) s.latency_s = *scan.update_s - *scan.request_s;
      const auto measurements = static_cast<double>(s.traffic.measurements);
      s.bits_per_measurement = ratio(static_cast<double>(s.traffic.wire_bits), measurements);
      s.payload_bits_per_measurement =
          ratio(static_cast<double>(s.traffic.payload_bits), measurements);
      s.overhead_share = ratio(static_cast<double>(s.traffic.overhead_bits),
                               static_cast<double>(s.traffic.wire_bits));
      result_.scans.push_back(std::move(s));
    }
    bin_utilization();
    if (config_.keep_messages) result_.messages = std::move(messages_);
  }

  void bin_utilization() {
    const CaptureTotals& totals = result_.totals;
    double bin_s = config_.utilization_bin_s;
    if (frames_.empty()) {
      result_.utilization_bin_s = bin_s;
      return;
    }
    if (totals.span_s / bin_s > static_cast<double>(kMaxUtilizationBins)) {
      bin_s = totals.span_s / static_cast<double>(kMaxUtilizationBins);  // absurd spans: widen
    }
    result_.utilization_bin_s = bin_s;
    const auto count =
        std::max<std::size_t>(1, static_cast<std::size_t>(std::ceil(totals.span_s / bin_s - 1e-9)));
    std::vector<UtilizationBin>& bins = result_.utilization;
    bins.resize(count);
    for (std::size_t k = 0; k < count; ++k) bins[k].t_start_s = static_cast<double>(k) * bin_s;
    auto bin_of = [&](double t) {
      const double k = std::floor(t / bin_s);
      return static_cast<std::size_t>(std::clamp(k, 0.0, static_cast<double>(count - 1)));
    };
    for (const WireFrame& f : frames_) {
      bins[bin_of(f.t_end_s)].wire_bits += f.wire_bits;
      // Spread the busy time over the bins the frame overlaps.
      const std::size_t first = bin_of(f.t_start_s), last = bin_of(f.t_end_s);
      for (std::size_t k = first; k <= last; ++k) {
        const double lo = k == first ? f.t_start_s : bins[k].t_start_s;
        const double hi = k == last ? f.t_end_s : bins[k].t_start_s + bin_s;
        bins[k].busy_s += std::max(0.0, hi - lo);
      }
    }
    for (UtilizationBin& b : bins) b.utilization = b.busy_s / (bin_s * totals.channels);
  }

  const CaptureInput& input_;
  const AnalysisConfig& config_;
  CaptureAnalysis result_;
  int64_t base_ns_ = 0;
  sim_link::CanBusConfig can_bus_;
  std::vector<WireFrame> frames_;
  std::vector<MessageRecord> messages_;
};

}  // namespace

std::string_view to_string(Direction direction) {
  return direction == Direction::kCoprocessorToHost ? "coprocessor_to_host" : "host_to_coprocessor";
}

TimestampAt default_timestamp_at(sim_link::LinkKind kind) {
  return kind == sim_link::LinkKind::kSpi ? TimestampAt::kFrameStart : TimestampAt::kFrameEnd;
}

uint64_t CaptureProblems::total() const {
  return frames_other_id + frames_fd_on_classic + frames_malformed + frames_unexpected +
         frames_crc_mismatch + frames_lost + packets_malformed + packets_other_link +
         messages_incomplete + messages_oversize + messages_undecodable;
}

CaptureAnalysis analyze(const CaptureInput& input, const AnalysisConfig& config) {
  return Analyzer(input, config).run();
}

CaptureComparison compare(const CaptureAnalysis& a, const CaptureAnalysis& b) {
  CaptureComparison c;
  c.link_a = a.link;
  c.link_b = b.link;
  c.totals_a = a.totals;
  c.totals_b = b.totals;
  std::map<uint32_t, const ScanStats*> in_b;
  for (const ScanStats& s : b.scans) in_b[s.scan_id] = &s;
  double latency_a = 0, latency_b = 0;
  std::size_t latencies = 0;
  for (const ScanStats& s : a.scans) {
    const auto it = in_b.find(s.scan_id);
    if (it == in_b.end()) {
      ++c.scans_only_a;
      continue;
    }
    ScanComparison sc;
    sc.scan_id = s.scan_id;
    sc.a = s;
    sc.b = *it->second;
    sc.wire_bits_diff =
        static_cast<double>(sc.b.traffic.wire_bits) - static_cast<double>(sc.a.traffic.wire_bits);
    sc.overhead_share_diff = sc.b.overhead_share - sc.a.overhead_share;
    if (sc.a.latency_s && sc.b.latency_s) {
      sc.latency_diff_s = *sc.b.latency_s - *sc.a.latency_s;
      latency_a += *sc.a.latency_s;
      latency_b += *sc.b.latency_s;
      ++latencies;
    }
    c.mean_wire_bits_a += static_cast<double>(sc.a.traffic.wire_bits);
    c.mean_wire_bits_b += static_cast<double>(sc.b.traffic.wire_bits);
    c.mean_overhead_share_a += sc.a.overhead_share;
    c.mean_overhead_share_b += sc.b.overhead_share;
    c.scans.push_back(std::move(sc));
    in_b.erase(it);
  }
  c.scans_only_b = in_b.size();
  if (!c.scans.empty()) {
    const auto n = static_cast<double>(c.scans.size());
    c.mean_wire_bits_a /= n;
    c.mean_wire_bits_b /= n;
    c.mean_overhead_share_a /= n;
    c.mean_overhead_share_b /= n;
  }
  if (latencies > 0) {
    c.mean_latency_a_s = latency_a / static_cast<double>(latencies);
    c.mean_latency_b_s = latency_b / static_cast<double>(latencies);
  }
  return c;
}

}  // namespace qlio::captures
