#include "link/isotp.hpp"

#include <algorithm>
#include <array>
#include <stdexcept>
#include <string>

#include "link/errors.hpp"

namespace qlio::link {
namespace {

using sim_link::IsoTpFrameType;

constexpr double kInfinity = std::numeric_limits<double>::infinity();
constexpr std::size_t kClassicDl = 8;
constexpr std::size_t kMax12BitLength = 4095;
constexpr std::size_t kClassicSfMaxBytes = 7;  // 1-byte PCI
constexpr std::size_t kSfEscapePciBytes = 2;
constexpr std::size_t kFfPciBytes = 2;
constexpr std::size_t kFfEscapePciBytes = 6;
constexpr std::size_t kCfPciBytes = 1;
constexpr std::size_t kFcBytes = 3;
constexpr uint8_t kPciSingle = 0x0, kPciFirst = 0x1, kPciConsecutive = 0x2, kPciFlowControl = 0x3;
constexpr uint32_t kStMinMaxMs = 0x7F;
constexpr uint8_t kStMinUsFirst = 0xF1, kStMinUsLast = 0xF9;
constexpr uint32_t kStMinUsStep = 100;
constexpr uint32_t kUsPerMs = 1000;

std::error_code error(LinkErrc e) { return make_error_code(e); }

uint8_t pci_type(const CanFrame& frame) { return frame.data[0] >> 4; }
uint8_t low_nibble(uint8_t byte) { return byte & 0x0F; }

uint32_t read_be32(const CanFrame& frame, std::size_t at) {
  return (uint32_t{frame.data[at]} << 24) | (uint32_t{frame.data[at + 1]} << 16) |
         (uint32_t{frame.data[at + 2]} << 8) | uint32_t{frame.data[at + 3]};
}

// A frame content: PCI bytes followed by message bytes.
class Content {
 public:
  void push(uint8_t byte) { bytes_[size_++] = byte; }
  void append(std::span<const uint8_t> data) {
    std::copy(data.begin(), data.end(), bytes_.begin() + static_cast<std::ptrdiff_t>(size_));
    size_ += data.size();
  }
  std::span<const uint8_t> span() const { return {bytes_.data(), size_}; }

