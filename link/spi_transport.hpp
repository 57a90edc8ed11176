#pragma once
// An emulated SPI link between two processes over a Unix stream socket (docs/links.md, "SPI
// transfer format" and "SPI emulation"). SpiMasterTransport (the host) clocks fixed-size
// full-duplex transfers; SpiSlaveTransport (the co-processor) answers each with the transfer it
// had armed when chip select was asserted. Transfer bytes: link/spi_framing.hpp.
//
// The slave listens on socket_path (created at construction, removed at close; one master); the
// master connects to it. Socket messages (link/spi_socket_wire.hpp): type (u8), length (u32
// little-endian), body:
//   0x01 SELECT    master -> slave, empty: chip select asserted, the transfer starts
//   0x02 DESELECT  master -> slave, transfer_bytes MOSI bytes: the transfer ended
//   0x03 MISO      slave -> master, transfer_bytes: the armed reply, sent when SELECT arrives
//   0x04 READY     slave -> master, 1 byte (1): the data-ready line rose
// The data-ready level the master sees is the latest of, in stream order, the PENDING bit of the
// last MISO and the READY messages: the slave sends READY when a message is queued while its last
// reported level was low. A malformed socket message (unknown type, wrong length, out of order)
// ends the link with LinkErrc::kMalformedFrame.
//
// Pacing (master): a transfer occupies cs_setup + 8 * transfer_bytes / sck_hz + cs_hold, then
// the bus stays idle for inter_transfer_gap (sim_link::spi_transfer_duration_s and SpiConfig::
// gap_s, so the emulation and the link model agree). Transfer k of a busy period starts at
// epoch + k * period (a running deadline: timer latency does not accumulate); after the bus was
// idle the epoch restarts. The master runs a transfer while it has segments to send or the
// data-ready level is high. Both ends see a transfer's bytes when it ends: the master after its
// duration, the slave on DESELECT.

#include <boost/asio/io_context.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "link/message_inbox.hpp"
#include "link/socket_lock.hpp"
#include "link/spi_framing.hpp"
#include "link/spi_socket_wire.hpp"
#include "link/transport.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::link {

/// Called once per transfer: t_s = seconds from the transport's construction to chip select
/// (master: the transfer's paced start; slave: SELECT's arrival), then MOSI and MISO bytes of
/// equal length, as a capture holds them (docs/captures.md, LINKTYPE_USER1).
using SpiTransferCallback =
    std::function<void(double t_s, std::span<const uint8_t> mosi, std::span<const uint8_t> miso)>;

struct SpiTransportConfig {
  std::string socket_path{};               ///< the Unix socket the slave listens on
  double sck_hz = 10e6;                    ///< master: the clock (the slave ignores the timing)
  double cs_setup_us = 1.0;                ///< chip select asserted to the first clock edge
  double cs_hold_us = 1.0;                 ///< last clock edge to chip select released
  double inter_transfer_gap_us = 2.0;      ///< chip select released to the next transfer
  std::size_t transfer_bytes = 256;        ///< both ends must agree
  std::size_t max_message_bytes = 65536;   ///< larger sends fail, larger receptions are dropped
  std::size_t max_queued_messages = 1024;  ///< received, not yet taken; beyond: dropped, failed
  SpiTransferCallback on_transfer{};       ///< optional
};

/// Throws std::invalid_argument naming the first bad field (empty socket_path, sck_hz <= 0,
/// negative or non-finite times, transfer_bytes outside 9..65543).
void validate(const SpiTransportConfig& config);

/// The link model of these transfers: header_bytes = 8 on every transfer, no length header,
/// the chip-select times and the gap in seconds.
sim_link::SpiConfig spi_timing_model(const SpiTransportConfig& config);
/// Chip select asserted to released for one transfer (sim_link::spi_transfer_duration_s).
double spi_transfer_time_s(const SpiTransportConfig& config);
/// One transfer and the gap after it: the pace of back-to-back transfers.
double spi_transfer_period_s(const SpiTransportConfig& config);

/// What master and slave share: the socket, the framing, the queues and the stats. Not thread
/// safe: use it from the io_context's thread (or before the context runs). Stats: frames are
/// segments (transfers that carried one in that direction), wire bytes transfer_bytes per transfer
/// each way (idle transfers included), frames_dropped the reassembler's dropped segments,
/// messages_failed failed sends plus discarded receptions. on_transfer runs on the io_context's
/// thread when the transfer ended, before its send handler and delivery are posted.
class SpiTransportBase : public Transport {
 public:
  ~SpiTransportBase() override;
  SpiTransportBase(const SpiTransportBase&) = delete;
  SpiTransportBase& operator=(const SpiTransportBase&) = delete;

  void async_send(Bytes message, SendHandler handler) override;
  void async_receive(ReceiveHandler handler) override;
  void close() override;
  TransportStats stats() const override { return stats_; }

  const SpiReassemblerStats& reassembler_stats() const { return reassembler_.stats(); }
  /// Transfers this end completed (idle ones included).
  uint64_t transfers() const { return transfers_; }

 protected:
  using Clock = std::chrono::steady_clock;
  using Socket = boost::asio::local::stream_protocol::socket;

