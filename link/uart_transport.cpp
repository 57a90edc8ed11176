#include "link/uart_transport.hpp"

#include <unistd.h>

#include <algorithm>
#include <array>
#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <stdexcept>
#include <system_error>

#include "link/errors.hpp"
#include "link/pty_pair.hpp"

namespace qlio::link {
namespace {

constexpr std::array<uint32_t, 30> kStandardBauds = {
    50,     75,     110,     134,     150,     200,     300,     600,     1200,    1800,
    2400,   4800,   9600,    19200,   38400,   57600,   115200,  230400,  460800,  500000,
    576000, 921600, 1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000};

void check_config(const UartTransportConfig& config) {
  if (!is_standard_baud(config.baud_bps)) {
    throw std::invalid_argument("uart " + config.device_path + ": " +
                                std::to_string(config.baud_bps) +
                                " baud is not a standard termios rate (e.g. 115200, 230400, "
                                "460800, 921600, 1000000, ..., 4000000)");
  }
  if (config.pacing_chunk_bytes == 0 || config.read_buffer_bytes == 0) {
    throw std::invalid_argument("uart " + config.device_path +
                                ": pacing_chunk_bytes and read_buffer_bytes must be > 0");
  }
}

[[noreturn]] void throw_device_error(const UartTransportConfig& config, const std::string& what,
                                     const boost::system::error_code& ec) {
  throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                          "uart " + config.device_path + ": " + what + ": " + ec.message());
}

/// What a read or write error means for the link: the other end went away (EOF; EIO or EPIPE on
/// a pty whose other side closed) or the device failed.
std::error_code device_link_error(const boost::system::error_code& ec) {
  if (ec == boost::asio::error::eof || ec.value() == EIO || ec.value() == EPIPE) {
    return LinkErrc::kClosed;
  }
  return LinkErrc::kDeviceError;
}

}  // namespace

bool is_standard_baud(uint32_t baud_bps) {
  return std::find(kStandardBauds.begin(), kStandardBauds.end(), baud_bps) != kStandardBauds.end();
}

double uart_wire_time_s(std::size_t bytes, uint32_t baud_bps) {
  return static_cast<double>(kUartBitsPerByte) * static_cast<double>(bytes) /
         static_cast<double>(baud_bps);
}

UartTransport::UartTransport(boost::asio::io_context& io, UartTransportConfig config)
    : io_(io),
      config_(std::move(config)),
      port_(io),
      pace_timer_(io),
      deframer_(UartDeframerConfig{.max_payload_bytes = config_.max_message_bytes}),
      inbox_(io, config_.max_queued_messages) {
  check_config(config_);
  boost::system::error_code ec;
  port_.open(config_.device_path, ec);
  if (ec) throw_device_error(config_, "cannot open", ec);
  configure_port();
  read_buffer_.resize(config_.read_buffer_bytes);
  start_read();
}

UartTransport::UartTransport(boost::asio::io_context& io, int native_fd, UartTransportConfig config)
    : io_(io),
      config_(std::move(config)),
      port_(io),
      pace_timer_(io),
      deframer_(UartDeframerConfig{.max_payload_bytes = config_.max_message_bytes}),
      inbox_(io, config_.max_queued_messages) {
  boost::system::error_code ec;
  try {
    check_config(config_);
  } catch (...) {
    ::close(native_fd);
    throw;
  }
  port_.assign(native_fd, ec);
  if (ec) {
    ::close(native_fd);
    throw_device_error(config_, "cannot adopt descriptor " + std::to_string(native_fd), ec);
  }
  configure_port();
  read_buffer_.resize(config_.read_buffer_bytes);
  start_read();
}

UartTransport::~UartTransport() { close(); }

void UartTransport::configure_port() {
  using Base = boost::asio::serial_port_base;
  boost::system::error_code ec;
  const auto set = [&](const auto& option, const char* name) {
    port_.set_option(option, ec);
    if (ec) throw_device_error(config_, std::string("cannot set ") + name, ec);
  };
  set(Base::baud_rate(config_.baud_bps), "baud rate");
  set(Base::character_size(8), "8 data bits");
  set(Base::parity(Base::parity::none), "no parity");
  set(Base::stop_bits(Base::stop_bits::one), "1 stop bit");
  set(Base::flow_control(Base::flow_control::none), "no flow control");
}

// ---- receiving ----------------------------------------------------------------------------------

void UartTransport::async_receive(ReceiveHandler handler) {
  inbox_.async_receive(std::move(handler), closed_, receive_error_);
}

void UartTransport::start_read() {
  port_.async_read_some(boost::asio::buffer(read_buffer_),
                        [this, alive = std::weak_ptr<bool>(alive_)](
                            const boost::system::error_code& ec, std::size_t n) {
                          if (!alive.expired()) on_read(ec, n);
                        });
}