 private:
  std::array<uint8_t, 64> bytes_{};
  std::size_t size_ = 0;
};

// The smallest FF_DL a FF of this CAN_DL may announce: anything shorter fits a SF.
std::size_t min_first_frame_length(std::size_t rx_dl) {
  return rx_dl == kClassicDl ? kClassicSfMaxBytes + 1 : rx_dl - kSfEscapePciBytes + 1;
}

}  // namespace

void validate(const IsoTpConfig& config) {
  const auto fail = [](const std::string& what) {
    throw std::invalid_argument("ISO-TP config: " + what);
  };
  if (config.tx_dl < kClassicDl || !sim_link::is_valid_can_fd_length(config.tx_dl) ||
      config.tx_dl > sim_link::kCanFdMaxDataBytes) {
    fail("tx_dl " + std::to_string(config.tx_dl) + " (valid: 8, 12, 16, 20, 24, 32, 48, 64)");
  }
  if (!config.fd && config.tx_dl != kClassicDl) fail("classic CAN needs tx_dl 8");
  if (!config.fd && config.brs) fail("bit-rate switch needs CAN FD");
  const uint32_t id_mask = config.extended_id ? kCanExtendedIdMask : kCanStandardIdMask;
  if (config.tx_id > id_mask || config.rx_id > id_mask) fail("id out of range");
  if (config.tx_id == config.rx_id) fail("tx_id equals rx_id");
  if (!(config.n_bs_timeout_s > 0.0) || !(config.n_cr_timeout_s > 0.0) ||
      !(config.n_as_timeout_s > 0.0)) {
    fail("timeouts must be positive");
  }
  if (config.max_message_bytes == 0 || config.max_message_bytes > kIsoTpMaxMessageBytes) {
    fail("max_message_bytes out of 1..4294967295");
  }
}

uint8_t encode_st_min(uint32_t st_min_us) {
  if (st_min_us == 0) return 0x00;
  const uint32_t steps = (st_min_us + kStMinUsStep - 1) / kStMinUsStep;
  if (steps <= static_cast<uint32_t>(kStMinUsLast - kStMinUsFirst + 1)) {
    return static_cast<uint8_t>(kStMinUsFirst + steps - 1);
  }
  const uint32_t ms = (st_min_us + kUsPerMs - 1) / kUsPerMs;
  return static_cast<uint8_t>(std::min(ms, kStMinMaxMs));
}

uint32_t decode_st_min_us(uint8_t st_min) {
  if (st_min <= kStMinMaxMs) return st_min * kUsPerMs;
  if (st_min >= kStMinUsFirst && st_min <= kStMinUsLast) {
    return (st_min - kStMinUsFirst + 1U) * kStMinUsStep;
  }
  return kStMinMaxMs * kUsPerMs;
}

IsoTpEngine::IsoTpEngine(IsoTpConfig config) : config_(std::move(config)) { validate(config_); }

// ---- sending ----------------------------------------------------------------------------------

std::error_code IsoTpEngine::start_send(Bytes message, double now_s) {
  if (message.empty()) return std::make_error_code(std::errc::invalid_argument);
  if (message.size() > config_.max_message_bytes) return error(LinkErrc::kMessageTooLarge);
  if (sending()) return std::make_error_code(std::errc::device_or_resource_busy);
  sender_ = Sender{};
  sender_.phase = SendPhase::kReady;
  sender_.message = std::move(message);
  sender_.release_s = now_s;
  return {};
}

void IsoTpEngine::abort_send(std::error_code error) {
  if (sending()) finish_send(error);
}

void IsoTpEngine::finish_send(std::error_code result) {
  if (result) {
    ++stats_.send_failures;
  } else {
    ++stats_.messages_sent;
  }
  send_results_.push_back(result);
  sender_ = Sender{};
}

CanFrame IsoTpEngine::make_frame(std::span<const uint8_t> content) const {
  CanFrame frame;
  frame.id = config_.tx_id;
  frame.extended = config_.extended_id;
  frame.fd = config_.fd;
  frame.brs = config_.brs;
  std::size_t len = content.size();
  if (config_.fd) {
    len = sim_link::can_fd_round_up_length(len);
    if (config_.padding) len = std::max(len, kClassicDl);
  } else if (config_.padding) {
    len = kClassicDl;
  }
  std::copy(content.begin(), content.end(), frame.data.begin());
  std::fill(frame.data.begin() + static_cast<std::ptrdiff_t>(content.size()),
            frame.data.begin() + static_cast<std::ptrdiff_t>(len),
            config_.padding.value_or(kIsoTpDefaultPad));
  frame.len = static_cast<uint8_t>(len);
  return frame;
}

std::optional<IsoTpTxFrame> IsoTpEngine::pop_frame(double now_s) {
  std::optional<IsoTpTxFrame> out;
  if (!fc_queue_.empty() && fc_queue_.front().release_s <= now_s) {
    out = IsoTpTxFrame{fc_queue_.front().frame, IsoTpFrameType::kFlowControl};
    fc_queue_.pop_front();
    ++stats_.fc_sent;
  } else if (sender_.phase == SendPhase::kReady && sender_.release_s <= now_s) {
    out = pop_data_frame(now_s);
  } else {
    return out;
  }
  ++stats_.frames_sent;
  stats_.bytes_sent += out->frame.len;
  return out;
}

void IsoTpEngine::on_frame_sent(IsoTpFrameType type, double now_s) {
  if (type == IsoTpFrameType::kFlowControl) {
    if (receiving())
      receiver_.deadline_s = std::max(receiver_.deadline_s, now_s + config_.n_cr_timeout_s);
    return;
  }
  if (type == IsoTpFrameType::kConsecutive && sender_.last_cf_s) {
    sender_.last_cf_s = std::max(*sender_.last_cf_s, now_s);
  }
  if (sender_.phase == SendPhase::kWaitFc) {
    sender_.deadline_s = std::max(sender_.deadline_s, now_s + config_.n_bs_timeout_s);
  } else if (sender_.phase == SendPhase::kReady && type == IsoTpFrameType::kConsecutive) {
    sender_.release_s = std::max(sender_.release_s, now_s + sender_.st_min_s);
  }
}

void IsoTpEngine::on_frame_confirmed(IsoTpFrameType type, double now_s) {
  if (type == IsoTpFrameType::kFlowControl && receiving()) {
    receiver_.deadline_s = now_s + config_.n_cr_timeout_s;
  } else if (type != IsoTpFrameType::kFlowControl && sender_.phase == SendPhase::kWaitFc) {
    sender_.deadline_s = now_s + config_.n_bs_timeout_s;
  }
  on_frame_sent(type, now_s);
}

double IsoTpEngine::first_timeout_s(double timeout_s) const {
  return tx_confirmations_ ? config_.n_as_timeout_s + timeout_s : timeout_s;
}

IsoTpTxFrame IsoTpEngine::pop_data_frame(double now_s) {
  if (sender_.offset > 0) return pop_consecutive_frame(now_s);
  const std::size_t size = sender_.message.size();
  const bool escape = config_.tx_dl > kClassicDl && size > kClassicSfMaxBytes;
  if (size > kClassicSfMaxBytes && (!escape || size > config_.tx_dl - kSfEscapePciBytes)) {
    return pop_first_frame(now_s);
  }
  Content content;
  if (escape) {
    content.push(kPciSingle << 4);
    content.push(static_cast<uint8_t>(size));
  } else {
    content.push(static_cast<uint8_t>((kPciSingle << 4) | size));
  }
  content.append(sender_.message);
  IsoTpTxFrame out{make_frame(content.span()), IsoTpFrameType::kSingle};
  finish_send({});
  return out;
}

IsoTpTxFrame IsoTpEngine::pop_first_frame(double now_s) {
  const std::size_t size = sender_.message.size();
  Content content;
  std::size_t pci = kFfPciBytes;
  if (size <= kMax12BitLength) {
    content.push(static_cast<uint8_t>((kPciFirst << 4) | (size >> 8)));
    content.push(static_cast<uint8_t>(size & 0xFF));
  } else {
    pci = kFfEscapePciBytes;
    content.push(kPciFirst << 4);
    content.push(0x00);
    for (int shift = 24; shift >= 0; shift -= 8) {
      content.push(static_cast<uint8_t>((size >> shift) & 0xFF));
    }
  }
  const std::size_t payload = config_.tx_dl - pci;
  content.append(std::span<const uint8_t>(sender_.message).first(payload));
  sender_.offset = payload;
  sender_.sequence = 1;
  sender_.phase = SendPhase::kWaitFc;
  sender_.deadline_s = now_s + first_timeout_s(config_.n_bs_timeout_s);
  return {make_frame(content.span()), IsoTpFrameType::kFirst};
}

IsoTpTxFrame IsoTpEngine::pop_consecutive_frame(double now_s) {
  const std::size_t payload =
      std::min(sender_.message.size() - sender_.offset, config_.tx_dl - kCfPciBytes);
  Content content;
  content.push(static_cast<uint8_t>((kPciConsecutive << 4) | sender_.sequence));
  content.append(std::span<const uint8_t>(sender_.message).subspan(sender_.offset, payload));
  IsoTpTxFrame out{make_frame(content.span()), IsoTpFrameType::kConsecutive};
  sender_.offset += payload;
  sender_.sequence = low_nibble(sender_.sequence + 1);
  sender_.last_cf_s = now_s;
  ++sender_.cfs_in_block;
  if (sender_.offset == sender_.message.size()) {
    finish_send({});
  } else if (sender_.block_size != 0 && sender_.cfs_in_block == sender_.block_size) {
    sender_.phase = SendPhase::kWaitFc;
    sender_.deadline_s = now_s + first_timeout_s(config_.n_bs_timeout_s);
  } else {
    sender_.release_s = now_s + sender_.st_min_s;
  }
  return out;
}

std::error_code IsoTpEngine::on_flow_control(const CanFrame& frame, double now_s) {
  ++stats_.fc_received;
  const bool waiting = sender_.phase == SendPhase::kWaitFc;
  if (frame.len < kFcBytes) {
    if (waiting) finish_send(error(LinkErrc::kMalformedFrame));
    return error(LinkErrc::kMalformedFrame);
  }
  if (!waiting) return error(LinkErrc::kUnexpectedFrame);
  switch (static_cast<FlowStatus>(low_nibble(frame.data[0]))) {
    case FlowStatus::kContinue:
      sender_.block_size = frame.data[1];
      sender_.st_min_s = decode_st_min_us(frame.data[2]) * 1e-6;
      sender_.cfs_in_block = 0;
      sender_.phase = SendPhase::kReady;
      // STmin separates any two CFs, also across the FC between two blocks.
      sender_.release_s =
          sender_.last_cf_s ? std::max(now_s, *sender_.last_cf_s + sender_.st_min_s) : now_s;
      return {};
    case FlowStatus::kWait:
      ++stats_.fc_wait_received;
      sender_.deadline_s = now_s + config_.n_bs_timeout_s;
      return {};
    case FlowStatus::kOverflow:
      finish_send(error(LinkErrc::kOverflow));
      return {};
  }
  finish_send(error(LinkErrc::kMalformedFrame));  // reserved flow status: abort (N_INVALID_FS)
  return error(LinkErrc::kMalformedFrame);
}

// ---- receiving --------------------------------------------------------------------------------

IsoTpFrameResult IsoTpEngine::on_frame(const CanFrame& frame, double now_s) {
  poll(now_s);
  if (frame.id != config_.rx_id || frame.extended != config_.extended_id) {
    ++stats_.frames_ignored;
    return {IsoTpFrameStatus::kNotForUs, {}};
  }
  ++stats_.frames_received;
  stats_.bytes_received += frame.len;
  const std::error_code result = dispatch(frame, now_s);
  if (result) {
    ++stats_.frames_dropped;
    return {IsoTpFrameStatus::kDropped, result};
  }
  return {IsoTpFrameStatus::kAccepted, {}};
}

std::error_code IsoTpEngine::dispatch(const CanFrame& frame, double now_s) {
  // The length is checked before any data byte is read: len may exceed the 64-byte array.
  if (!is_valid(frame) || (frame.fd && !config_.fd) || frame.len == 0) {
    return error(LinkErrc::kMalformedFrame);
  }
  switch (pci_type(frame)) {
    case kPciSingle:
      return on_single(frame);
    case kPciFirst:
      return on_first(frame, now_s);
    case kPciConsecutive:
      return on_consecutive(frame, now_s);
    case kPciFlowControl:
      return on_flow_control(frame, now_s);
    default:
      return error(LinkErrc::kMalformedFrame);  // reserved N_PCI type: ignored
  }
}

std::error_code IsoTpEngine::on_single(const CanFrame& frame) {
  std::size_t pci = 1;
  std::size_t size = low_nibble(frame.data[0]);
  if (frame.len > kClassicDl) {  // CAN_DL > 8: only the escape (0x00, SF_DL) is valid
    if (size != 0) return reject(error(LinkErrc::kMalformedFrame));
    pci = kSfEscapePciBytes;
    size = frame.data[1];
  }
  if (size == 0 || size > frame.len - pci) return reject(error(LinkErrc::kMalformedFrame));
  if (receiving()) abandon_reception(error(LinkErrc::kUnexpectedFrame));
  const auto first = frame.data.begin() + static_cast<std::ptrdiff_t>(pci);
  deliver(Bytes(first, first + static_cast<std::ptrdiff_t>(size)));
  return {};
}

std::error_code IsoTpEngine::on_first(const CanFrame& frame, double now_s) {
  if (frame.len < kClassicDl) return reject(error(LinkErrc::kMalformedFrame));
  std::size_t pci = kFfPciBytes;
  std::size_t total = (std::size_t{low_nibble(frame.data[0])} << 8) | frame.data[1];
  if (total == 0) {  // escape: 32-bit FF_DL, only for messages above 4095 bytes
    pci = kFfEscapePciBytes;
    total = read_be32(frame, 2);
    if (total <= kMax12BitLength) return reject(error(LinkErrc::kMalformedFrame));
  }
  if (total < min_first_frame_length(frame.len)) return reject(error(LinkErrc::kMalformedFrame));
  if (receiving()) abandon_reception(error(LinkErrc::kUnexpectedFrame));
  if (total > config_.max_message_bytes) {
    queue_fc(FlowStatus::kOverflow, now_s);
    ++stats_.receive_failures;
    receive_errors_.push_back(error(LinkErrc::kMessageTooLarge));
    return {};
  }
  receiver_ = Receiver{};
  receiver_.active = true;
  receiver_.total = total;
  receiver_.rx_dl = frame.len;
  receiver_.sequence = 1;
  receiver_.message.reserve(total);
  const auto first = frame.data.begin() + static_cast<std::ptrdiff_t>(pci);
  receiver_.message.assign(first, frame.data.begin() + frame.len);
  queue_fc(FlowStatus::kContinue, now_s);
  return {};
}

std::error_code IsoTpEngine::on_consecutive(const CanFrame& frame, double now_s) {
  if (!receiving()) return error(LinkErrc::kUnexpectedFrame);
  if (frame.len > receiver_.rx_dl) return reject(error(LinkErrc::kMalformedFrame));
  if (low_nibble(frame.data[0]) != receiver_.sequence) {
    return reject(error(LinkErrc::kWrongSequence));
  }
  const std::size_t needed = std::min(receiver_.total - receiver_.message.size(),
                                      receiver_.rx_dl - kCfPciBytes);  // the rest is padding
  if (frame.len - kCfPciBytes < needed) return reject(error(LinkErrc::kMalformedFrame));
  const auto first = frame.data.begin() + static_cast<std::ptrdiff_t>(kCfPciBytes);
  receiver_.message.insert(receiver_.message.end(), first,
                           first + static_cast<std::ptrdiff_t>(needed));
  receiver_.sequence = low_nibble(receiver_.sequence + 1);
  receiver_.deadline_s = now_s + config_.n_cr_timeout_s;
  if (receiver_.message.size() == receiver_.total) {
    Bytes message = std::move(receiver_.message);
    receiver_ = Receiver{};
    deliver(std::move(message));
  } else if (config_.block_size != 0 && ++receiver_.cfs_in_block == config_.block_size) {
    receiver_.cfs_in_block = 0;
    queue_fc(FlowStatus::kContinue, now_s);
  }
  return {};
}

std::error_code IsoTpEngine::reject(std::error_code error) {
  if (receiving()) abandon_reception(error);
  return error;
}

void IsoTpEngine::abandon_reception(std::error_code error) {
  ++stats_.receive_failures;
  receive_errors_.push_back(error);
  receiver_ = Receiver{};
}

void IsoTpEngine::deliver(Bytes message) {
  ++stats_.messages_received;
  messages_.push_back(std::move(message));
}

void IsoTpEngine::queue_fc(FlowStatus status, double now_s) {
  const bool proceed = status == FlowStatus::kContinue;
  const std::array<uint8_t, kFcBytes> content{
      static_cast<uint8_t>((kPciFlowControl << 4) | static_cast<uint8_t>(status)),
      proceed ? config_.block_size : uint8_t{0},
      proceed ? encode_st_min(config_.st_min_us) : uint8_t{0}};
  fc_queue_.push_back({make_frame(content), now_s});
  if (proceed) receiver_.deadline_s = now_s + first_timeout_s(config_.n_cr_timeout_s);
}

// ---- time and outputs -------------------------------------------------------------------------

void IsoTpEngine::poll(double now_s) {
  if (sender_.phase == SendPhase::kWaitFc && sender_.deadline_s <= now_s) {
    finish_send(error(LinkErrc::kTimeoutBs));
  }
  if (receiving() && receiver_.deadline_s <= now_s) {
    abandon_reception(error(LinkErrc::kTimeoutCr));
  }
}

double IsoTpEngine::next_release_s() const {
  double release_s = kInfinity;
  if (!fc_queue_.empty()) release_s = fc_queue_.front().release_s;
  if (sender_.phase == SendPhase::kReady) release_s = std::min(release_s, sender_.release_s);
  return release_s;
}

double IsoTpEngine::next_timeout_s() const {
  double timeout_s = kInfinity;
  if (sender_.phase == SendPhase::kWaitFc) timeout_s = sender_.deadline_s;
  if (receiving()) timeout_s = std::min(timeout_s, receiver_.deadline_s);
  return timeout_s;
}

double IsoTpEngine::next_deadline_s() const { return std::min(next_release_s(), next_timeout_s()); }

namespace {

template <typename T>
std::optional<T> take_front(std::deque<T>& queue) {
  if (queue.empty()) return std::nullopt;
  std::optional<T> front(std::move(queue.front()));
  queue.pop_front();
  return front;
}

}  // namespace

std::optional<Bytes> IsoTpEngine::take_message() { return take_front(messages_); }

std::optional<std::error_code> IsoTpEngine::take_send_result() { return take_front(send_results_); }

std::optional<std::error_code> IsoTpEngine::take_receive_error() {
  return take_front(receive_errors_);
}

}  // namespace qlio::link
