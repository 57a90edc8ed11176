#pragma once

#include <functional>
#include <string>
#include <system_error>

#include "link/can_frame.hpp"

namespace qlio::link {

/// Frame-level access to one CAN bus node (SocketCAN raw socket, the userspace CAN bus client, an
/// in-process test bus), driven by a Boost.Asio io_context like Transport. ISO-TP runs on top.
class CanChannel {
 public:
  using WriteHandler = std::function<void(std::error_code)>;
  /// A received frame and its time [s] on the channel's clock (the bus's on-wire time where the
  /// backend knows it, else the receive time).
  using ReadHandler = std::function<void(std::error_code, const CanFrame&, double t_s)>;

  virtual ~CanChannel() = default;

  /// Queues one frame; frames go out in the order written. The handler runs once the frame was
  /// handed to the bus (or with the error that prevented it), which can be long before it is on
  /// the wire when the bus is busy (see set_tx_confirm_handler).
  virtual void async_write(const CanFrame& frame, WriteHandler handler) = 0;
  /// Waits for the next frame on the bus (frames from other nodes only; no receive filter: the
  /// caller filters by id). One read may be pending at a time; frames arriving with none pending
  /// are queued.
  virtual void async_read(ReadHandler handler) = 0;
  /// Cancels pending operations (handlers run with LinkErrc::kClosed). Idempotent.
  virtual void close() = 0;
  /// The frame a write handed to the bus ended on the wire (t_s on the read handler's clock).
  using TxConfirmHandler = std::function<void(const CanFrame&, double t_s)>;
  /// Asks for a transmit confirmation of every frame this node writes, in write order (one
  /// handler per channel; a later call replaces it). False where the backend has none (then a
  /// write's completion is all the sender knows).
  virtual bool set_tx_confirm_handler(TxConfirmHandler handler) {
    (void)handler;
    return false;
  }
  /// True when the channel can carry CAN FD frames.
  virtual bool fd_capable() const = 0;
  virtual std::string describe() const = 0;
};

}  // namespace qlio::link
