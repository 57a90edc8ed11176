#include "link/spi_transport.hpp"

#include <unistd.h>

#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <cmath>
#include <optional>
#include <stdexcept>
#include <system_error>

#include "link/errors.hpp"
#include "link/socket_lock.hpp"
#include "sim_link/frame_timing.hpp"

namespace qlio::link {
namespace {

using Endpoint = boost::asio::local::stream_protocol::endpoint;

constexpr uint8_t kSelect = kSpiSocketSelect;
constexpr uint8_t kDeselect = kSpiSocketDeselect;
constexpr uint8_t kMiso = kSpiSocketMiso;
constexpr uint8_t kReady = kSpiSocketReady;
constexpr std::size_t kReadBufferBytes = 4096;

void require_time(double value_us, const char* name) {
  if (!std::isfinite(value_us) || value_us < 0.0) {
    throw std::invalid_argument(std::string("spi: ") + name + " must be finite and >= 0, got " +
                                std::to_string(value_us));
  }
}

}  // namespace

void validate(const SpiTransportConfig& config) {
  if (config.socket_path.empty()) throw std::invalid_argument("spi: socket_path is empty");
  if (!std::isfinite(config.sck_hz) || config.sck_hz <= 0.0) {
    throw std::invalid_argument("spi: sck_hz must be > 0, got " + std::to_string(config.sck_hz));
  }
  require_time(config.cs_setup_us, "cs_setup_us");
  require_time(config.cs_hold_us, "cs_hold_us");
  require_time(config.inter_transfer_gap_us, "inter_transfer_gap_us");
  validate(SpiFramingConfig{config.transfer_bytes, config.max_message_bytes});
}

namespace {

SpiTransportConfig checked(SpiTransportConfig config) {
  validate(config);
  return config;
}

[[noreturn]] void throw_device_error(const std::string& who, const std::string& what,
                                     const std::string& path, const std::string& reason) {
  throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                          who + ": " + what + " '" + path + "': " + reason);
}

Endpoint endpoint_of(const std::string& who, const std::string& path) {
  try {
    return Endpoint(path);
  } catch (const boost::system::system_error& error) {
    throw_device_error(who, "bad socket path", path, error.code().message());
  }
}

/// What a socket error means for the link: the other end went away, or the socket failed.
std::error_code socket_link_error(const boost::system::error_code& ec) {
  if (ec == boost::asio::error::eof || ec.value() == ECONNRESET || ec.value() == EPIPE) {
    return LinkErrc::kClosed;
  }
  return LinkErrc::kDeviceError;
}

}  // namespace

sim_link::SpiConfig spi_timing_model(const SpiTransportConfig& config) {
  return sim_link::SpiConfig{.transfer_bytes = config.transfer_bytes,
                             .header_bytes = kSpiHeaderBytes,
                             .length_header_bytes = 0,
                             .cs_setup_s = config.cs_setup_us * 1e-6,
                             .cs_hold_s = config.cs_hold_us * 1e-6,
                             .gap_s = config.inter_transfer_gap_us * 1e-6};
}

double spi_transfer_time_s(const SpiTransportConfig& config) {
  return sim_link::spi_transfer_duration_s(spi_timing_model(config), config.sck_hz);
}

double spi_transfer_period_s(const SpiTransportConfig& config) {
  return spi_transfer_time_s(config) + spi_timing_model(config).gap_s;
}

// ---- SpiTransportBase: socket -------------------------------------------------------------------

SpiTransportBase::SpiTransportBase(boost::asio::io_context& io, SpiTransportConfig config)
    : io_(io),
      config_(checked(std::move(config))),
      socket_(io),
      segmenter_({config_.transfer_bytes, config_.max_message_bytes}),
      reassembler_({config_.transfer_bytes, config_.max_message_bytes}),
      read_buffer_(kReadBufferBytes),
      decoder_(config_.transfer_bytes),
      inbox_(io, config_.max_queued_messages) {}

SpiTransportBase::~SpiTransportBase() = default;

