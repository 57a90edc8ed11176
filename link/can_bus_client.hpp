#pragma once
// A node on the userspace CAN bus: a CanChannel over a Unix stream socket to a CanBusServer
// (records: link/can_bus_wire.hpp).

#include <boost/asio/io_context.hpp>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "link/can_channel.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::link {

struct CanBusClientConfig {
  std::string socket_path{};  ///< the server's socket
  /// The node sends and accepts CAN FD frames; set it only on a CAN FD bus (the server closes
  /// the connection of a client that sends FD frames to a classic bus).
  bool fd_capable = false;
  /// Received frames not yet read; frames arriving beyond that are dropped (counted).
  std::size_t max_queued_frames = 8192;
  /// A write completes once fewer than this many of the node's frames written up to it (itself
  /// included) are still waiting for the bus (not yet confirmed by the server), like the
  /// transmit queue of a Linux CAN interface (txqueuelen, 10 there): a sender that waits for
  /// each write never has more than this many frames at the bus (its flow control frames wait
  /// behind at most that many of its frames); 1: one frame at a time, each written once the
  /// previous one crossed. Larger than Linux's because a loaded machine delays the round trip
  /// through the server by milliseconds, which must not idle the bus. At least 1. The default
  /// is the virtual-time link's too (sim_link::IsoTpConfig::tx_window_frames).
  std::size_t tx_window_frames = sim_link::kCanTxWindowFrames;
};

/// Not thread safe: use it from the io_context's thread. Handlers never run inside the call that
/// starts the operation. A write completes once its record was written to the socket (the server
/// queues it on the bus) and fewer than tx_window_frames frames up to it wait for the bus; the
/// transmit confirmation handler, if set, runs when the server reports the frame's end on the
/// wire (t_s like a read's); reads complete with the frames the other nodes
/// sent and their on-wire time t_s = the record's t_end_ns * 1e-9, seconds of the steady clock
/// (CLOCK_MONOTONIC). The server closing the connection ends reads and writes with
/// LinkErrc::kClosed.
class CanBusClientChannel final : public CanChannel {
 public:
  /// Connects (synchronously) to config.socket_path. Throws std::system_error
  /// (LinkErrc::kDeviceError) naming the path when nothing listens there, std::invalid_argument
  /// for a tx_window_frames of 0.
  CanBusClientChannel(boost::asio::io_context& io, CanBusClientConfig config);
  ~CanBusClientChannel() override;  ///< close()
  CanBusClientChannel(const CanBusClientChannel&) = delete;
  CanBusClientChannel& operator=(const CanBusClientChannel&) = delete;

  /// kMalformedFrame for an invalid frame, kDeviceError for an FD frame without fd_capable,
  /// kClosed after close() or once the server went away.
  void async_write(const CanFrame& frame, WriteHandler handler) override;
  /// std::errc::operation_in_progress if a read is already pending.
  void async_read(ReadHandler handler) override;
  void close() override;
  bool set_tx_confirm_handler(TxConfirmHandler handler) override;  ///< true
  bool fd_capable() const override;
  std::string describe() const override;  ///< "canbus:<socket path>"

  /// Frames received while max_queued_frames were waiting, and malformed delivery records.
  uint64_t frames_dropped() const;

  class Impl;  ///< shared with the handlers it starts

 private:
  std::shared_ptr<Impl> impl_;
};

}  // namespace qlio::link
