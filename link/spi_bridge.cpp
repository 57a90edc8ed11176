#include "link/spi_bridge.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <boost/asio/write.hpp>
#include <chrono>
#include <stdexcept>
#include <system_error>

#include "common/steady_clock.hpp"
#include "link/errors.hpp"
#include "link/socket_lock.hpp"
#include "link/spi_framing.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::link {
namespace {

using Endpoint = boost::asio::local::stream_protocol::endpoint;

Endpoint checked_endpoint(const std::string& role, const std::string& path) {
  try {
    return Endpoint(path);
  } catch (const boost::system::system_error& error) {
    throw std::system_error(
        make_error_code(LinkErrc::kDeviceError),
        fmt::format("spi bridge: bad {} socket path '{}': {}", role, path, error.code().message()));
  }
}

const SpiBridgeConfig& checked(const SpiBridgeConfig& config) {
  validate(config.link);
  if (config.master_socket_path.empty()) {
    throw std::invalid_argument("spi bridge: master_socket_path is empty");
  }
  if (config.master_socket_path == config.link.socket_path) {
    throw std::invalid_argument("spi bridge: the master's and the slave's socket are both '" +
                                config.master_socket_path + "'");
  }
  sim_link::require_no_spi_delay(config.impairments, "spi bridge");
  if (!(config.connect_timeout_s >= 0.0) || !(config.connect_retry_s > 0.0)) {
    throw std::invalid_argument("spi bridge: connect_timeout_s must be >= 0, connect_retry_s > 0");
  }
  return config;
}

std::chrono::steady_clock::time_point steady_time(double t_s) {
  return std::chrono::steady_clock::time_point(
      std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(t_s)));
}

sim_link::ImpairmentConfig seeded(sim_link::ImpairmentConfig config, uint64_t offset) {
  config.seed += offset;
  return config;
}

}  // namespace

SpiBridge::SpiBridge(boost::asio::io_context& io, const SpiBridgeConfig& config)
    : io_(io),
      config_(checked(config)),
      transfer_s_(spi_transfer_time_s(config_.link)),
      period_s_(spi_transfer_period_s(config_.link)),
      master_endpoint_(checked_endpoint("master", config_.master_socket_path)),
      slave_endpoint_(checked_endpoint("slave", config_.link.socket_path)),
      acceptor_(io),
      master_(io, config_.link.transfer_bytes, "master"),
      slave_(io, config_.link.transfer_bytes, "slave"),
      connect_timer_(io),
      mosi_impairments_(seeded(config_.impairments, 0)),
      miso_impairments_(seeded(config_.impairments, 1)) {
  // Held for the listener's life: a socket file without a holder was left by a killed one.
  path_lock_ = std::make_unique<SocketPathLock>("spi bridge", config_.master_socket_path);
  boost::system::error_code ec;
  acceptor_.open(master_endpoint_.protocol(), ec);
  if (!ec) acceptor_.bind(master_endpoint_, ec);
  if (!ec) bound_ = true;
  if (!ec) acceptor_.listen(1, ec);
  if (ec) {
    close();  // removes the socket file again
    throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                            fmt::format("spi bridge: cannot listen for the master on '{}': {}",
                                        config_.master_socket_path, ec.message()));
  }
}

SpiBridge::~SpiBridge() { close(); }

std::string SpiBridge::describe() const {
  return fmt::format("spi:{} bridge master '{}' <-> slave '{}'",
                     sim_link::format_rate(config_.link.sck_hz), config_.master_socket_path,
                     config_.link.socket_path);
}

double SpiBridge::now_s() const { return common::steady_now_s(); }

void SpiBridge::start() {
  if (started_ || ending_) return;
  started_ = true;
  connect_deadline_s_ = now_s() + config_.connect_timeout_s;
  try_connect();
  acceptor_.async_accept(master_.socket, [this, alive = std::weak_ptr<bool>(alive_)](
                                             const boost::system::error_code& ec) {
    if (alive.expired() || ending_) return;
    if (ec) {
      end(fmt::format("spi bridge: accepting the master on '{}' failed: {}",
                      config_.master_socket_path, ec.message()));
      return;
    }
    boost::system::error_code ignored;
    acceptor_.close(ignored);  // one master; the socket file stays until close
    master_.connected = true;
    start_read(master_);
    schedule_write(master_);
  });
}

