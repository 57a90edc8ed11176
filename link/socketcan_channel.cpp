#include "link/socketcan_channel.hpp"

#include <fmt/format.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <deque>
#include <optional>
#include <system_error>
#include <utility>

#include "common/steady_clock.hpp"
#include "link/errors.hpp"
#include "link/frame_inbox.hpp"

namespace qlio::link {

void throw_can_os_error(const std::string& interface_name, const std::string& what, int os_errno,
                        const std::string& hint) {
  std::string message =
      fmt::format("{}: {}: {}", interface_name, what, std::generic_category().message(os_errno));
  if (!hint.empty()) message += " (" + hint + ")";
  throw std::system_error(make_error_code(LinkErrc::kDeviceError), message);
}

namespace {

void throw_os_error(const std::string& interface_name, const std::string& what, int os_errno,
                    const std::string& hint = {}) {
  throw_can_os_error(interface_name, what, os_errno, hint);
}

/// Closes the descriptor unless released (the constructor's error paths).
class FdGuard {
 public:
  explicit FdGuard(int fd) : fd_(fd) {}
  ~FdGuard() {
    if (fd_ >= 0) ::close(fd_);
  }
  FdGuard(const FdGuard&) = delete;
  FdGuard& operator=(const FdGuard&) = delete;
  int get() const { return fd_; }
  int release() { return std::exchange(fd_, -1); }

 private:
  int fd_;
};

}  // namespace

int open_can_raw_socket(const SocketCanConfig& config) {
  const std::string& name = config.interface_name;
  FdGuard fd(::socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW));
  if (fd.get() < 0) {
    throw_os_error(name, "cannot open a CAN socket", errno,
                   "is the can/can-raw kernel module loaded?");
  }
  const unsigned index = name.size() < IFNAMSIZ ? ::if_nametoindex(name.c_str()) : 0;
  if (index == 0) {
    throw_os_error(name, "no such network interface", name.size() < IFNAMSIZ ? errno : ENAMETOOLONG,
                   "a virtual bus: ip link add dev " + name + " type vcan; ip link set up " + name);
  }
  if (config.fd) {
    ifreq request{};
    std::memcpy(request.ifr_name, name.c_str(), name.size());
    if (::ioctl(fd.get(), SIOCGIFMTU, &request) != 0) {
      throw_os_error(name, "cannot read the MTU", errno);
    }
    if (request.ifr_mtu != static_cast<int>(CANFD_MTU)) {
      throw std::system_error(
          make_error_code(LinkErrc::kDeviceError),
          fmt::format("{}: not CAN FD capable (MTU {})", name, request.ifr_mtu));
    }
    const int enable = 1;
    if (::setsockopt(fd.get(), SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &enable, sizeof(enable)) != 0) {
      throw_os_error(name, "cannot enable CAN FD frames", errno);
    }
  }
  if (config.receive_buffer_bytes > 0) {
    const int bytes = config.receive_buffer_bytes;
    if (::setsockopt(fd.get(), SOL_SOCKET, SO_RCVBUFFORCE, &bytes, sizeof(bytes)) != 0) {
      ::setsockopt(fd.get(), SOL_SOCKET, SO_RCVBUF, &bytes, sizeof(bytes));  // capped by rmem_max
    }
  }
  sockaddr_can address{};
  address.can_family = AF_CAN;
  address.can_ifindex = static_cast<int>(index);
  if (::bind(fd.get(), reinterpret_cast<const sockaddr*>(&address), sizeof(address)) != 0) {
    throw_os_error(name, "cannot bind the CAN socket", errno);
  }
  return fd.release();
}

namespace {

/// The kernel's frame for ours; returns the bytes to write (CAN_MTU or CANFD_MTU).
std::size_t to_kernel(const CanFrame& frame, canfd_frame& out) {
  out = canfd_frame{};
  out.can_id = frame.extended ? (frame.id | CAN_EFF_FLAG) : frame.id;
  out.len = frame.len;
  std::copy(frame.data.begin(), frame.data.begin() + frame.len, out.data);
  if (!frame.fd) return CAN_MTU;  // struct can_frame: can_id, len, padding, reserved, data[8]
  out.flags = static_cast<uint8_t>(CANFD_FDF | (frame.brs ? CANFD_BRS : 0));
  return CANFD_MTU;
}

/// Ours for the kernel's n bytes; nullopt for error and RTR frames.
std::optional<CanFrame> from_kernel(const canfd_frame& in, std::size_t n) {
  if ((in.can_id & (CAN_ERR_FLAG | CAN_RTR_FLAG)) != 0) return std::nullopt;
  CanFrame frame;
  frame.extended = (in.can_id & CAN_EFF_FLAG) != 0;
  frame.id = in.can_id & (frame.extended ? CAN_EFF_MASK : CAN_SFF_MASK);
  frame.fd = n == CANFD_MTU;
  frame.brs = frame.fd && (in.flags & CANFD_BRS) != 0;
  frame.len = std::min<uint8_t>(in.len, frame.fd ? CANFD_MAX_DLEN : CAN_MAX_DLEN);
  std::copy(in.data, in.data + frame.len, frame.data.begin());
  return frame;
}

struct PendingWrite {
  canfd_frame frame{};
  std::size_t bytes = 0;
  CanChannel::WriteHandler handler;
};

using common::steady_now_s;

}  // namespace

