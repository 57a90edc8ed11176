#include "link/uart_bridge.hpp"

#include <unistd.h>

#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <chrono>
#include <filesystem>
#include <system_error>

#include "common/steady_clock.hpp"
#include "link/errors.hpp"
#include "link/uart_transport.hpp"

namespace qlio::link {
namespace {

void make_link(const std::string& link_path, const std::string& target) {
  if (link_path.empty()) return;
  std::error_code ec;
  if (std::filesystem::is_symlink(link_path, ec)) std::filesystem::remove(link_path, ec);
  std::filesystem::create_symlink(target, link_path, ec);
  if (ec) {
    throw std::system_error(ec, "uart bridge: cannot link " + link_path + " -> " + target);
  }
}

}  // namespace

UartBridge::UartBridge(boost::asio::io_context& io, const UartBridgeConfig& config)
    : io_(io), config_(config) {
  for (int end = 0; end < 2; ++end) {
    masters_[end] =
        std::make_unique<boost::asio::posix::stream_descriptor>(io, ptys_[end].release_master());
    make_link(config_.link_paths[end], ptys_[end].slave_path());
    sim_link::ImpairmentConfig impairments = config_.impairments;
    impairments.seed += static_cast<uint64_t>(end);
    directions_[end] = std::make_unique<Direction>(io, impairments);
    directions_[end]->from = end;
    directions_[end]->to = 1 - end;
  }
}

UartBridge::~UartBridge() {
  *alive_ = false;
  stop();
  for (const auto& path : config_.link_paths) {
    std::error_code ec;
    if (!path.empty() && std::filesystem::is_symlink(path, ec)) std::filesystem::remove(path, ec);
  }
}

std::string UartBridge::device_path(int end) const {
  return config_.link_paths[end].empty() ? ptys_[end].slave_path() : config_.link_paths[end];
}

double UartBridge::now_s() const { return common::steady_now_s(); }

void UartBridge::start() {
  if (running_) return;
  running_ = true;
  for (auto& d : directions_) start_read(*d);
}

void UartBridge::stop() {
  running_ = false;
  for (auto& d : directions_) d->timer.cancel();
  for (auto& m : masters_) {
    boost::system::error_code ignored;
    if (m) m->cancel(ignored);
  }
}

void UartBridge::start_read(Direction& d) {
  std::weak_ptr<bool> alive = alive_;
  masters_[d.from]->async_read_some(
      boost::asio::buffer(d.read_buffer),
      [this, &d, alive](const boost::system::error_code& ec, std::size_t n) {
        if (alive.expired() || !running_) return;
        if (ec) return;  // the end closed its device; the bridge keeps the other direction
        on_bytes(d, std::span<const uint8_t>(d.read_buffer.data(), n));
        start_read(d);
      });
}

void UartBridge::on_bytes(Direction& d, std::span<const uint8_t> bytes) {
  for (const uint8_t byte : bytes) {
    if (d.pending.empty()) d.first_byte_s = now_s();
    d.pending.push_back(byte);
    if (byte == 0x00 || d.pending.size() >= config_.max_frame_bytes) {
      on_frame(d, std::move(d.pending));
      d.pending.clear();
    }
  }
}

void UartBridge::on_frame(Direction& d, std::vector<uint8_t> frame) {
  // The wire serializes: a frame starts with its first byte, or when the previous one has left.
  // A sender that paces at the baud rate itself delivers its last byte at about t_end.
  const double t_start = std::max(d.first_byte_s, d.wire_free_s);
  const double wire_s = uart_wire_time_s(frame.size(), config_.baud_bps);
  d.wire_free_s = t_start + wire_s;
  d.stats.frames += 1;
  d.stats.bytes += frame.size();
  d.stats.busy_s += wire_s;

  UartBridgeFrame record;
  record.from_end = d.from;
  record.t_end_s = d.wire_free_s;
  const sim_link::FrameFate fate = d.impairments.pass_frame(frame, true);
  record.lost = fate.lost;
  record.corrupted = fate.bits_flipped > 0;
  d.stats.frames_lost += fate.lost;
  d.stats.bits_flipped += fate.bits_flipped;
  d.stats.frames_corrupted += record.corrupted;
  if (hook_) {
    record.wire = frame;
    hook_(record);
  }
  if (record.lost) return;
  const double deliver_s = std::max(d.last_deliver_s, d.wire_free_s + fate.delay_s);
  d.last_deliver_s = deliver_s;
  d.outgoing.push_back({deliver_s, std::move(frame)});
  if (!d.writing) schedule_write(d);
}

void UartBridge::schedule_write(Direction& d) {
  if (d.outgoing.empty() || !running_) return;
  d.writing = true;
  const auto due = std::chrono::steady_clock::time_point(
      std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(d.outgoing.front().deliver_s)));
  d.timer.expires_at(due);
  std::weak_ptr<bool> alive = alive_;
  d.timer.async_wait([this, &d, alive](const boost::system::error_code& ec) {
    if (alive.expired() || ec || !running_) return;
    write_next(d);
  });
}

void UartBridge::write_next(Direction& d) {
  std::weak_ptr<bool> alive = alive_;
  boost::asio::async_write(*masters_[d.to], boost::asio::buffer(d.outgoing.front().bytes),
                           [this, &d, alive](const boost::system::error_code& ec, std::size_t) {
                             if (alive.expired() || !running_) return;
                             d.outgoing.pop_front();
                             d.writing = false;
                             if (!ec) schedule_write(d);
                           });
}

}  // namespace qlio::link