void SpiTransportBase::start_read() {
  socket_.async_read_some(boost::asio::buffer(read_buffer_),
                          [this, alive = std::weak_ptr<bool>(alive_)](
                              const boost::system::error_code& ec, std::size_t n) {
                            if (!alive.expired()) on_read(ec, n);
                          });
}

void SpiTransportBase::on_read(const boost::system::error_code& ec, std::size_t n) {
  if (closed_ || link_error_) return;
  if (ec) {
    fail_link(socket_link_error(ec));
    return;
  }
  decoder_.append(std::span<const uint8_t>(read_buffer_.data(), n));
  if (parse_messages()) start_read();
}

bool SpiTransportBase::parse_messages() {
  while (std::optional<SpiSocketMessage> message = decoder_.next()) {
    on_message(message->type, message->body);
    if (closed_ || link_error_) return false;
  }
  if (decoder_.failed()) {
    fail_link(LinkErrc::kMalformedFrame);  // unknown type, or the peer's transfer size differs
    return false;
  }
  return true;
}

void SpiTransportBase::write_message(uint8_t type, std::span<const uint8_t> body) {
  write_queue_.push_back(encode_spi_socket_message(type, body));
  if (!writing_) start_write();
}

void SpiTransportBase::start_write() {
  writing_ = true;
  boost::asio::async_write(socket_, boost::asio::buffer(write_queue_.front()),
                           [this, alive = std::weak_ptr<bool>(alive_)](
                               const boost::system::error_code& ec, std::size_t) {
                             if (alive.expired() || closed_ || link_error_) return;
                             if (ec) {
                               fail_link(socket_link_error(ec));
                               return;
                             }
                             write_queue_.pop_front();
                             if (write_queue_.empty()) {
                               writing_ = false;
                             } else {
                               start_write();
                             }
                           });
}

double SpiTransportBase::seconds_since_start(Clock::time_point t) const {
  return std::chrono::duration<double>(t - start_time_).count();
}

// ---- SpiTransportBase: transfers ----------------------------------------------------------------

void SpiTransportBase::complete_transfer(double t_s, const SpiOutgoingTransfer& sent,
                                         std::span<const uint8_t> received, bool sent_is_mosi) {
  ++transfers_;
  stats_.wire_bytes_sent += sent.bytes.size();
  stats_.wire_bytes_received += received.size();
  if (config_.on_transfer) {
    const std::span<const uint8_t> own(sent.bytes);
    config_.on_transfer(t_s, sent_is_mosi ? own : received, sent_is_mosi ? received : own);
  }
  if (sent.carries_segment) ++stats_.frames_sent;
  if (sent.ends_message) {
    PendingSend done = std::move(sends_.front());
    sends_.pop_front();
    ++stats_.messages_sent;
    stats_.payload_bytes_sent += done.bytes;
    boost::asio::post(io_, [handler = std::move(done.handler)] { handler({}); });
  }
  const uint64_t discarded_before = reassembler_.stats().messages_discarded;
  std::optional<Bytes> message = reassembler_.feed(received);
  stats_.messages_failed += reassembler_.stats().messages_discarded - discarded_before;
  stats_.frames_received = reassembler_.stats().segments_accepted;
  stats_.frames_dropped = reassembler_.stats().dropped();
  if (message) deliver(std::move(*message));
}

// ---- SpiTransportBase: the Transport interface --------------------------------------------------

void SpiTransportBase::async_send(Bytes message, SendHandler handler) {
  std::error_code error;
  if (closed_) {
    error = LinkErrc::kClosed;
  } else if (link_error_) {
    error = link_error_;
  } else if (message.size() > config_.max_message_bytes) {
    error = LinkErrc::kMessageTooLarge;
  }
  if (error) {
    ++stats_.messages_failed;
    boost::asio::post(io_, [handler = std::move(handler), error] { handler(error); });
    return;
  }
  sends_.push_back({message.size(), std::move(handler)});
  segmenter_.push(std::move(message));  // cannot fail: the size was checked
  on_send_queued();
}

void SpiTransportBase::async_receive(ReceiveHandler handler) {
  inbox_.async_receive(std::move(handler), closed_, link_error_);
}

