#include "link/kernel_isotp_transport.hpp"

#include <fmt/format.h>
#include <linux/can.h>
#include <linux/can/isotp.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/socket.h>

#include <array>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/post.hpp>
#include <cerrno>
#include <deque>
#include <optional>
#include <system_error>
#include <utility>

#include "link/errors.hpp"
#include "link/message_inbox.hpp"
#include "link/socketcan_channel.hpp"

namespace qlio::link {
namespace {

using Descriptor = boost::asio::posix::stream_descriptor;
constexpr std::size_t kMaxQueuedMessages = 1024;

uint32_t kernel_id(uint32_t id, bool extended) { return extended ? (id | CAN_EFF_FLAG) : id; }

void set_option(int fd, int level, int name, const void* value, socklen_t size,
                const std::string& iface, const char* what) {
  if (::setsockopt(fd, level, name, value, size) != 0) {
    throw_can_os_error(iface, fmt::format("cannot set {}", what), errno);
  }
}

/// The bound can-isotp socket for the config (a descriptor, closed if this throws).
void open_isotp_socket(Descriptor& descriptor, const KernelIsoTpConfig& config) {
  const std::string& iface = config.interface_name;
  const IsoTpConfig& c = config.isotp;
  const int fd = ::socket(PF_CAN, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_ISOTP);
  if (fd < 0) {
    throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                            kernel_isotp_socket_error(iface, errno));
  }
  descriptor.assign(fd);
  can_isotp_options options{};
  options.flags = c.padding ? CAN_ISOTP_TX_PADDING : 0;
  options.txpad_content = c.padding.value_or(CAN_ISOTP_DEFAULT_PAD_CONTENT);
  options.rxpad_content = CAN_ISOTP_DEFAULT_PAD_CONTENT;
  // frame_txtime 0: the kernel's default N_As of 50 us between frames (on vcan, where nothing
  // paces, this keeps a burst of CFs from overrunning slower readers).
  set_option(fd, SOL_CAN_ISOTP, CAN_ISOTP_OPTS, &options, sizeof(options), iface,
             "the ISO-TP options");
  can_isotp_fc_options fc{};
  fc.bs = c.block_size;
  fc.stmin = encode_st_min(c.st_min_us);
  set_option(fd, SOL_CAN_ISOTP, CAN_ISOTP_RECV_FC, &fc, sizeof(fc), iface,
             "the ISO-TP flow control options");
  if (c.fd) {
    can_isotp_ll_options ll{};
    ll.mtu = CANFD_MTU;
    ll.tx_dl = c.tx_dl;
    ll.tx_flags = c.brs ? CANFD_BRS : 0;
    set_option(fd, SOL_CAN_ISOTP, CAN_ISOTP_LL_OPTS, &ll, sizeof(ll), iface,
               "the CAN FD link layer options");
  }
  const unsigned index = iface.size() < IFNAMSIZ ? ::if_nametoindex(iface.c_str()) : 0;
  if (index == 0) {
    throw_can_os_error(iface, "no such network interface",
                       iface.size() < IFNAMSIZ ? errno : ENAMETOOLONG);
  }
  sockaddr_can address{};
  address.can_family = AF_CAN;
  address.can_ifindex = static_cast<int>(index);
  address.can_addr.tp.tx_id = kernel_id(c.tx_id, c.extended_id);
  address.can_addr.tp.rx_id = kernel_id(c.rx_id, c.extended_id);
  if (::bind(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)) != 0) {
    throw_can_os_error(iface, "cannot bind the ISO-TP socket", errno,
                       c.fd ? "CAN FD needs the interface's MTU to be 72" : "");
  }
}

/// A raw socket that sees only our two ids: it counts what crossed the interface.
int open_counter_socket(const KernelIsoTpConfig& config) {
  const int fd = open_can_raw_socket(
      SocketCanConfig{.interface_name = config.interface_name, .fd = config.isotp.fd});
  const uint32_t mask = config.isotp.extended_id ? (CAN_EFF_FLAG | CAN_EFF_MASK)
                                                 : (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK);
  const std::array<can_filter, 2> filters = {
      can_filter{kernel_id(config.isotp.tx_id, config.isotp.extended_id), mask},
      can_filter{kernel_id(config.isotp.rx_id, config.isotp.extended_id), mask}};
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters.data(),
                   static_cast<socklen_t>(sizeof(filters))) != 0) {
    const int error = errno;
    ::close(fd);
    throw_can_os_error(config.interface_name, "cannot set the frame counter's filter", error);
  }
  return fd;
}