class SocketCanChannel::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, SocketCanConfig config)
      : io_(io),
        config_(std::move(config)),
        descriptor_(io, open_can_raw_socket(config_)),
        retry_timer_(io),
        inbox_(io, config_.max_queued_frames) {}

  void start_read();
  void write(const CanFrame& frame, WriteHandler handler);
  void read(ReadHandler handler);
  void close();

  boost::asio::io_context& io_;
  SocketCanConfig config_;
  boost::asio::posix::stream_descriptor descriptor_;
  boost::asio::steady_timer retry_timer_;
  std::deque<PendingWrite> writes_;  ///< front: being written
  bool writing_ = false;
  canfd_frame read_buffer_{};
  FrameInbox inbox_;
  bool closed_ = false;
  uint64_t frames_skipped_ = 0;
  uint64_t frames_dropped_ = 0;

 private:
  std::error_code check(const CanFrame& frame) const;
  void start_write();
  void on_written(const boost::system::error_code& ec, std::size_t n);
  void finish_write(std::error_code result);
  void on_read(std::size_t n);
};

std::error_code SocketCanChannel::Impl::check(const CanFrame& frame) const {
  if (closed_) return LinkErrc::kClosed;
  if (!is_valid(frame)) return LinkErrc::kMalformedFrame;
  if (frame.fd && !config_.fd) return LinkErrc::kDeviceError;
  return {};
}

void SocketCanChannel::Impl::write(const CanFrame& frame, WriteHandler handler) {
  if (const std::error_code refused = check(frame)) {
    boost::asio::post(io_, [handler = std::move(handler), refused] { handler(refused); });
    return;
  }
  PendingWrite pending;
  pending.bytes = to_kernel(frame, pending.frame);
  pending.handler = std::move(handler);
  writes_.push_back(std::move(pending));
  start_write();
}

void SocketCanChannel::Impl::start_write() {
  if (writing_ || writes_.empty() || closed_) return;
  writing_ = true;
  // One write(2) per frame: a raw CAN socket takes a whole frame or none.
  descriptor_.async_write_some(
      boost::asio::buffer(&writes_.front().frame, writes_.front().bytes),
      [self = shared_from_this()](boost::system::error_code ec, std::size_t n) {
        self->on_written(ec, n);
      });
}

void SocketCanChannel::Impl::on_written(const boost::system::error_code& ec, std::size_t n) {
  writing_ = false;
  if (closed_) return;  // close() completed the queue
  if (ec == boost::system::errc::no_buffer_space) {
    writing_ = true;  // the interface's queue is full: try the same frame again shortly
    retry_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(config_.enobufs_retry_s)));
    retry_timer_.async_wait([self = shared_from_this()](boost::system::error_code timer_ec) {
      self->writing_ = false;
      if (!timer_ec && !self->closed_) self->start_write();
    });
    return;
  }
  const bool whole = !ec && n == writes_.front().bytes;
  finish_write(whole ? std::error_code() : std::error_code(LinkErrc::kDeviceError));
}

void SocketCanChannel::Impl::finish_write(std::error_code result) {
  WriteHandler handler = std::move(writes_.front().handler);
  writes_.pop_front();
  handler(result);
  start_write();
}

void SocketCanChannel::Impl::start_read() {
  descriptor_.async_read_some(
      boost::asio::buffer(&read_buffer_, sizeof(read_buffer_)),
      [self = shared_from_this()](boost::system::error_code ec, std::size_t n) {
        if (self->closed_) return;
        if (ec) {
          self->close();
          return;
        }
        self->on_read(n);
        if (!self->closed_) self->start_read();
      });
}

void SocketCanChannel::Impl::on_read(std::size_t n) {
  if (n != CAN_MTU && n != CANFD_MTU) {
    frames_dropped_ += 1;
    return;
  }
  const std::optional<CanFrame> frame = from_kernel(read_buffer_, n);
  if (!frame) {
    frames_skipped_ += 1;
    return;
  }
  if (!inbox_.deliver(*frame, steady_now_s())) frames_dropped_ += 1;
}

void SocketCanChannel::Impl::read(ReadHandler handler) {
  inbox_.read(std::move(handler), closed_ ? std::error_code(LinkErrc::kClosed) : std::error_code());
}

void SocketCanChannel::Impl::close() {
  if (closed_) return;
  closed_ = true;
  boost::system::error_code ignored;
  retry_timer_.cancel();
  descriptor_.close(ignored);
  for (PendingWrite& pending : writes_) {
    boost::asio::post(io_, [handler = std::move(pending.handler)] { handler(LinkErrc::kClosed); });
  }
  writes_.clear();
  inbox_.close(LinkErrc::kClosed);
}

SocketCanChannel::SocketCanChannel(boost::asio::io_context& io, SocketCanConfig config)
    : impl_(std::make_shared<Impl>(io, std::move(config))) {
  impl_->start_read();
}

SocketCanChannel::~SocketCanChannel() { close(); }

void SocketCanChannel::async_write(const CanFrame& frame, WriteHandler handler) {
  impl_->write(frame, std::move(handler));
}

void SocketCanChannel::async_read(ReadHandler handler) { impl_->read(std::move(handler)); }

void SocketCanChannel::close() { impl_->close(); }

bool SocketCanChannel::fd_capable() const { return impl_->config_.fd; }

std::string SocketCanChannel::describe() const {
  return "socketcan:" + impl_->config_.interface_name;
}

uint64_t SocketCanChannel::frames_skipped() const { return impl_->frames_skipped_; }

uint64_t SocketCanChannel::frames_dropped() const { return impl_->frames_dropped_; }

}  // namespace qlio::link