void SpiTransportBase::deliver(Bytes message) { inbox_.deliver(std::move(message), stats_); }

void SpiTransportBase::fail_receive(std::error_code error) { inbox_.fail_pending(error); }

void SpiTransportBase::fail_sends(std::error_code error) {
  for (PendingSend& send : sends_) {
    ++stats_.messages_failed;
    boost::asio::post(io_, [handler = std::move(send.handler), error] { handler(error); });
  }
  sends_.clear();
  segmenter_.clear();
}

void SpiTransportBase::fail_link(std::error_code error) {
  if (closed_ || link_error_) return;
  link_error_ = error;
  on_close();
  boost::system::error_code ignored;
  socket_.close(ignored);
  fail_sends(error);
  fail_receive(error);
}

void SpiTransportBase::close() {
  if (closed_) return;
  closed_ = true;
  on_close();
  boost::system::error_code ignored;
  socket_.close(ignored);  // cancels the read and the write in progress
  fail_sends(LinkErrc::kClosed);
  inbox_.clear();
  fail_receive(LinkErrc::kClosed);
}

// ---- SpiMasterTransport -------------------------------------------------------------------------

SpiMasterTransport::SpiMasterTransport(boost::asio::io_context& io, SpiTransportConfig config)
    : SpiTransportBase(io, std::move(config)),
      timer_(io),
      period_s_(spi_transfer_period_s(config_)),
      transfer_s_(spi_transfer_time_s(config_)) {
  boost::system::error_code ec;
  socket_.connect(endpoint_of("spi master", config_.socket_path), ec);
  if (ec) throw_device_error("spi master", "cannot connect to", config_.socket_path, ec.message());
  start_read();
}

SpiMasterTransport::~SpiMasterTransport() { close(); }

std::string SpiMasterTransport::describe() const {
  return "spi-master:" + config_.socket_path + "@" + sim_link::format_rate(config_.sck_hz);
}

void SpiMasterTransport::on_close() {
  timer_.cancel();
  state_ = State::kIdle;
}

void SpiMasterTransport::on_message(uint8_t type, std::span<const uint8_t> body) {
  if (type == kMiso && state_ == State::kInTransfer && !miso_received_) {
    miso_.assign(body.begin(), body.end());
    miso_received_ = true;
    data_ready_ = spi_data_ready(body);
    try_finish_transfer();
  } else if (type == kReady) {
    data_ready_ = body[0] != 0;
    schedule_transfer(false);
  } else {
    fail_link(LinkErrc::kMalformedFrame);  // a slave's message out of turn
  }
}

SpiMasterTransport::Clock::time_point SpiMasterTransport::slot_time(uint64_t k) const {
  const std::chrono::duration<double> offset_s(static_cast<double>(k) * period_s_);
  return epoch_ + std::chrono::duration_cast<Clock::duration>(offset_s);
}

void SpiMasterTransport::schedule_transfer(bool continuing) {
  if (state_ != State::kIdle || closed_ || link_error_ || !has_work()) return;
  const Clock::time_point now = Clock::now();
  if (!continuing && slot_time(slot_) < now) {  // the bus was idle: no credit for the idle time
    epoch_ = now;
    slot_ = 0;
  }
  if (slot_time(slot_) <= now) {
    start_transfer();
    return;
  }
  state_ = State::kWaitingSlot;  // inside the gap after the previous transfer
  timer_.expires_at(slot_time(slot_));
  timer_.async_wait(
      [this, alive = std::weak_ptr<bool>(alive_)](const boost::system::error_code& ec) {
        if (alive.expired() || ec || closed_ || link_error_) return;
        start_transfer();
      });
}

void SpiMasterTransport::start_transfer() {
  state_ = State::kInTransfer;
  mosi_ = segmenter_.next_transfer();  // what MOSI carries is fixed when chip select asserts
  miso_received_ = false;
  transfer_time_over_ = false;
  write_message(kSelect, {});
  const std::chrono::duration<double> transfer_s(transfer_s_);
  timer_.expires_at(slot_time(slot_) + std::chrono::duration_cast<Clock::duration>(transfer_s));
  timer_.async_wait(
      [this, alive = std::weak_ptr<bool>(alive_)](const boost::system::error_code& ec) {
        if (alive.expired() || ec || closed_ || link_error_) return;
        transfer_time_over_ = true;
        try_finish_transfer();
      });
}