/// A kernel error of the socket, as the project's code; whether it ends a send (else a reception).
std::pair<std::error_code, bool> classify(int os_errno) {
  switch (os_errno) {
    case ECOMM:
      return {LinkErrc::kTimeoutBs, true};
    case EMSGSIZE:
      return {LinkErrc::kOverflow, true};
    case ETIMEDOUT:
      return {LinkErrc::kTimeoutCr, false};
    case EILSEQ:
      return {LinkErrc::kWrongSequence, false};
    case EBADMSG:
      return {LinkErrc::kMalformedFrame, false};
    default:
      return {LinkErrc::kDeviceError, false};
  }
}

}  // namespace

std::string kernel_isotp_socket_error(const std::string& interface_name, int os_errno) {
  if (os_errno == EPROTONOSUPPORT) {
    return fmt::format("{}: kernel has no can-isotp (modprobe can-isotp)", interface_name);
  }
  const std::string hint =
      os_errno == EAFNOSUPPORT ? " (is the can kernel module loaded?)" : std::string();
  return fmt::format("{}: cannot open a CAN socket: {}{}", interface_name,
                     std::generic_category().message(os_errno), hint);
}

class KernelIsoTpTransport::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, KernelIsoTpConfig config)
      : io_(io),
        config_(std::move(config)),
        counter_(io, open_counter_socket(config_)),
        socket_(io),
        inbox_(io, kMaxQueuedMessages),
        buffer_(config_.isotp.max_message_bytes + 1) {
    open_isotp_socket(socket_, config_);
  }

  void start() {
    read_next();
    count_frames_when_readable();
  }

  void async_send(Bytes message, SendHandler handler) {
    if (closed_) {
      post(std::move(handler), LinkErrc::kClosed);
      return;
    }
    queue_.push_back({std::move(message), std::move(handler)});
    start_send();
  }

  void async_receive(ReceiveHandler handler) {
    inbox_.async_receive(std::move(handler), closed_, {});
  }

  void close(std::error_code reason) {
    if (closed_) return;
    closed_ = true;
    boost::system::error_code ignored;
    socket_.close(ignored);
    counter_.close(ignored);
    if (active_) post(std::move(active_->handler), reason);
    active_.reset();
    for (Send& send : queue_) post(std::move(send.handler), reason);
    queue_.clear();
    inbox_.fail_pending(reason);
    inbox_.clear();
  }

  TransportStats stats() {
    count_frames();  // what reached the counter up to now
    return stats_;
  }

  std::string describe() const {
    const IsoTpConfig& c = config_.isotp;
    return fmt::format("kernel-isotp:{} tx=0x{:X} rx=0x{:X}{} tx_dl={}", config_.interface_name,
                       c.tx_id, c.rx_id, c.fd ? " fd" : "", c.fd ? c.tx_dl : 8);
  }

 private:
  struct Send {
    Bytes message;
    SendHandler handler;
  };

  void post(SendHandler handler, std::error_code result) {
    boost::asio::post(io_, [handler = std::move(handler), result] { handler(result); });
  }

  void start_send() {
    while (!active_ && !queue_.empty() && !closed_) {
      Send next = std::move(queue_.front());
      queue_.pop_front();
      if (next.message.size() > config_.isotp.max_message_bytes) {
        ++stats_.messages_failed;
        post(std::move(next.handler), LinkErrc::kMessageTooLarge);
        continue;
      }
      active_ = std::move(next);
      write_active();
    }
  }

  /// One write(2) per message; EAGAIN (the transmitter is still busy) waits for writability.
  void write_active() {
    socket_.async_write_some(
        boost::asio::buffer(active_->message),
        [self = shared_from_this()](boost::system::error_code ec, std::size_t n) {
          if (self->closed_ || !self->active_) return;
          if (ec || n != self->active_->message.size()) {
            self->finish_send(ec ? classify(ec.value()).first : LinkErrc::kDeviceError);
            return;
          }
          self->wait_tx_done();
        });
  }

  /// The kernel took the message; the socket is writable again when its transmitter is idle.
  void wait_tx_done() {
    socket_.async_wait(
        Descriptor::wait_write, [self = shared_from_this()](boost::system::error_code ec) {
          if (self->closed_ || !self->active_) return;
          if (ec) {
            self->finish_send(LinkErrc::kDeviceError);
            return;
          }
          int error = 0;
          socklen_t size = sizeof(error);
          ::getsockopt(self->socket_.native_handle(), SOL_SOCKET, SO_ERROR, &error, &size);
          if (error != 0) {
            self->on_socket_error(error);
            if (!self->active_) return;
          }
          self->finish_send({});
        });
  }

  void finish_send(std::error_code result) {
    if (!active_) return;
    if (result) {
      ++stats_.messages_failed;
    } else {
      ++stats_.messages_sent;
      stats_.payload_bytes_sent += active_->message.size();
    }
    post(std::move(active_->handler), result);
    active_.reset();
    start_send();
  }

  /// A pending error of the socket (sk_err): it ends the active send or a reception.
  void on_socket_error(int os_errno) {
    const auto [error, of_send] = classify(os_errno);
    if (of_send && active_) {
      finish_send(error);
    } else {
      ++stats_.messages_failed;
    }
  }

  void read_next() {
    socket_.async_read_some(boost::asio::buffer(buffer_), [self = shared_from_this()](
                                                              boost::system::error_code ec,
                                                              std::size_t n) {
      if (self->closed_) return;
      if (ec == boost::asio::error::operation_aborted || ec == boost::asio::error::bad_descriptor) {
        return;
      }
      if (ec) {
        self->on_socket_error(ec.value());  // a failed reception (or send): read on
      } else if (n > self->config_.isotp.max_message_bytes) {
        ++self->stats_.messages_failed;  // larger than we accept: dropped
      } else {
        self->inbox_.deliver(Bytes(self->buffer_.begin(), self->buffer_.begin() + n), self->stats_);
      }
      self->read_next();
    });
  }

  void count_frames_when_readable() {
    counter_.async_wait(Descriptor::wait_read,
                        [self = shared_from_this()](boost::system::error_code ec) {
                          if (ec || self->closed_) return;
                          self->count_frames();
                          self->count_frames_when_readable();
                        });
  }

  /// Reads every frame waiting at the counter socket.
  void count_frames() {
    if (closed_) return;
    canfd_frame frame{};
    for (;;) {
      const ssize_t n = ::recv(counter_.native_handle(), &frame, sizeof(frame), MSG_DONTWAIT);
      if (n != static_cast<ssize_t>(CAN_MTU) && n != static_cast<ssize_t>(CANFD_MTU)) return;
      const uint32_t id = frame.can_id & (config_.isotp.extended_id ? CAN_EFF_MASK : CAN_SFF_MASK);
      if (id == config_.isotp.tx_id) {
        ++stats_.frames_sent;
        stats_.wire_bytes_sent += frame.len;
      } else if (id == config_.isotp.rx_id) {
        ++stats_.frames_received;
        stats_.wire_bytes_received += frame.len;
      }
    }
  }

  boost::asio::io_context& io_;
  KernelIsoTpConfig config_;
  Descriptor counter_;  ///< first: bound before the ISO-TP socket can send
  Descriptor socket_;
  MessageInbox inbox_;
  Bytes buffer_;
  std::deque<Send> queue_;
  std::optional<Send> active_;
  TransportStats stats_;
  bool closed_ = false;
};

KernelIsoTpTransport::KernelIsoTpTransport(boost::asio::io_context& io, KernelIsoTpConfig config) {
  validate(config.isotp);
  impl_ = std::make_shared<Impl>(io, std::move(config));
  impl_->start();
}

KernelIsoTpTransport::~KernelIsoTpTransport() { close(); }

void KernelIsoTpTransport::async_send(Bytes message, SendHandler handler) {
  impl_->async_send(std::move(message), std::move(handler));
}

void KernelIsoTpTransport::async_receive(ReceiveHandler handler) {
  impl_->async_receive(std::move(handler));
}

void KernelIsoTpTransport::close() { impl_->close(LinkErrc::kClosed); }

TransportStats KernelIsoTpTransport::stats() const { return impl_->stats(); }

std::string KernelIsoTpTransport::describe() const { return impl_->describe(); }

}  // namespace qlio::link