void UartTransport::on_read(const boost::system::error_code& ec, std::size_t n) {
  if (closed_) return;
  if (ec) {
    receive_error_ = device_link_error(ec);
    fail_receive(receive_error_);
    return;
  }
  stats_.wire_bytes_received += n;
  for (Bytes& message : deframer_.feed(std::span(read_buffer_.data(), n))) {
    deliver(std::move(message));
  }
  stats_.frames_received = deframer_.stats().frames_accepted;
  stats_.frames_dropped = deframer_.stats().dropped();
  start_read();
}

void UartTransport::deliver(Bytes message) { inbox_.deliver(std::move(message), stats_); }

void UartTransport::fail_receive(std::error_code error) { inbox_.fail_pending(error); }

// ---- sending ------------------------------------------------------------------------------------

void UartTransport::async_send(Bytes message, SendHandler handler) {
  std::error_code error;
  if (closed_ || receive_error_ == LinkErrc::kClosed) {  // we or the other end (pty) closed
    error = LinkErrc::kClosed;
  } else if (message.size() > config_.max_message_bytes) {
    error = LinkErrc::kMessageTooLarge;
  }
  if (error) {
    ++stats_.messages_failed;
    boost::asio::post(io_, [handler = std::move(handler), error] { handler(error); });
    return;
  }
  send_queue_.push_back({std::move(message), std::move(handler)});
  if (sending_) return;
  sending_ = true;
  const Clock::time_point now = Clock::now();
  if (pace_deadline() < now) {  // the line was idle: no credit for the idle time
    pace_epoch_ = now;
    paced_bytes_ = 0;
  }
  start_frame();
}

UartTransport::Clock::time_point UartTransport::pace_deadline() const {
  const std::chrono::duration<double> busy_s(uart_wire_time_s(paced_bytes_, config_.baud_bps));
  return pace_epoch_ + std::chrono::duration_cast<Clock::duration>(busy_s);
}

void UartTransport::start_frame() {
  tx_frame_.clear();
  append_uart_frame(send_queue_.front().message, tx_frame_);
  tx_offset_ = 0;
  write_chunk();
}

void UartTransport::write_chunk() {
  const std::size_t remaining = tx_frame_.size() - tx_offset_;
  const std::size_t n =
      config_.pacing ? std::min(config_.pacing_chunk_bytes, remaining) : remaining;
  boost::asio::async_write(port_, boost::asio::buffer(tx_frame_.data() + tx_offset_, n),
                           [this, alive = std::weak_ptr<bool>(alive_)](
                               const boost::system::error_code& ec, std::size_t written) {
                             if (!alive.expired()) on_chunk_written(ec, written);
                           });
}

void UartTransport::on_chunk_written(const boost::system::error_code& ec, std::size_t n) {
  if (closed_) return;
  if (ec) {
    finish_frame(device_link_error(ec));
    return;
  }
  tx_offset_ += n;
  stats_.wire_bytes_sent += n;
  if (!config_.pacing) {
    continue_frame();
    return;
  }
  paced_bytes_ += n;
  pace_timer_.expires_at(pace_deadline());
  pace_timer_.async_wait(
      [this, alive = std::weak_ptr<bool>(alive_)](const boost::system::error_code& timer_ec) {
        if (!alive.expired() && !timer_ec && !closed_) continue_frame();
      });
}

void UartTransport::continue_frame() {
  if (tx_offset_ < tx_frame_.size()) {
    write_chunk();
  } else {
    finish_frame({});
  }
}

void UartTransport::finish_frame(std::error_code error) {
  PendingSend done = std::move(send_queue_.front());
  send_queue_.pop_front();
  if (error) {
    ++stats_.messages_failed;
  } else {
    ++stats_.messages_sent;
    ++stats_.frames_sent;
    stats_.payload_bytes_sent += done.message.size();
  }
  boost::asio::post(io_, [handler = std::move(done.handler), error] { handler(error); });
  if (send_queue_.empty()) {
    sending_ = false;
  } else {
    start_frame();  // back to back: the running deadline carries on
  }
}

// ---- both ---------------------------------------------------------------------------------------

void UartTransport::close() {
  if (closed_) return;
  closed_ = true;
  boost::system::error_code ignored;
  pace_timer_.cancel();
  port_.close(ignored);  // cancels the read and the write in progress
  for (PendingSend& send : send_queue_) {
    ++stats_.messages_failed;
    boost::asio::post(io_, [handler = std::move(send.handler)] { handler(LinkErrc::kClosed); });
  }
  send_queue_.clear();
  sending_ = false;
  inbox_.clear();
  fail_receive(LinkErrc::kClosed);
}

TransportStats UartTransport::stats() const { return stats_; }

std::string UartTransport::describe() const {
  return "uart:" + config_.device_path + "@" + std::to_string(config_.baud_bps);
}

UartTransportPair make_pty_uart_pair(boost::asio::io_context& io, UartTransportConfig config) {
  PtyPair pty;
  config.device_path = pty.slave_path();
  auto first = std::make_unique<UartTransport>(io, config);
  config.device_path = pty.slave_path() + "(master)";
  auto second = std::make_unique<UartTransport>(io, pty.release_master(), config);
  return {std::move(first), std::move(second)};
}

}  // namespace qlio::link