void SpiMasterTransport::try_finish_transfer() {
  if (!miso_received_ || !transfer_time_over_) return;
  write_message(kDeselect, mosi_.bytes);
  const double t_s = seconds_since_start(slot_time(slot_));
  ++slot_;
  state_ = State::kIdle;
  complete_transfer(t_s, mosi_, miso_, true);
  schedule_transfer(true);
}

// ---- SpiSlaveTransport --------------------------------------------------------------------------

SpiSlaveTransport::SpiSlaveTransport(boost::asio::io_context& io, SpiTransportConfig config)
    : SpiTransportBase(io, std::move(config)), acceptor_(io) {
  const Endpoint endpoint = endpoint_of("spi slave", config_.socket_path);
  // Held for the listener's life: a socket file without a holder was left by a killed one.
  path_lock_ = std::make_unique<SocketPathLock>("spi slave", config_.socket_path);
  boost::system::error_code ec;
  acceptor_.open(endpoint.protocol(), ec);
  if (!ec) acceptor_.bind(endpoint, ec);
  if (ec) throw_device_error("spi slave", "cannot listen on", config_.socket_path, ec.message());
  bound_ = true;
  acceptor_.listen(1, ec);
  if (ec) {
    on_close();  // removes the socket file again
    throw_device_error("spi slave", "cannot listen on", config_.socket_path, ec.message());
  }
  acceptor_.async_accept(socket_, [this, alive = std::weak_ptr<bool>(alive_)](
                                      const boost::system::error_code& accept_ec) {
    if (!alive.expired()) on_accept(accept_ec);
  });
}

SpiSlaveTransport::~SpiSlaveTransport() { close(); }

std::string SpiSlaveTransport::describe() const { return "spi-slave:" + config_.socket_path; }

void SpiSlaveTransport::on_close() {
  boost::system::error_code ignored;
  acceptor_.close(ignored);
  if (bound_) ::unlink(config_.socket_path.c_str());
  bound_ = false;
  path_lock_.reset();
}

void SpiSlaveTransport::on_accept(const boost::system::error_code& ec) {
  if (closed_ || link_error_) return;
  if (ec) {
    fail_link(LinkErrc::kDeviceError);
    return;
  }
  boost::system::error_code ignored;
  acceptor_.close(ignored);  // one master; the socket file stays until close
  connected_ = true;
  start_read();
  if (segmenter_.has_pending()) on_send_queued();
}

void SpiSlaveTransport::on_send_queued() {
  if (!connected_ || data_ready_) return;
  data_ready_ = true;
  const uint8_t level = 1;
  write_message(kReady, std::span(&level, 1));
}

void SpiSlaveTransport::on_message(uint8_t type, std::span<const uint8_t> body) {
  if (type == kSelect && !selected_) {
    on_select();
  } else if (type == kDeselect && selected_) {
    on_deselect(body);
  } else {
    fail_link(LinkErrc::kMalformedFrame);  // a master's message out of turn
  }
}

void SpiSlaveTransport::on_select() {
  selected_ = true;
  select_time_ = Clock::now();
  armed_ = segmenter_.next_transfer();  // the reply is what was queued before this moment
  data_ready_ = armed_.pending;
  write_message(kMiso, armed_.bytes);
}

void SpiSlaveTransport::on_deselect(std::span<const uint8_t> mosi) {
  selected_ = false;
  complete_transfer(seconds_since_start(select_time_), armed_, mosi, false);
}

SpiTransportPair make_spi_socket_pair(boost::asio::io_context& io, SpiTransportConfig config) {
  auto slave = std::make_unique<SpiSlaveTransport>(io, config);
  auto master = std::make_unique<SpiMasterTransport>(io, config);
  return {std::move(master), std::move(slave)};
}

}  // namespace qlio::link
