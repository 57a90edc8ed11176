#pragma once
// A userspace CAN bus for machines without SocketCAN (no vcan): a server on a Unix stream socket
// where every client connection is a bus node. The server runs a sim_link::CanBusModel on the
// steady clock: a frame a client writes is submitted at its arrival, the model arbitrates and
// times the bus, and the frame is delivered to every other client when its transmission ends
// (steady_timer), so bit rate and arbitration hold in real time. Records: link/can_bus_wire.hpp.
// Clients: CanBusClientChannel (link/can_bus_client.hpp).
//
// It lives in link/ (not sim_link/) because it is a driver: Asio and sockets around the sans-IO
// model. link/ already depends on sim_link/, so the dependency stays one-way.

#include <boost/asio/io_context.hpp>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "link/can_frame.hpp"
#include "link/real_time_can_bus.hpp"
#include "sim_link/can_bus_model.hpp"

namespace qlio::link {

struct CanBusServerConfig {
  std::string socket_path{};     ///< Unix socket path (at most 107 bytes)
  sim_link::CanBusConfig bus{};  ///< rates, stuffing model, classic or FD
  /// Delivery records waiting for one slow client; beyond, its deliveries are dropped (counted),
  /// like a receiver whose buffer overflows (the bus and the other clients are not affected).
  std::size_t max_queued_deliveries = 8192;
};

/// One frame as it crossed the bus (node: the sending client, accept order from 0; times since
/// the server started; t_end_ns on the steady clock, as in the delivery records).
using CanBusServerRecord = RealTimeCanDelivery;

struct CanBusServerStats {
  uint64_t clients_accepted = 0;
  uint64_t clients_disconnected = 0;  ///< closed by the client, or on an error
  uint64_t records_rejected = 0;      ///< invalid frame records (their connection is closed)
  uint64_t deliveries_dropped = 0;    ///< not queued for a client that was too far behind
  sim_link::CanBusStats bus;          ///< frames, bits, busy time; frames of departed nodes
};

/// Not thread safe: use it from its io_context's thread (or before that runs / after it stopped).
/// A client's record that is not a valid frame for this bus (malformed, or CAN FD on a classic
/// bus) closes that client's connection. A client that disconnects leaves the bus: its queued
/// frames are dropped, a frame of it already on the wire still reaches the others.
class CanBusServer {
 public:
  /// Called for every frame when its transmission ends, before it is delivered (captures:
  /// CanPcapWriter::write_ns(record.t_end_ns, record.frame)). Exceptions propagate out of run().
  using CaptureHook = std::function<void(const CanBusServerRecord&)>;

  /// Listens on config.socket_path; a stale socket file there (nothing accepting) is replaced.
  /// Throws std::invalid_argument for an invalid bus config, std::system_error
  /// (LinkErrc::kDeviceError) naming the path when it cannot listen (in use, not a socket, ...).
  CanBusServer(boost::asio::io_context& io, CanBusServerConfig config);
  ~CanBusServer();  ///< close()
  CanBusServer(const CanBusServer&) = delete;
  CanBusServer& operator=(const CanBusServer&) = delete;

  void set_capture_hook(CaptureHook hook);
  /// Stops listening, closes every connection and removes the socket file. Idempotent.
  void close();

  std::size_t client_count() const;
  CanBusServerStats stats() const;
  const std::string& socket_path() const;
  /// Seconds since the server started (the model's time axis).
  double now_s() const;
  /// e.g. "canbus-server:/tmp/bus.sock can:500k"
  std::string describe() const;

  class Impl;  ///< shared with the handlers it starts

 private:
  std::shared_ptr<Impl> impl_;
};

}  // namespace qlio::link
