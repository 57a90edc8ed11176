#pragma once
// The link emulator's SPI path: it stands between the SPI master (the host's SpiMasterTransport,
// which connects to master_socket_path as to a slave) and the slave (the co-processor's
// SpiSlaveTransport listening on link.socket_path, which the bridge connects to as a master),
// relays the socket messages of link/spi_socket_wire.hpp between them and enforces the link:
//
// - Timing. Transfer k of a busy period has its chip select on the emulator's wire at
//   s_k = s_{k-1} + period (sim_link::spi_transfer_duration_s + the gap: spi_transfer_period_s);
//   a busy period goes on while the last transfer said more follows (the PENDING bit of its
//   MOSI, or of its MISO: data ready), as the master's own running deadline does, so the socket
//   round trip through the bridge and timer latency do not accumulate. After an idle bus
//   transfer k starts at its SELECT's arrival, not before s_{k-1} + period (an early SELECT is
//   held). The transfer's MISO reaches the master, and its MOSI (DESELECT) the slave, no earlier
//   than s_k + spi_transfer_time_s, however fast either end clocks.
// - Impairments (sim_link::Impairments, MOSI with seed, MISO with seed + 1): loss drops a whole
//   transfer's data in that direction (the receiver gets an idle, all-zero transfer, and its
//   reassembler sees the segment missing); bit errors flip the transfer's bytes at the BER (the
//   receiver's CRC-32C drops the segment). The data-ready line is not the data: when a MISO's
//   PENDING bit was 1 and is 0 after the impairments, the bridge sends READY(1) right after it.
//   Delay and jitter are refused (a clocked bus has no per-transfer delay).
// - Validation. A message of an unknown type or wrong length, or one out of turn (SELECT while
//   selected, DESELECT while not, MISO without a SELECT waiting for it, READY other than 0/1)
//   ends the bridge with an error naming the end and the problem; what was accepted before is
//   still delivered, then both connections close.
//
// Not thread safe: use it from its io_context's thread.

#include <boost/asio/io_context.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "link/socket_lock.hpp"
#include "link/spi_socket_wire.hpp"
#include "link/spi_transport.hpp"
#include "sim_link/impairments.hpp"

namespace qlio::link {

struct SpiBridgeConfig {
  /// The bridge listens here for the master (created at construction, removed at close).
  std::string master_socket_path{};
  /// The slave's socket (link.socket_path, which the bridge connects to), the clock, the
  /// chip-select times, the gap and transfer_bytes; on_transfer and the queue sizes are unused.
  SpiTransportConfig link{};
  /// MOSI uses seed, MISO seed + 1. Delay and jitter are refused (std::invalid_argument).
  sim_link::ImpairmentConfig impairments{};
  double connect_timeout_s = 5.0;  ///< retry connecting to the slave this long
  double connect_retry_s = 0.02;   ///< between two attempts
};

struct SpiBridgeDirectionStats {
  uint64_t transfers = 0;  ///< transfers clocked (idle ones included)
  uint64_t segments = 0;   ///< transfers whose sender put a segment in (VALID set)
  uint64_t bytes = 0;      ///< bytes clocked this way
  uint64_t bits_flipped = 0;
  uint64_t transfers_corrupted = 0;  ///< forwarded with flipped bits
  uint64_t transfers_lost = 0;       ///< data dropped (the receiver got an idle transfer)
  uint64_t segments_corrupted = 0;   ///< of transfers_corrupted, those carrying a segment
  uint64_t segments_lost = 0;        ///< of transfers_lost, those carrying a segment
};

struct SpiBridgeStats {
  SpiBridgeDirectionStats mosi;  ///< master -> slave
  SpiBridgeDirectionStats miso;  ///< slave -> master
  uint64_t transfers = 0;        ///< transfers whose both halves crossed
  uint64_t ready_sent = 0;       ///< READY messages forwarded, the bridge's own included
  uint64_t ready_restored = 0;   ///< READY(1) the bridge sent for a PENDING bit lost on MISO
  double busy_s = 0.0;           ///< chip select asserted, summed over the transfers
};

/// One transfer as the emulator's wire saw it.
struct SpiBridgeTransfer {
  uint64_t index = 0;
  double t_select_s = 0.0;  ///< on-wire chip select, steady clock [s] (since its epoch)
  std::vector<uint8_t> mosi_sent, miso_sent;  ///< what the master / the slave clocked out
  std::vector<uint8_t> mosi, miso;            ///< what the slave / the master received
  bool mosi_lost = false, miso_lost = false;
  std::size_t mosi_bits_flipped = 0, miso_bits_flipped = 0;
  bool altered() const { return mosi_lost || miso_lost || mosi_bits_flipped || miso_bits_flipped; }
};

class SpiBridge {
 public:
  using TransferHook = std::function<void(const SpiBridgeTransfer&)>;
  /// The bridge ended: error empty when an end closed its connection, else what went wrong
  /// (e.g. "spi bridge: malformed message from the master: unknown message type 0x07").
  using DoneHandler = std::function<void(const std::string& error)>;

