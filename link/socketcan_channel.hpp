#pragma once
// A CanChannel over a Linux SocketCAN raw socket (PF_CAN, SOCK_RAW, CAN_RAW) on a real (can0) or
// virtual (vcan0) interface, driven by a boost::asio::posix::stream_descriptor.

#include <boost/asio/io_context.hpp>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "link/can_channel.hpp"

namespace qlio::link {

struct SocketCanConfig {
  std::string interface_name = "can0";
  /// CAN_RAW_FD_FRAMES: send and receive CAN FD frames (the interface must have the CAN FD MTU,
  /// 72). Without it, FD frames are refused on write and not received.
  bool fd = false;
  /// Received frames not yet read; frames arriving beyond that are dropped (counted).
  std::size_t max_queued_frames = 8192;
  /// The socket's receive buffer (SO_RCVBUF, or SO_RCVBUFFORCE where permitted; best effort):
  /// the kernel's default (~200 kB, ~250 frames) overflows under a burst that vcan delivers at
  /// once, e.g. the 715 frames of a 5000-byte classic ISO-TP message.
  int receive_buffer_bytes = 4 << 20;
  /// A write the interface refuses for a full transmit queue (ENOBUFS) is retried after this.
  double enobufs_retry_s = 200e-6;
};

/// A bound raw CAN socket on the interface, the channel's (CAN_RAW_FD_FRAMES with config.fd);
/// throws like SocketCanChannel's constructor. For other drivers on the same interface (the kernel
/// ISO-TP transport's frame counter).
int open_can_raw_socket(const SocketCanConfig& config);

/// std::system_error (LinkErrc::kDeviceError) "<interface>: <what>: <OS error> (<hint>)".
[[noreturn]] void throw_can_os_error(const std::string& interface_name, const std::string& what,
                                     int os_errno, const std::string& hint = {});

/// Not thread safe: use it from the io_context's thread. Handlers never run inside the call that
/// starts the operation. The socket receives every frame on the interface except its own (the
/// CAN_RAW defaults), no filter; error frames and RTR frames are skipped and counted. A read's
/// t_s is the steady clock (CLOCK_MONOTONIC) at reception, in seconds. Writes complete when the
/// kernel took the frame (queued for the interface).
class SocketCanChannel final : public CanChannel {
 public:
  /// Opens and binds the socket. Throws std::system_error (LinkErrc::kDeviceError) naming the
  /// interface and the OS error: "can0: cannot open a CAN socket: Address family not supported by
  /// protocol (is the can/can-raw kernel module loaded?)", "vcan0: no such network interface: ...",
  /// "can0: not CAN FD capable (MTU 16)", ...
  SocketCanChannel(boost::asio::io_context& io, SocketCanConfig config);
  ~SocketCanChannel() override;  ///< close()
  SocketCanChannel(const SocketCanChannel&) = delete;
  SocketCanChannel& operator=(const SocketCanChannel&) = delete;

  /// kMalformedFrame for an invalid frame, kDeviceError for an FD frame without config.fd or a
  /// write the kernel refuses, kClosed after close().
  void async_write(const CanFrame& frame, WriteHandler handler) override;
  /// std::errc::operation_in_progress if a read is already pending.
  void async_read(ReadHandler handler) override;
  void close() override;
  bool fd_capable() const override;
  std::string describe() const override;  ///< "socketcan:<interface>"

  uint64_t frames_skipped() const;  ///< error frames and RTR frames received
  uint64_t frames_dropped() const;  ///< queue full, or a read of an unexpected size

  class Impl;  ///< shared with the handlers it starts

 private:
  std::shared_ptr<Impl> impl_;
};

}  // namespace qlio::link