void SpiBridge::try_connect() {
  slave_.socket.async_connect(slave_endpoint_, [this, alive = std::weak_ptr<bool>(alive_)](
                                                   const boost::system::error_code& ec) {
    if (alive.expired() || ending_) return;
    if (!ec) {
      on_slave_connected();
      return;
    }
    boost::system::error_code ignored;
    slave_.socket.close(ignored);
    if (now_s() >= connect_deadline_s_) {
      end(fmt::format("spi bridge: no SPI slave listening on '{}' after {:.1f} s: {}",
                      config_.link.socket_path, config_.connect_timeout_s, ec.message()));
      return;
    }
    connect_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(config_.connect_retry_s)));
    connect_timer_.async_wait([this, alive](const boost::system::error_code& timer_ec) {
      if (alive.expired() || timer_ec || ending_) return;
      try_connect();
    });
  });
}

void SpiBridge::on_slave_connected() {
  slave_.connected = true;
  start_read(slave_);
  schedule_write(slave_);
  if (on_connected_) on_connected_();
}

void SpiBridge::start_read(Peer& peer) {
  peer.socket.async_read_some(
      boost::asio::buffer(peer.read_buffer),
      [this, &peer, alive = std::weak_ptr<bool>(alive_)](const boost::system::error_code& ec,
                                                         std::size_t n) {
        if (alive.expired() || ending_) return;
        if (ec) {
          // The end went away (or its socket failed): the link is over.
          end(ec == boost::asio::error::eof
                  ? std::string()
                  : fmt::format("spi bridge: reading from the {} failed: {}", peer.name,
                                ec.message()));
          return;
        }
        peer.decoder.append(std::span<const uint8_t>(peer.read_buffer.data(), n));
        while (std::optional<SpiSocketMessage> message = peer.decoder.next()) {
          on_message(peer, *message);
          if (ending_) return;
        }
        if (peer.decoder.failed()) {
          end(fmt::format("spi bridge: malformed message from the {}: {}", peer.name,
                          peer.decoder.error()));
          return;
        }
        start_read(peer);
      });
}

void SpiBridge::on_message(Peer& from, const SpiSocketMessage& message) {
  const std::string type = spi_socket_type_name(message.type);
  auto out_of_turn = [&](const std::string& why) {
    end(fmt::format("spi bridge: malformed message from the {}: {} {}", from.name, type, why));
  };
  if (&from == &master_) {
    if (message.type == kSpiSocketSelect) {
      if (selected_) return out_of_turn("while chip select is already asserted");
      on_select();
    } else if (message.type == kSpiSocketDeselect) {
      if (!selected_) return out_of_turn("while chip select is not asserted");
      on_deselect(message.body);
    } else {
      out_of_turn("(a slave's message)");
    }
    return;
  }
  if (message.type == kSpiSocketMiso) {
    if (miso_waiting_ == 0) return out_of_turn("with no SELECT waiting for it");
    on_miso(message.body);
  } else if (message.type == kSpiSocketReady) {
    if (message.body[0] > 1) {
      return out_of_turn(fmt::format("with level {} (expected 0 or 1)", message.body[0]));
    }
    on_ready(message.body[0]);
  } else {
    out_of_turn("(a master's message)");
  }
}

void SpiBridge::on_select() {
  const double arrival_s = now_s();
  // A busy period keeps the running slot (however late the SELECT, as the master's own deadline
  // does); after an idle bus the transfer starts at its SELECT, not before the slot.
  const double slot_s = last_select_s_ + period_s_;
  const double select_s = !have_slot_ ? arrival_s : busy_ ? slot_s : std::max(arrival_s, slot_s);
  have_slot_ = true;
  busy_ = false;
  last_select_s_ = select_s;
  selected_ = true;
  Pending pending;
  pending.record.index = next_index_++;
  pending.record.t_select_s = select_s;
  pending.end_s = select_s + transfer_s_;
  pending_.push_back(std::move(pending));
  ++miso_waiting_;
  send(slave_, select_s, kSpiSocketSelect, {});
}

std::vector<uint8_t> SpiBridge::impair(sim_link::Impairments& impairments,
                                       SpiBridgeDirectionStats& stats,
                                       const std::vector<uint8_t>& sent, bool& lost,
                                       std::size_t& flipped) {
  const bool carries = !sent.empty() && (sent[0] & kSpiStatusValid) != 0;
  ++stats.transfers;
  stats.bytes += sent.size();
  stats.segments += carries;
  std::vector<uint8_t> received = sent;
  const sim_link::FrameFate fate = impairments.pass_frame(received, false);
  lost = fate.lost;
  flipped = fate.bits_flipped;
  if (lost) {
    std::fill(received.begin(), received.end(), uint8_t{0});  // an idle transfer
    ++stats.transfers_lost;
    stats.segments_lost += carries;
    return received;
  }
  stats.bits_flipped += flipped;
  if (flipped > 0) {
    ++stats.transfers_corrupted;
    stats.segments_corrupted += carries;
  }
  return received;
}