  /// Checks the config and listens on master_socket_path (which must not exist). Throws
  /// std::invalid_argument for a bad config (naming the field), std::system_error
  /// (LinkErrc::kDeviceError, naming the path and the OS error) when it cannot listen there.
  SpiBridge(boost::asio::io_context& io, const SpiBridgeConfig& config);
  ~SpiBridge();  ///< close()
  SpiBridge(const SpiBridge&) = delete;
  SpiBridge& operator=(const SpiBridge&) = delete;

  /// Called when a transfer's both halves crossed (captures, tests); set before start().
  void set_transfer_hook(TransferHook hook) { hook_ = std::move(hook); }
  /// Called once the slave is connected (the bridge is ready for the master).
  void set_connected_handler(std::function<void()> handler) { on_connected_ = std::move(handler); }
  void set_done_handler(DoneHandler handler) { on_done_ = std::move(handler); }
  /// Connects to the slave (retrying up to connect_timeout_s; then the bridge ends with an error
  /// naming the path) and accepts one master.
  void start();
  /// Closes both connections and the listening socket now. Idempotent.
  void close();

  const SpiBridgeStats& stats() const { return stats_; }
  bool slave_connected() const { return slave_.connected; }
  bool master_connected() const { return master_.connected; }
  bool ended() const { return ended_; }
  const std::string& error() const { return error_; }
  double transfer_s() const { return transfer_s_; }
  double period_s() const { return period_s_; }
  /// e.g. "spi:10M bridge master '/tmp/m.sock' <-> slave '/tmp/s.sock'"
  std::string describe() const;

 private:
  using Socket = boost::asio::local::stream_protocol::socket;
  struct Outgoing {
    double release_s = 0.0;
    std::vector<uint8_t> bytes;
  };
  struct Peer {
    Peer(boost::asio::io_context& io, std::size_t transfer_bytes, std::string name)
        : socket(io), timer(io), decoder(transfer_bytes), name(std::move(name)) {}
    Socket socket;
    boost::asio::steady_timer timer;
    SpiSocketDecoder decoder;
    std::string name;  ///< "master", "slave"
    std::vector<uint8_t> read_buffer = std::vector<uint8_t>(4096);
    std::deque<Outgoing> outgoing;
    bool connected = false;
    bool writing = false;
  };
  struct Pending {
    SpiBridgeTransfer record;
    double end_s = 0.0;
    bool mosi_done = false, miso_done = false;
  };

  double now_s() const;
  void try_connect();
  void on_slave_connected();
  void start_read(Peer& peer);
  void on_message(Peer& from, const SpiSocketMessage& message);
  void on_select();
  void on_deselect(std::vector<uint8_t> mosi);
  void on_miso(std::vector<uint8_t> miso);
  void on_ready(uint8_t level);
  /// Loss and bit errors of one direction; returns the bytes the receiver gets.
  std::vector<uint8_t> impair(sim_link::Impairments& impairments, SpiBridgeDirectionStats& stats,
                              const std::vector<uint8_t>& sent, bool& lost, std::size_t& flipped);
  void finish_front();
  void send(Peer& to, double release_s, uint8_t type, std::span<const uint8_t> body);
  void schedule_write(Peer& peer);
  /// The bridge ends: no more input is taken; the queued messages are still written, then both
  /// connections close and the done handler runs.
  void end(std::string error);
  void finish_if_drained();

  boost::asio::io_context& io_;
  SpiBridgeConfig config_;
  double transfer_s_, period_s_;
  boost::asio::local::stream_protocol::endpoint master_endpoint_, slave_endpoint_;
  boost::asio::local::stream_protocol::acceptor acceptor_;
  std::unique_ptr<SocketPathLock> path_lock_;  ///< ours while we listen (link/socket_lock.hpp)
  bool bound_ = false;
  Peer master_, slave_;
  boost::asio::steady_timer connect_timer_;
  double connect_deadline_s_ = 0.0;
  sim_link::Impairments mosi_impairments_, miso_impairments_;
  std::deque<Pending> pending_;   ///< transfers not yet finished, in order
  std::size_t miso_waiting_ = 0;  ///< pending_ entries (from the back) still waiting for MISO
  bool selected_ = false;         ///< the master's chip select as its messages say
  bool have_slot_ = false;
  bool busy_ = false;  ///< the last transfer said more follows (MOSI PENDING or data ready)
  double last_select_s_ = 0.0;  ///< on-wire chip select of the last transfer
  uint64_t next_index_ = 0;
  SpiBridgeStats stats_;
  TransferHook hook_;
  std::function<void()> on_connected_;
  DoneHandler on_done_;
  bool started_ = false, ending_ = false, ended_ = false, closed_ = false;
  std::string error_;
  std::shared_ptr<bool> alive_ = std::make_shared<bool>(true);
};

}  // namespace qlio::link