  SpiTransportBase(boost::asio::io_context& io, SpiTransportConfig config);

  /// A socket message arrived (its length already checked against its type).
  virtual void on_message(uint8_t type, std::span<const uint8_t> body) = 0;
  /// A message was queued for sending.
  virtual void on_send_queued() = 0;
  /// close(): cancel the end's own timers and acceptor.
  virtual void on_close() {}

  void start_read();
  void write_message(uint8_t type, std::span<const uint8_t> body);
  /// A transfer ended: count it, capture it, complete the send it finished, deliver what it
  /// brought in.
  void complete_transfer(double t_s, const SpiOutgoingTransfer& sent,
                         std::span<const uint8_t> received, bool sent_is_mosi);
  /// The link ended (peer closed, socket error, protocol error): fails every pending operation.
  void fail_link(std::error_code error);
  double seconds_since_start(Clock::time_point t) const;

  boost::asio::io_context& io_;
  SpiTransportConfig config_;
  Socket socket_;
  std::shared_ptr<bool> alive_ = std::make_shared<bool>(true);  ///< handlers hold a weak_ptr
  bool closed_ = false;
  std::error_code link_error_;  ///< set when the link ended; later operations fail with it
  SpiSegmenter segmenter_;

 private:
  struct PendingSend {
    std::size_t bytes = 0;
    SendHandler handler;
  };

  void on_read(const boost::system::error_code& ec, std::size_t n);
  bool parse_messages();
  void start_write();
  void deliver(Bytes message);
  void update_receive_stats();
  void fail_receive(std::error_code error);
  void fail_sends(std::error_code error);

  Clock::time_point start_time_ = Clock::now();
  std::deque<PendingSend> sends_;  ///< in segmenter order
  SpiReassembler reassembler_;
  std::vector<uint8_t> read_buffer_;
  SpiSocketDecoder decoder_;  ///< socket bytes -> messages
  std::deque<Bytes> write_queue_;
  bool writing_ = false;
  MessageInbox inbox_;
  uint64_t transfers_ = 0;
  TransportStats stats_;
};

/// The host side: connects to the slave's socket and clocks the transfers.
class SpiMasterTransport final : public SpiTransportBase {
 public:
  /// Connects to config.socket_path. Throws std::invalid_argument for a bad config (naming the
  /// field), std::system_error (LinkErrc::kDeviceError, naming the path and the OS error) when
  /// the connection fails.
  SpiMasterTransport(boost::asio::io_context& io, SpiTransportConfig config);
  ~SpiMasterTransport() override;

  std::string describe() const override;  ///< "spi-master:<path>@<sck, e.g. 10M>"

 private:
  enum class State { kIdle, kWaitingSlot, kInTransfer };

  void on_message(uint8_t type, std::span<const uint8_t> body) override;
  void on_send_queued() override { schedule_transfer(false); }
  void on_close() override;
  bool has_work() const { return segmenter_.has_pending() || data_ready_; }
  void schedule_transfer(bool continuing);
  void start_transfer();
  void try_finish_transfer();
  Clock::time_point slot_time(uint64_t k) const;

  boost::asio::steady_timer timer_;
  double period_s_;
  double transfer_s_;
  State state_ = State::kIdle;
  Clock::time_point epoch_{};  ///< start of the current busy period
  uint64_t slot_ = 0;          ///< transfers since epoch_ (the current one included)
  bool data_ready_ = false;
  SpiOutgoingTransfer mosi_;
  Bytes miso_;
  bool miso_received_ = false;
  bool transfer_time_over_ = false;
};

/// The co-processor side: listens on config.socket_path and answers the master's transfers.
class SpiSlaveTransport final : public SpiTransportBase {
 public:
  /// Binds and listens on config.socket_path (which must not exist). Throws std::invalid_argument
  /// for a bad config, std::system_error (LinkErrc::kDeviceError, naming the path and the OS
  /// error) when it cannot listen there.
  SpiSlaveTransport(boost::asio::io_context& io, SpiTransportConfig config);
  ~SpiSlaveTransport() override;

  std::string describe() const override;  ///< "spi-slave:<path>"
  bool connected() const { return connected_; }

 private:
  void on_message(uint8_t type, std::span<const uint8_t> body) override;
  void on_send_queued() override;
  void on_close() override;
  void on_accept(const boost::system::error_code& ec);
  void on_select();
  void on_deselect(std::span<const uint8_t> mosi);

  boost::asio::local::stream_protocol::acceptor acceptor_;
  std::unique_ptr<SocketPathLock> path_lock_;  ///< ours while we listen (link/socket_lock.hpp)
  bool connected_ = false;
  bool bound_ = false;
  bool data_ready_ = false;  ///< the level the master last heard of
  bool selected_ = false;
  SpiOutgoingTransfer armed_;  ///< the reply of the transfer in progress
  Clock::time_point select_time_{};
};

struct SpiTransportPair {
  std::unique_ptr<SpiMasterTransport> master;
  std::unique_ptr<SpiSlaveTransport> slave;
};

/// A slave listening on config.socket_path and a master connected to it, on one io_context.
SpiTransportPair make_spi_socket_pair(boost::asio::io_context& io, SpiTransportConfig config);

}  // namespace qlio::link