void SpiBridge::on_deselect(std::vector<uint8_t> mosi) {
  selected_ = false;
  Pending& p = pending_.back();  // the transfer the last SELECT started
  p.record.mosi =
      impair(mosi_impairments_, stats_.mosi, mosi, p.record.mosi_lost, p.record.mosi_bits_flipped);
  p.record.mosi_sent = std::move(mosi);
  busy_ = busy_ || spi_data_ready(p.record.mosi_sent);  // the master has another segment
  send(slave_, p.end_s, kSpiSocketDeselect, p.record.mosi);
  p.mosi_done = true;
  finish_front();
}

void SpiBridge::on_miso(std::vector<uint8_t> miso) {
  Pending& p = pending_[pending_.size() - miso_waiting_];
  --miso_waiting_;
  p.record.miso =
      impair(miso_impairments_, stats_.miso, miso, p.record.miso_lost, p.record.miso_bits_flipped);
  p.record.miso_sent = std::move(miso);
  busy_ = busy_ || spi_data_ready(p.record.miso_sent);  // data ready stays high
  send(master_, p.end_s, kSpiSocketMiso, p.record.miso);
  if (spi_data_ready(p.record.miso_sent) && !spi_data_ready(p.record.miso)) {
    // The data-ready line is a wire of its own: the master still sees it high.
    const uint8_t level = 1;
    send(master_, p.end_s, kSpiSocketReady, std::span(&level, 1));
    ++stats_.ready_sent;
    ++stats_.ready_restored;
  }
  p.miso_done = true;
  finish_front();
}

void SpiBridge::on_ready(uint8_t level) {
  send(master_, now_s(), kSpiSocketReady, std::span(&level, 1));
  ++stats_.ready_sent;
}

void SpiBridge::finish_front() {
  while (!pending_.empty() && pending_.front().mosi_done && pending_.front().miso_done) {
    ++stats_.transfers;
    stats_.busy_s += transfer_s_;
    if (hook_) hook_(pending_.front().record);
    pending_.pop_front();
  }
}

void SpiBridge::send(Peer& to, double release_s, uint8_t type, std::span<const uint8_t> body) {
  to.outgoing.push_back({release_s, encode_spi_socket_message(type, body)});
  if (to.connected && !to.writing) schedule_write(to);
}

void SpiBridge::schedule_write(Peer& peer) {
  if (closed_ || !peer.connected) return;
  if (peer.outgoing.empty()) {
    peer.writing = false;
    finish_if_drained();
    return;
  }
  peer.writing = true;
  auto write = [this, &peer, alive = std::weak_ptr<bool>(alive_)] {
    boost::asio::async_write(
        peer.socket, boost::asio::buffer(peer.outgoing.front().bytes),
        [this, &peer, alive](const boost::system::error_code& ec, std::size_t) {
          if (alive.expired() || closed_) return;
          peer.outgoing.pop_front();
          if (ec) {
            peer.outgoing.clear();  // the end is gone: nothing more reaches it
            peer.connected = false;
            peer.writing = false;
            end(ec == boost::asio::error::broken_pipe || ec == boost::asio::error::connection_reset
                    ? std::string()
                    : fmt::format("spi bridge: writing to the {} failed: {}", peer.name,
                                  ec.message()));
            finish_if_drained();
            return;
          }
          schedule_write(peer);
        });
  };
  if (peer.outgoing.front().release_s <= now_s()) {
    write();
    return;
  }
  peer.timer.expires_at(steady_time(peer.outgoing.front().release_s));
  peer.timer.async_wait(
      [this, write, alive = std::weak_ptr<bool>(alive_)](const boost::system::error_code& ec) {
        if (alive.expired() || ec || closed_) return;
        write();
      });
}

void SpiBridge::end(std::string error) {
  if (ending_) return;
  ending_ = true;
  error_ = std::move(error);
  connect_timer_.cancel();
  boost::system::error_code ignored;
  acceptor_.close(ignored);
  finish_if_drained();
}

void SpiBridge::finish_if_drained() {
  if (!ending_ || ended_) return;
  for (Peer* peer : {&master_, &slave_}) {
    if (peer->connected && (peer->writing || !peer->outgoing.empty())) return;
  }
  close();
  if (on_done_) on_done_(error_);
}

void SpiBridge::close() {
  if (closed_) return;
  closed_ = true;
  ending_ = true;
  ended_ = true;
  connect_timer_.cancel();
  boost::system::error_code ignored;
  acceptor_.close(ignored);
  for (Peer* peer : {&master_, &slave_}) {
    peer->timer.cancel();
    peer->socket.close(ignored);
    peer->writing = false;
  }
  if (bound_) ::unlink(config_.master_socket_path.c_str());
  bound_ = false;
  path_lock_.reset();
}

}  // namespace qlio::link
