#include "link/isotp.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <vector>

#include "link/errors.hpp"
#include "sim_link/frame_timing.hpp"
#include "tests/link/capture_test_util.hpp"

namespace qlio::link {
namespace {

using sim_link::IsoTpFrameType;
using sim_link::plan_isotp;
using ByteList = std::vector<uint8_t>;
using test::make_frame;

constexpr uint32_t kIdA = 0x7E0;  // A sends on 0x7E0, B on 0x7E8
constexpr uint32_t kIdB = 0x7E8;

// Message bytes that differ from their neighbours and from their offset's low byte.
Bytes distinct_bytes(std::size_t n, uint8_t seed = 0) {
  Bytes out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<uint8_t>(i * 7 + i / 251 + seed);
  return out;
}

Bytes iota_bytes(std::size_t n, uint8_t first) {
  Bytes out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<uint8_t>(first + i);
  return out;
}

IsoTpConfig classic(bool padded) {
  IsoTpConfig config;
  config.tx_id = kIdA;
  config.rx_id = kIdB;
  if (padded) config.padding = 0xCC;
  return config;
}

IsoTpConfig fd(uint8_t tx_dl, bool padded) {
  IsoTpConfig config = classic(padded);
  config.fd = true;
  config.brs = true;
  config.tx_dl = tx_dl;
  return config;
}

// The peer's config: ids swapped.
IsoTpConfig peer_of(IsoTpConfig config) {
  std::swap(config.tx_id, config.rx_id);
  return config;
}

ByteList bytes_of(const CanFrame& frame) {
  return {frame.data.begin(), frame.data.begin() + frame.len};
}

ByteList concat(ByteList head, const Bytes& tail) {
  head.insert(head.end(), tail.begin(), tail.end());
  return head;
}

Bytes slice(const Bytes& message, std::size_t from, std::size_t n) {
  return {message.begin() + static_cast<std::ptrdiff_t>(from),
          message.begin() + static_cast<std::ptrdiff_t>(from + n)};
}

// Pops the next frame at now_s, failing the test when there is none.
CanFrame pop(IsoTpEngine& engine, double now_s = 0.0) {
  std::optional<IsoTpTxFrame> tx = engine.pop_frame(now_s);
  EXPECT_TRUE(tx.has_value());
  return tx ? tx->frame : CanFrame{};
}

// The FC a peer would send: continue with BS / STmin.
CanFrame fc_continue(uint32_t id, uint8_t block_size = 0, uint8_t st_min = 0) {
  return make_frame(id, {0x30, block_size, st_min});
}

template <typename T>
std::vector<T> drain(std::optional<T> (IsoTpEngine::*take)(), IsoTpEngine& engine) {
  std::vector<T> out;
  while (std::optional<T> item = (engine.*take)()) out.push_back(std::move(*item));
  return out;
}

std::vector<Bytes> messages(IsoTpEngine& engine) {
  return drain(&IsoTpEngine::take_message, engine);
}
std::vector<std::error_code> send_results(IsoTpEngine& engine) {
  return drain(&IsoTpEngine::take_send_result, engine);
}
std::vector<std::error_code> receive_errors(IsoTpEngine& engine) {
  return drain(&IsoTpEngine::take_receive_error, engine);
}

std::error_code ok() { return {}; }
std::error_code code(LinkErrc e) { return make_error_code(e); }

// ---- a test loop: two engines on one ideal bus (frames arrive the instant they are popped) ----

struct WireFrame {
  char from = 'A';
  IsoTpTxFrame tx;
  double t_s = 0.0;
};

struct PairRun {
  std::vector<WireFrame> wire;  ///< every frame in bus order
  std::vector<Bytes> a_received, b_received;
  std::vector<std::error_code> a_results, b_results, a_rx_errors, b_rx_errors;
  bool settled = false;  ///< nothing left to do before the step limit
};

void collect(IsoTpEngine& engine, std::vector<Bytes>& received,
             std::vector<std::error_code>& results, std::vector<std::error_code>& rx_errors) {
  for (Bytes& m : messages(engine)) received.push_back(std::move(m));
  for (std::error_code e : send_results(engine)) results.push_back(e);
  for (std::error_code e : receive_errors(engine)) rx_errors.push_back(e);
}

// Alternates one frame from each side per step at the current time; jumps to the next deadline
// when neither has a frame due. Ends when no deadline is left.
PairRun pump(IsoTpEngine& a, IsoTpEngine& b, double now_s = 0.0,
             std::size_t max_steps = 2'000'000) {
  PairRun run;
  for (std::size_t step = 0; step < max_steps; ++step) {
    a.poll(now_s);
    b.poll(now_s);
    bool progressed = false;
    if (std::optional<IsoTpTxFrame> tx = a.pop_frame(now_s)) {
      run.wire.push_back({'A', *tx, now_s});
      b.on_frame(tx->frame, now_s);
      progressed = true;
    }
    if (std::optional<IsoTpTxFrame> tx = b.pop_frame(now_s)) {
      run.wire.push_back({'B', *tx, now_s});
      a.on_frame(tx->frame, now_s);
      progressed = true;
    }
    collect(a, run.a_received, run.a_results, run.a_rx_errors);
    collect(b, run.b_received, run.b_results, run.b_rx_errors);
    if (progressed) continue;
    const double next_s = std::min(a.next_deadline_s(), b.next_deadline_s());
    if (std::isinf(next_s)) {
      run.settled = true;
      return run;
    }
    now_s = std::max(now_s, next_s);
  }
  return run;
}

// ---- configuration and STmin ------------------------------------------------------------------

TEST(IsoTpConfig, ValidateRejectsImpossibleSettings) {
  EXPECT_NO_THROW(validate(classic(true)));
  EXPECT_NO_THROW(validate(fd(64, false)));
  const auto rejected = [](auto change) {
    IsoTpConfig config = fd(64, false);
    change(config);
    EXPECT_THROW(validate(config), std::invalid_argument);
    EXPECT_THROW(IsoTpEngine{config}, std::invalid_argument);
  };
  rejected([](IsoTpConfig& c) { c.tx_dl = 9; });
  rejected([](IsoTpConfig& c) { c.tx_dl = 7; });
  rejected([](IsoTpConfig& c) { c.tx_dl = 65; });
  rejected([](IsoTpConfig& c) { c.fd = false; });  // classic with tx_dl 64
  rejected([](IsoTpConfig& c) {
    c.fd = false;
    c.tx_dl = 8;  // BRS still set
  });
  rejected([](IsoTpConfig& c) { c.tx_id = 0x800; });
  rejected([](IsoTpConfig& c) { c.rx_id = c.tx_id; });
  rejected([](IsoTpConfig& c) { c.n_bs_timeout_s = 0.0; });
  rejected([](IsoTpConfig& c) { c.n_cr_timeout_s = -1.0; });
  rejected([](IsoTpConfig& c) { c.max_message_bytes = 0; });
  IsoTpConfig extended = fd(64, false);
  extended.extended_id = true;
  extended.tx_id = 0x18DA10F1;
  EXPECT_NO_THROW(validate(extended));
}

TEST(IsoTpStMin, EncodeRoundsUpToTheNextRepresentableTime) {
  EXPECT_EQ(encode_st_min(0), 0x00);
  EXPECT_EQ(encode_st_min(1), 0xF1);
  EXPECT_EQ(encode_st_min(100), 0xF1);
  EXPECT_EQ(encode_st_min(101), 0xF2);
  EXPECT_EQ(encode_st_min(300), 0xF3);
  EXPECT_EQ(encode_st_min(900), 0xF9);
  EXPECT_EQ(encode_st_min(901), 0x01);
  EXPECT_EQ(encode_st_min(1000), 0x01);
  EXPECT_EQ(encode_st_min(1001), 0x02);
  EXPECT_EQ(encode_st_min(5000), 0x05);
  EXPECT_EQ(encode_st_min(127000), 0x7F);
  EXPECT_EQ(encode_st_min(500000), 0x7F);
}

TEST(IsoTpStMin, DecodeFollowsTheSpecAndTreatsReservedAs127Ms) {
  EXPECT_EQ(decode_st_min_us(0x00), 0u);
  EXPECT_EQ(decode_st_min_us(0x01), 1000u);
  EXPECT_EQ(decode_st_min_us(0x7F), 127000u);
  EXPECT_EQ(decode_st_min_us(0xF1), 100u);
  EXPECT_EQ(decode_st_min_us(0xF5), 500u);
  EXPECT_EQ(decode_st_min_us(0xF9), 900u);
  for (int reserved : {0x80, 0xA5, 0xF0, 0xFA, 0xFF}) {
    EXPECT_EQ(decode_st_min_us(static_cast<uint8_t>(reserved)), 127000u) << reserved;
  }
}

// ---- exact byte layouts (hand-computed from ISO 15765-2) --------------------------------------

TEST(IsoTpLayout, ClassicSingleFramePaddedAndUnpadded) {
  IsoTpEngine padded(classic(true));
  ASSERT_EQ(padded.start_send({0x11, 0x22, 0x33}, 0.0), ok());
  const CanFrame sf = pop(padded);
  EXPECT_EQ(sf.id, kIdA);
  EXPECT_FALSE(sf.fd);
  EXPECT_FALSE(sf.extended);
  EXPECT_EQ(bytes_of(sf), (ByteList{0x03, 0x11, 0x22, 0x33, 0xCC, 0xCC, 0xCC, 0xCC}));
  EXPECT_EQ(send_results(padded), std::vector{ok()});  // done once the SF was popped
  EXPECT_FALSE(padded.sending());

  IsoTpEngine unpadded(classic(false));
  ASSERT_EQ(unpadded.start_send({0x11, 0x22, 0x33}, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(unpadded)), (ByteList{0x03, 0x11, 0x22, 0x33}));

  IsoTpEngine seven(classic(true));
  ASSERT_EQ(seven.start_send(iota_bytes(7, 1), 0.0), ok());
  EXPECT_EQ(bytes_of(pop(seven)), (ByteList{0x07, 1, 2, 3, 4, 5, 6, 7}));
}

TEST(IsoTpLayout, ClassicFirstConsecutiveAndFlowControl) {
  // 17 bytes 0x00..0x10: FF 10 11 + 6 bytes, CF 21 + 7 bytes, CF 22 + 4 bytes (+ 3 pad).
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(iota_bytes(17, 0x00), 0.0), ok());
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x10, 0x11, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05}));
  EXPECT_FALSE(a.pop_frame(0.0));  // waits for the FC
  EXPECT_EQ(a.on_frame(fc_continue(kIdB), 0.0).status, IsoTpFrameStatus::kAccepted);
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x21, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C}));
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x22, 0x0D, 0x0E, 0x0F, 0x10, 0xCC, 0xCC, 0xCC}));
  EXPECT_EQ(send_results(a), std::vector{ok()});

  // The receiver announces BS 4, STmin 300 us (0xF3).
  IsoTpConfig receiver_config = peer_of(classic(false));
  receiver_config.block_size = 4;
  receiver_config.st_min_us = 300;
  IsoTpEngine b(receiver_config);
  EXPECT_EQ(b.on_frame(make_frame(kIdA, {0x10, 0x11, 0, 1, 2, 3, 4, 5}), 0.0).status,
            IsoTpFrameStatus::kAccepted);
  const CanFrame fc = pop(b);
  EXPECT_EQ(fc.id, kIdB);
  EXPECT_EQ(bytes_of(fc), (ByteList{0x30, 0x04, 0xF3}));
  b.on_frame(make_frame(kIdA, {0x21, 6, 7, 8, 9, 10, 11, 12}), 0.0);
  b.on_frame(make_frame(kIdA, {0x22, 13, 14, 15, 16}), 0.0);  // unpadded last CF
  EXPECT_EQ(messages(b), std::vector<Bytes>{iota_bytes(17, 0x00)});
}

TEST(IsoTpLayout, UnpaddedClassicLastConsecutiveFrameIsShort) {
  IsoTpEngine a(classic(false));
  ASSERT_EQ(a.start_send(iota_bytes(8, 0x40), 0.0), ok());
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x10, 0x08, 0x40, 0x41, 0x42, 0x43, 0x44, 0x45}));
  a.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x21, 0x46, 0x47}));
}

TEST(IsoTpLayout, SequenceNumberWrapsFrom15To0) {
  // 125 = 6 + 17 * 7 bytes: CFs with SN 1..15, 0, 1.
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(125), 0.0), ok());
  EXPECT_EQ(pop(a).data[0], 0x10);
  a.on_frame(fc_continue(kIdB), 0.0);
  ByteList pcis;
  while (std::optional<IsoTpTxFrame> tx = a.pop_frame(0.0)) pcis.push_back(tx->frame.data[0]);
  EXPECT_EQ(pcis, (ByteList{0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x2B, 0x2C,
                            0x2D, 0x2E, 0x2F, 0x20, 0x21}));
}

TEST(IsoTpLayout, FirstFrameLengthEscapeAbove4095Bytes) {
  const Bytes m4095 = distinct_bytes(4095), m4096 = distinct_bytes(4096),
              m5000 = distinct_bytes(5000);
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(m4095, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(a)), concat({0x1F, 0xFF}, slice(m4095, 0, 6)));
  a.abort_send(code(LinkErrc::kClosed));
  ASSERT_EQ(a.start_send(m4096, 0.0), ok());  // 4096 = 0x1000: 10 00 00 00 10 00
  EXPECT_EQ(bytes_of(pop(a)), concat({0x10, 0x00, 0x00, 0x00, 0x10, 0x00}, slice(m4096, 0, 2)));
  a.abort_send(code(LinkErrc::kClosed));
  ASSERT_EQ(a.start_send(m5000, 0.0), ok());  // 5000 = 0x1388
  EXPECT_EQ(bytes_of(pop(a)), concat({0x10, 0x00, 0x00, 0x00, 0x13, 0x88}, slice(m5000, 0, 2)));
  a.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(a)), concat({0x21}, slice(m5000, 2, 7)));

  IsoTpEngine f(fd(64, false));
  ASSERT_EQ(f.start_send(m5000, 0.0), ok());
  const CanFrame ff = pop(f);
  EXPECT_EQ(ff.len, 64);
  EXPECT_EQ(bytes_of(ff), concat({0x10, 0x00, 0x00, 0x00, 0x13, 0x88}, slice(m5000, 0, 58)));
  f.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(f)), concat({0x21}, slice(m5000, 58, 63)));
}

TEST(IsoTpLayout, CanFdSingleFrameEscapeAndPadding) {
  // 20 bytes on tx_dl 64: 00 14 + 20 = 22 bytes -> CAN FD length 24, two pad bytes.
  const Bytes m20 = distinct_bytes(20);
  IsoTpEngine unset(fd(64, false));
  ASSERT_EQ(unset.start_send(m20, 0.0), ok());
  const CanFrame sf = pop(unset);
  EXPECT_TRUE(sf.fd);
  EXPECT_TRUE(sf.brs);
  EXPECT_EQ(bytes_of(sf), concat(concat({0x00, 0x14}, m20), Bytes{0xCC, 0xCC}));
  IsoTpConfig aa_config = fd(64, true);
  aa_config.padding = 0xAA;
  IsoTpEngine aa(aa_config);
  ASSERT_EQ(aa.start_send(m20, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(aa)), concat(concat({0x00, 0x14}, m20), Bytes{0xAA, 0xAA}));

  // 62 bytes fill a 64-byte SF exactly.
  const Bytes m62 = distinct_bytes(62);
  ASSERT_EQ(unset.start_send(m62, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(unset)), concat({0x00, 0x3E}, m62));
  // Up to 7 bytes: the 1-byte PCI; lengths up to 8 are valid FD lengths as they are.
  ASSERT_EQ(unset.start_send({0xA1, 0xA2, 0xA3}, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(unset)), (ByteList{0x03, 0xA1, 0xA2, 0xA3}));
  ASSERT_EQ(aa.start_send({0xA1, 0xA2, 0xA3}, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(aa)), (ByteList{0x03, 0xA1, 0xA2, 0xA3, 0xAA, 0xAA, 0xAA, 0xAA}));
  // 8 bytes: 00 08 + 8 = 10 -> 12.
  ASSERT_EQ(unset.start_send(iota_bytes(8, 1), 0.0), ok());
  EXPECT_EQ(bytes_of(pop(unset)), (ByteList{0x00, 0x08, 1, 2, 3, 4, 5, 6, 7, 8, 0xCC, 0xCC}));
}

TEST(IsoTpLayout, CanFdFirstFrameFillsTxDlAndLastCfIsRoundedUp) {
  // 63 bytes on tx_dl 64: FF 10 3F + 62, CF 21 + 1 byte (2 bytes, a valid FD length).
  const Bytes m63 = distinct_bytes(63);
  IsoTpEngine a(fd(64, false));
  ASSERT_EQ(a.start_send(m63, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(a)), concat({0x10, 0x3F}, slice(m63, 0, 62)));
  a.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x21, m63[62]}));

  IsoTpEngine padded(fd(64, true));
  ASSERT_EQ(padded.start_send(m63, 0.0), ok());
  pop(padded);
  padded.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(padded)), (ByteList{0x21, m63[62], 0xCC, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC}));

  // 145 = 62 + 63 + 20: the last CF carries 21 bytes -> length 24, 3 pad bytes.
  const Bytes m145 = distinct_bytes(145);
  ASSERT_EQ(a.start_send(m145, 0.0), ok());
  EXPECT_EQ(bytes_of(pop(a)), concat({0x10, 0x91}, slice(m145, 0, 62)));
  a.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(a)), concat({0x21}, slice(m145, 62, 63)));
  EXPECT_EQ(bytes_of(pop(a)),
            concat(concat({0x22}, slice(m145, 125, 20)), Bytes{0xCC, 0xCC, 0xCC}));
}

TEST(IsoTpLayout, CanFdTxDl12) {
  IsoTpEngine a(fd(12, false));
  ASSERT_EQ(a.start_send(iota_bytes(10, 1), 0.0), ok());  // 00 0A + 10 = 12
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x00, 0x0A, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10}));
  ASSERT_EQ(a.start_send(iota_bytes(11, 1), 0.0), ok());  // FF 10 0B + 10, CF 21 + 1
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x10, 0x0B, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10}));
  a.on_frame(fc_continue(kIdB), 0.0);
  EXPECT_EQ(bytes_of(pop(a)), (ByteList{0x21, 11}));
}

TEST(IsoTpLayout, ExtendedIdsAndFlowControlPadding) {
  IsoTpConfig config = classic(true);
  config.extended_id = true;
  config.tx_id = 0x18DA10F1;
  config.rx_id = 0x18DAF110;
  IsoTpEngine b(config);
  CanFrame ff = make_frame(0x18DAF110, {0x10, 0x0A, 1, 2, 3, 4, 5, 6});
  EXPECT_EQ(b.on_frame(ff, 0.0).status, IsoTpFrameStatus::kNotForUs);  // 11-bit frame
  ff.extended = true;
  EXPECT_EQ(b.on_frame(ff, 0.0).status, IsoTpFrameStatus::kAccepted);
  const CanFrame fc = pop(b);
  EXPECT_EQ(fc.id, 0x18DA10F1u);
  EXPECT_TRUE(fc.extended);
  EXPECT_EQ(bytes_of(fc), (ByteList{0x30, 0x00, 0x00, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC}));
}

// ---- round trips between two engines, frame by frame against sim_link::plan_isotp ------------

struct RoundTripCase {
  const char* name;
  IsoTpConfig config;
  uint8_t block_size;
};

std::vector<RoundTripCase> round_trip_cases() {
  return {{"classic padded", classic(true), 0},    {"classic unpadded", classic(false), 0},
          {"classic bs3", classic(true), 3},       {"fd64 unpadded", fd(64, false), 0},
          {"fd64 padded bs2", fd(64, true), 2},    {"fd12 padded", fd(12, true), 0},
          {"fd32 unpadded bs5", fd(32, false), 5}, {"fd8", fd(8, false), 0}};
}

TEST(IsoTpRoundTrip, EveryFrameMatchesThePlanAndTheMessageArrivesWhole) {
  for (const RoundTripCase& c : round_trip_cases()) {
    for (std::size_t size : {1, 7, 8, 62, 63, 64, 1500, 4095, 4096, 5000}) {
      SCOPED_TRACE(std::string(c.name) + " size " + std::to_string(size));
      IsoTpConfig b_config = peer_of(c.config);
      b_config.block_size = c.block_size;
      IsoTpEngine a(c.config), b(b_config);
      const Bytes message = distinct_bytes(size, static_cast<uint8_t>(size));
      ASSERT_EQ(a.start_send(message, 0.0), ok());
      const PairRun run = pump(a, b);
      ASSERT_TRUE(run.settled);
      ASSERT_EQ(run.b_received.size(), 1u);
      EXPECT_TRUE(run.b_received[0] == message);
      EXPECT_EQ(run.a_results, std::vector{ok()});
      EXPECT_TRUE(run.b_rx_errors.empty());

      const sim_link::IsoTpPlan plan =
          plan_isotp(size, c.config.tx_dl, c.config.padding.has_value(), c.block_size);
      ASSERT_EQ(run.wire.size(), plan.frames.size());
      for (std::size_t i = 0; i < plan.frames.size(); ++i) {
        const bool fc = plan.frames[i].type == IsoTpFrameType::kFlowControl;
        EXPECT_EQ(run.wire[i].from, fc ? 'B' : 'A') << "frame " << i;
        EXPECT_EQ(run.wire[i].tx.type, plan.frames[i].type) << "frame " << i;
        EXPECT_EQ(run.wire[i].tx.frame.len, plan.frames[i].frame_bytes) << "frame " << i;
        EXPECT_EQ(run.wire[i].tx.frame.fd, c.config.fd) << "frame " << i;
      }
      EXPECT_EQ(a.stats().frames_sent, plan.data_frames());
      EXPECT_EQ(b.stats().fc_sent, plan.fc_frames());
      EXPECT_EQ(b.stats().frames_received, plan.data_frames());
      EXPECT_EQ(a.stats().fc_received, plan.fc_frames());
      EXPECT_EQ(b.stats().frames_dropped, 0u);
    }
  }
}

TEST(IsoTpRoundTrip, HandCountedFramesFor1500Bytes) {
  // Classic: FF 6 bytes + ceil(1494 / 7) = 214 CFs; FD 64: FF 62 + ceil(1438 / 63) = 23 CFs.
  // With BS 4, an FC after the FF and after every 4th CF while CFs remain: 1 + floor(213 / 4).
  const auto count = [](const IsoTpConfig& config, uint8_t block_size) {
    IsoTpConfig b_config = peer_of(config);
    b_config.block_size = block_size;
    IsoTpEngine a(config), b(b_config);
    EXPECT_EQ(a.start_send(distinct_bytes(1500), 0.0), ok());
    const PairRun run = pump(a, b);
    EXPECT_EQ(run.b_received.size(), 1u);
    return std::pair{a.stats().frames_sent, b.stats().fc_sent};
  };
  EXPECT_EQ(count(classic(true), 0), (std::pair<uint64_t, uint64_t>{215, 1}));
  EXPECT_EQ(count(fd(64, true), 0), (std::pair<uint64_t, uint64_t>{24, 1}));
  EXPECT_EQ(count(classic(true), 4), (std::pair<uint64_t, uint64_t>{215, 54}));
}

TEST(IsoTpRoundTrip, MessagesInBothDirectionsAtOnce) {
  IsoTpConfig a_config = classic(true);
  a_config.block_size = 2;
  IsoTpEngine a(a_config), b(peer_of(classic(false)));
  const Bytes to_b = distinct_bytes(1500, 1), to_a = distinct_bytes(700, 2);
  ASSERT_EQ(a.start_send(to_b, 0.0), ok());
  ASSERT_EQ(b.start_send(to_a, 0.0), ok());
  const PairRun run = pump(a, b);
  EXPECT_EQ(run.b_received, std::vector<Bytes>{to_b});
  EXPECT_EQ(run.a_received, std::vector<Bytes>{to_a});
  EXPECT_EQ(run.a_results, std::vector{ok()});
  EXPECT_EQ(run.b_results, std::vector{ok()});
  // b announced BS 0 (one FC), a announced BS 2: 1 + floor((ceil(694 / 7) - 1) / 2) = 50 FCs.
  EXPECT_EQ(a.stats().fc_sent, 50u);
  EXPECT_EQ(b.stats().fc_sent, 1u);
}

TEST(IsoTpRoundTrip, SuccessiveMessagesArriveInOrder) {
  IsoTpEngine a(fd(64, true)), b(peer_of(fd(64, true)));
  std::vector<Bytes> sent;
  std::vector<Bytes> received;
  double now_s = 0.0;
  for (std::size_t size : {5000, 3, 62, 63, 200}) {
    sent.push_back(distinct_bytes(size, static_cast<uint8_t>(size)));
    ASSERT_EQ(a.start_send(sent.back(), now_s), ok());
    EXPECT_EQ(a.start_send(distinct_bytes(4), now_s),
              std::make_error_code(std::errc::device_or_resource_busy));
    PairRun run = pump(a, b, now_s);
    for (Bytes& m : run.b_received) received.push_back(std::move(m));
    now_s += 1.0;
  }
  EXPECT_EQ(received, sent);
  EXPECT_EQ(b.stats().messages_received, 5u);
  EXPECT_EQ(a.stats().messages_sent, 5u);
}

TEST(IsoTpRoundTrip, EmptyAndOversizedSendsAreRefused) {
  IsoTpEngine a(classic(true));
  EXPECT_EQ(a.start_send({}, 0.0), std::make_error_code(std::errc::invalid_argument));
  EXPECT_EQ(a.start_send(Bytes(66001), 0.0), code(LinkErrc::kMessageTooLarge));
  EXPECT_FALSE(a.sending());
  EXPECT_FALSE(a.pop_frame(0.0));
  EXPECT_TRUE(send_results(a).empty());              // a refused start has no result
  EXPECT_EQ(a.start_send(Bytes(66000), 0.0), ok());  // the default maximum itself is fine
}

TEST(IsoTpRoundTrip, ReceiverAboveItsMaximumAnswersOverflow) {
  // 70000 > 66000: FF with the escape (70000 = 0x00011170), FC 32 00 00, the send fails.
  IsoTpConfig a_config = classic(true);
  a_config.max_message_bytes = 100000;  // the sender would, the receiver (default) will not
  IsoTpEngine a(a_config), b(peer_of(classic(true)));
  ASSERT_EQ(a.start_send(distinct_bytes(70000), 0.0), ok());
  const PairRun run = pump(a, b);
  ASSERT_EQ(run.wire.size(), 2u);
  EXPECT_EQ(bytes_of(run.wire[0].tx.frame),
            concat({0x10, 0x00, 0x00, 0x01, 0x11, 0x70}, slice(distinct_bytes(70000), 0, 2)));
  EXPECT_EQ(bytes_of(run.wire[1].tx.frame),
            (ByteList{0x32, 0x00, 0x00, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC}));
  EXPECT_EQ(run.a_results, std::vector{code(LinkErrc::kOverflow)});
  EXPECT_EQ(run.b_rx_errors, std::vector{code(LinkErrc::kMessageTooLarge)});
  EXPECT_TRUE(run.b_received.empty());
  EXPECT_EQ(a.stats().send_failures, 1u);

  IsoTpConfig large = fd(64, false);
  large.max_message_bytes = 70000;
  IsoTpEngine c(large), d(peer_of(large));
  ASSERT_EQ(c.start_send(distinct_bytes(70000), 0.0), ok());
  const PairRun big = pump(c, d);
  EXPECT_EQ(big.b_received, std::vector<Bytes>{distinct_bytes(70000)});
  EXPECT_EQ(big.a_results, std::vector{ok()});
}

// ---- flow control timing: STmin, BS, WAIT ------------------------------------------------------

std::vector<double> cf_times(const PairRun& run) {
  std::vector<double> times;
  for (const WireFrame& w : run.wire) {
    if (w.tx.type == IsoTpFrameType::kConsecutive) times.push_back(w.t_s);
  }
  return times;
}

TEST(IsoTpTiming, StMinSeparatesConsecutiveFrames) {
  for (const auto& [st_min_us, gap_s] : {std::pair{5000u, 0.005}, std::pair{300u, 0.0003},
                                         std::pair{1u, 0.0001}, std::pair{0u, 0.0}}) {
    SCOPED_TRACE(st_min_us);
    IsoTpConfig b_config = peer_of(classic(true));
    b_config.st_min_us = st_min_us;
    IsoTpEngine a(classic(true)), b(b_config);
    ASSERT_EQ(a.start_send(distinct_bytes(500), 0.0), ok());
    const PairRun run = pump(a, b);
    ASSERT_EQ(run.b_received.size(), 1u);
    const std::vector<double> times = cf_times(run);
    ASSERT_EQ(times.size(), 71u);          // ceil(494 / 7)
    EXPECT_DOUBLE_EQ(times.front(), 0.0);  // the first CF goes when the FC arrives
    for (std::size_t i = 1; i < times.size(); ++i) {
      EXPECT_NEAR(times[i] - times[i - 1], gap_s, 1e-9) << "CF " << i;
    }
  }
}

TEST(IsoTpTiming, StMinAlsoHoldsAcrossBlocks) {
  IsoTpConfig b_config = peer_of(classic(true));
  b_config.st_min_us = 2000;
  b_config.block_size = 3;
  IsoTpEngine a(classic(true)), b(b_config);
  ASSERT_EQ(a.start_send(distinct_bytes(100), 0.0), ok());  // 14 CFs, FCs after CF 3, 6, 9, 12
  const PairRun run = pump(a, b);
  ASSERT_EQ(run.b_received.size(), 1u);
  const std::vector<double> times = cf_times(run);
  ASSERT_EQ(times.size(), 14u);
  for (std::size_t i = 1; i < times.size(); ++i) EXPECT_NEAR(times[i] - times[i - 1], 0.002, 1e-9);
  EXPECT_EQ(b.stats().fc_sent, 5u);
}

TEST(IsoTpTiming, ReservedStMinFromThePeerMeans127Ms) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(20), 0.0), ok());
  pop(a);
  a.on_frame(fc_continue(kIdB, 0, 0x80), 0.0);
  EXPECT_TRUE(a.pop_frame(0.0));
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 0.127);
  EXPECT_FALSE(a.pop_frame(0.126));
  EXPECT_TRUE(a.pop_frame(0.127));
}

TEST(IsoTpTiming, PeerBlockSizeMakesTheSenderWaitAgain) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(100), 0.0), ok());
  pop(a);
  a.on_frame(fc_continue(kIdB, 2), 0.0);
  EXPECT_EQ(pop(a, 0.1).data[0], 0x21);
  EXPECT_EQ(pop(a, 0.2).data[0], 0x22);
  EXPECT_FALSE(a.pop_frame(0.3));              // block done: waits for the next FC
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.2);  // N_Bs from the last CF
  a.on_frame(fc_continue(kIdB, 2), 0.5);
  EXPECT_EQ(pop(a, 0.5).data[0], 0x23);
}

TEST(IsoTpTiming, ReportedSendTimesRebaseStMinNBsAndNCr) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(30), 0.0), ok());  // FF + 4 CFs
  pop(a, 0.0);
  a.on_frame_sent(IsoTpFrameType::kFirst, 0.3);  // the FF left late: N_Bs runs from 0.3
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.3);
  a.on_frame(fc_continue(kIdB, 2, 0x0A), 0.4);  // BS 2, STmin 10 ms
  EXPECT_EQ(pop(a, 0.4).data[0], 0x21);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 0.41);
  a.on_frame_sent(IsoTpFrameType::kConsecutive, 0.45);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 0.46);  // the gap counts from the send
  EXPECT_FALSE(a.pop_frame(0.459));
  EXPECT_EQ(pop(a, 0.46).data[0], 0x22);
  a.on_frame_sent(IsoTpFrameType::kConsecutive, 0.2);  // earlier than the pop: no change
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.46);         // block done: N_Bs
  a.on_frame_sent(IsoTpFrameType::kConsecutive, 0.5);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.5);

  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6}), 0.0);
  EXPECT_EQ(pop(b, 0.0).data[0], 0x30);
  b.on_frame_sent(IsoTpFrameType::kFlowControl, 0.25);
  EXPECT_DOUBLE_EQ(b.next_deadline_s(), 1.25);
}

TEST(IsoTpTiming, FlowControlWaitRestartsNBs) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(20), 0.0), ok());
  pop(a);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.0);
  EXPECT_EQ(a.on_frame(make_frame(kIdB, {0x31, 0x00, 0x00}), 0.9).status,
            IsoTpFrameStatus::kAccepted);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 1.9);
  a.poll(1.5);
  EXPECT_TRUE(a.sending());
  EXPECT_FALSE(a.pop_frame(1.5));
  a.on_frame(fc_continue(kIdB), 1.8);
  EXPECT_EQ(pop(a, 1.8).data[0], 0x21);
  EXPECT_EQ(pop(a, 1.8).data[0], 0x22);
  EXPECT_EQ(send_results(a), std::vector{ok()});
  EXPECT_EQ(a.stats().fc_wait_received, 1u);

  IsoTpEngine stalled(classic(true));  // WAIT and then nothing: N_Bs from the WAIT
  ASSERT_EQ(stalled.start_send(distinct_bytes(20), 0.0), ok());
  pop(stalled);
  stalled.on_frame(make_frame(kIdB, {0x31, 0x00, 0x00}), 0.9);
  stalled.poll(1.899);
  EXPECT_TRUE(send_results(stalled).empty());
  stalled.poll(1.9);
  EXPECT_EQ(send_results(stalled), std::vector{code(LinkErrc::kTimeoutBs)});
}

// ---- timeouts ---------------------------------------------------------------------------------

TEST(IsoTpTimeout, NoFlowControlEndsTheSendWithNBs) {
  IsoTpConfig config = classic(true);
  config.n_bs_timeout_s = 0.25;
  IsoTpEngine a(config);
  ASSERT_EQ(a.start_send(distinct_bytes(100), 2.0), ok());
  pop(a, 2.0);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 2.25);
  a.poll(2.2499);
  EXPECT_TRUE(send_results(a).empty());
  a.poll(2.25);
  EXPECT_EQ(send_results(a), std::vector{code(LinkErrc::kTimeoutBs)});
  EXPECT_FALSE(a.sending());
  EXPECT_TRUE(std::isinf(a.next_deadline_s()));
  EXPECT_EQ(a.stats().send_failures, 1u);
  // A late FC is unexpected now.
  EXPECT_EQ(a.on_frame(fc_continue(kIdB), 3.0).error, code(LinkErrc::kUnexpectedFrame));
  EXPECT_FALSE(a.pop_frame(3.0));
}

TEST(IsoTpTimeout, WithTransmitConfirmationsNBsRunsFromTheFirstFramesConfirmation) {
  // The FF is popped at 2.0 but waits on a busy bus; it is confirmed at 2.6. N_Bs (0.25 s) runs
  // from 2.6, not from the pop; before the confirmation the engine waits N_As (0.5 s) + N_Bs.
  IsoTpConfig config = classic(true);
  config.n_bs_timeout_s = 0.25;
  config.n_as_timeout_s = 0.5;
  IsoTpEngine a(config);
  a.expect_tx_confirmations();
  ASSERT_EQ(a.start_send(distinct_bytes(100), 2.0), ok());
  pop(a, 2.0);
  const auto ff = sim_link::IsoTpFrameType::kFirst;
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 2.75);
  a.on_frame_sent(ff, 2.01);  // the write completed: no change, N_As still runs
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 2.75);
  a.on_frame_confirmed(ff, 2.6);
  EXPECT_DOUBLE_EQ(a.next_deadline_s(), 2.85);
  a.poll(2.8499);
  EXPECT_TRUE(send_results(a).empty());
  a.poll(2.85);
  EXPECT_EQ(send_results(a), std::vector{code(LinkErrc::kTimeoutBs)});

  // A confirmation that never comes: N_As + N_Bs after the pop.
  IsoTpEngine b(config);
  b.expect_tx_confirmations();
  ASSERT_EQ(b.start_send(distinct_bytes(100), 0.0), ok());
  pop(b, 0.0);
  b.poll(0.7499);
  EXPECT_TRUE(send_results(b).empty());
  b.poll(0.75);
  EXPECT_EQ(send_results(b), std::vector{code(LinkErrc::kTimeoutBs)});

  // The receiver: N_Cr after its FC runs from the FC's confirmation.
  IsoTpConfig peer = peer_of(classic(true));
  peer.n_as_timeout_s = 0.5;
  IsoTpEngine r(peer);
  r.expect_tx_confirmations();
  r.on_frame(make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6}), 0.0);
  pop(r);
  const auto fc = sim_link::IsoTpFrameType::kFlowControl;
  EXPECT_DOUBLE_EQ(r.next_deadline_s(), 1.5);  // N_Ar + N_Cr
  r.on_frame_confirmed(fc, 0.2);
  EXPECT_DOUBLE_EQ(r.next_deadline_s(), 1.2);
}

TEST(IsoTpTimeout, MissingConsecutiveFrameEndsTheReceptionWithNCr) {
  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6}), 0.0);
  pop(b);  // FC
  EXPECT_DOUBLE_EQ(b.next_deadline_s(), 1.0);
  b.on_frame(make_frame(kIdA, {0x21, 7, 8, 9, 10, 11, 12, 13}), 0.5);
  EXPECT_DOUBLE_EQ(b.next_deadline_s(), 1.5);
  b.poll(1.4999);
  EXPECT_TRUE(b.receiving());
  b.poll(1.5);
  EXPECT_FALSE(b.receiving());
  EXPECT_EQ(receive_errors(b), std::vector{code(LinkErrc::kTimeoutCr)});
  EXPECT_EQ(b.on_frame(make_frame(kIdA, {0x22, 14, 15, 16, 17, 18, 19, 20}), 1.6).error,
            code(LinkErrc::kUnexpectedFrame));
  EXPECT_TRUE(messages(b).empty());
  EXPECT_EQ(b.stats().receive_failures, 1u);
}

TEST(IsoTpTimeout, AFrameArrivingAfterItsDeadlineIsTooLate) {
  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 8, 1, 2, 3, 4, 5, 6}), 0.0);
  // No poll in between: on_frame fires the due N_Cr first.
  EXPECT_EQ(b.on_frame(make_frame(kIdA, {0x21, 7, 8}), 1.0).error,
            code(LinkErrc::kUnexpectedFrame));
  EXPECT_EQ(receive_errors(b), std::vector{code(LinkErrc::kTimeoutCr)});
  EXPECT_TRUE(messages(b).empty());
}

// ---- rejected frames --------------------------------------------------------------------------

TEST(IsoTpReject, WrongSequenceAbandonsTheReception) {
  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6}), 0.0);
  const IsoTpFrameResult result =
      b.on_frame(make_frame(kIdA, {0x22, 7, 8, 9, 10, 11, 12, 13}), 0.0);
  EXPECT_EQ(result.status, IsoTpFrameStatus::kDropped);
  EXPECT_EQ(result.error, code(LinkErrc::kWrongSequence));
  EXPECT_FALSE(b.receiving());
  EXPECT_EQ(receive_errors(b), std::vector{code(LinkErrc::kWrongSequence)});
  EXPECT_EQ(b.on_frame(make_frame(kIdA, {0x21, 7, 8, 9, 10, 11, 12, 13}), 0.0).error,
            code(LinkErrc::kUnexpectedFrame));
  EXPECT_TRUE(messages(b).empty());
  EXPECT_EQ(b.stats().frames_dropped, 2u);
}

struct MalformedCase {
  const char* name;
  IsoTpConfig config;           // the receiver's
  std::vector<CanFrame> setup;  // accepted first
  CanFrame frame;
  LinkErrc expected;
  bool abandons;  // a reception was in progress and ends
};

CanFrame fd_frame(const ByteList& bytes) { return make_frame(kIdA, bytes, false, true); }

CanFrame oversized_len_frame() {
  CanFrame frame = make_frame(kIdA, {0x05, 1, 2, 3, 4, 5});
  frame.len = 200;  // beyond the 64-byte array
  return frame;
}

std::vector<MalformedCase> malformed_cases() {
  const IsoTpConfig c = peer_of(classic(true));
  const IsoTpConfig f = peer_of(fd(64, false));
  const CanFrame ff20 = make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6});
  const CanFrame fd_ff_dl8 = fd_frame({0x10, 20, 1, 2, 3, 4, 5, 6});
  using E = LinkErrc;
  return {
      {"SF_DL 0", c, {}, make_frame(kIdA, {0x00, 1, 2, 3, 4, 5, 6, 7}), E::kMalformedFrame, false},
      {"SF_DL beyond frame", c, {}, make_frame(kIdA, {0x07, 1, 2, 3}), E::kMalformedFrame, false},
      {"SF_DL 8 classic",
       c,
       {},
       make_frame(kIdA, {0x08, 1, 2, 3, 4, 5, 6, 7}),
       E::kMalformedFrame,
       false},
      {"FD SF > 8 without escape",
       f,
       {},
       fd_frame(concat({0x05}, distinct_bytes(11))),
       E::kMalformedFrame,
       false},
      {"FD SF escape beyond frame",
       f,
       {},
       fd_frame(concat({0x00, 11}, distinct_bytes(10))),
       E::kMalformedFrame,
       false},
      {"FD SF escape length 0",
       f,
       {},
       fd_frame(concat({0x00, 0}, distinct_bytes(10))),
       E::kMalformedFrame,
       false},
      {"FF shorter than 8",
       c,
       {},
       make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5}),
       E::kMalformedFrame,
       false},
      {"FF_DL 7 fits an SF",
       c,
       {},
       make_frame(kIdA, {0x10, 7, 1, 2, 3, 4, 5, 6}),
       E::kMalformedFrame,
       false},
      {"FD FF_DL 62 fits an SF",
       f,
       {},
       fd_frame(concat({0x10, 62}, distinct_bytes(62))),
       E::kMalformedFrame,
       false},
      {"FF escape for 4095",
       c,
       {},
       make_frame(kIdA, {0x10, 0, 0, 0, 0x0F, 0xFF, 1, 2}),
       E::kMalformedFrame,
       false},
      {"FF escape for 0",
       c,
       {},
       make_frame(kIdA, {0x10, 0, 0, 0, 0, 0, 1, 2}),
       E::kMalformedFrame,
       false},
      {"CF truncated", c, {ff20}, make_frame(kIdA, {0x21, 1, 2}), E::kMalformedFrame, true},
      {"CF without data", c, {ff20}, make_frame(kIdA, {0x21}), E::kMalformedFrame, true},
      {"CF longer than the FF",
       f,
       {fd_ff_dl8},
       fd_frame(concat({0x21}, distinct_bytes(11))),
       E::kMalformedFrame,
       true},
      {"SF_DL 0 during a reception",
       c,
       {ff20},
       make_frame(kIdA, {0x00, 1}),
       E::kMalformedFrame,
       true},
      {"len beyond 64", c, {}, oversized_len_frame(), E::kMalformedFrame, false},
      {"classic len 9",
       c,
       {},
       make_frame(kIdA, {0x05, 1, 2, 3, 4, 5, 6, 7, 8}),
       E::kMalformedFrame,
       false},
      {"FD frame on a classic link", c, {}, fd_frame({0x03, 1, 2, 3}), E::kMalformedFrame, false},
      {"empty frame", c, {}, make_frame(kIdA, {}), E::kMalformedFrame, false},
      {"reserved PCI type", c, {ff20}, make_frame(kIdA, {0x45, 1, 2}), E::kMalformedFrame, false},
      {"CF while idle", c, {}, make_frame(kIdA, {0x21, 1, 2, 3}), E::kUnexpectedFrame, false},
      {"FC while not sending", c, {}, make_frame(kIdA, {0x30, 0, 0}), E::kUnexpectedFrame, false},
  };
}

TEST(IsoTpReject, MalformedFramesAreDroppedAndNothingIsDelivered) {
  for (const MalformedCase& m : malformed_cases()) {
    SCOPED_TRACE(m.name);
    IsoTpEngine b(m.config);
    for (const CanFrame& frame : m.setup) {
      ASSERT_EQ(b.on_frame(frame, 0.0).status, IsoTpFrameStatus::kAccepted);
    }
    const IsoTpFrameResult result = b.on_frame(m.frame, 0.0);
    EXPECT_EQ(result.status, IsoTpFrameStatus::kDropped);
    EXPECT_EQ(result.error, code(m.expected));
    EXPECT_TRUE(messages(b).empty());
    EXPECT_EQ(b.stats().frames_dropped, 1u);
    EXPECT_EQ(b.receiving(), !m.setup.empty() && !m.abandons);
    EXPECT_EQ(receive_errors(b).size(), m.abandons ? 1u : 0u);
    // The engine still works: a valid SF right after is delivered.
    EXPECT_EQ(b.on_frame(make_frame(kIdA, {0x02, 0xAB, 0xCD}), 0.0).status,
              IsoTpFrameStatus::kAccepted);
    EXPECT_EQ(messages(b), std::vector<Bytes>{Bytes({0xAB, 0xCD})});
  }
}

TEST(IsoTpReject, BoundaryLengthsThatAreValidAreAccepted) {
  // Positive controls next to the malformed cases above.
  IsoTpEngine f(peer_of(fd(64, false)));
  EXPECT_EQ(f.on_frame(fd_frame(concat({0x10, 63}, distinct_bytes(62))), 0.0).status,
            IsoTpFrameStatus::kAccepted);  // FF_DL 63 is the FD minimum for CAN_DL 64
  EXPECT_EQ(f.on_frame(fd_frame(concat({0x00, 10}, distinct_bytes(10))), 0.0).status,
            IsoTpFrameStatus::kAccepted);  // SF_DL = CAN_DL - 2 (and replaces the reception)
  EXPECT_EQ(receive_errors(f), std::vector{code(LinkErrc::kUnexpectedFrame)});
  EXPECT_EQ(messages(f), std::vector<Bytes>{distinct_bytes(10)});
  IsoTpEngine c(peer_of(classic(false)));
  EXPECT_EQ(c.on_frame(make_frame(kIdA, {0x10, 0, 0, 0, 0x10, 0x00, 1, 2}), 0.0).status,
            IsoTpFrameStatus::kAccepted);  // escape for 4096
  EXPECT_EQ(c.on_frame(make_frame(kIdA, {0x07, 1, 2, 3, 4, 5, 6, 7}), 0.0).status,
            IsoTpFrameStatus::kAccepted);
  EXPECT_EQ(c.on_frame(make_frame(kIdA, {0x10, 8, 1, 2, 3, 4, 5, 6}), 0.0).status,
            IsoTpFrameStatus::kAccepted);  // FF_DL 8 is the classic minimum
  EXPECT_EQ(c.on_frame(make_frame(kIdA, {0x21, 7, 8}), 0.0).status, IsoTpFrameStatus::kAccepted);
  EXPECT_EQ(messages(c), (std::vector{iota_bytes(7, 1), iota_bytes(8, 1)}));
}

TEST(IsoTpReject, ReservedPciDuringAReceptionLeavesItRunning) {
  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 9, 1, 2, 3, 4, 5, 6}), 0.0);
  EXPECT_EQ(b.on_frame(make_frame(kIdA, {0xF0, 1}), 0.0).error, code(LinkErrc::kMalformedFrame));
  b.on_frame(make_frame(kIdA, {0x21, 7, 8, 9}), 0.0);
  EXPECT_EQ(messages(b), std::vector<Bytes>{iota_bytes(9, 1)});
}

TEST(IsoTpReject, NewFirstFrameReplacesAReceptionInProgress) {
  IsoTpEngine b(peer_of(classic(true)));
  b.on_frame(make_frame(kIdA, {0x10, 20, 1, 2, 3, 4, 5, 6}), 0.0);
  b.on_frame(make_frame(kIdA, {0x10, 9, 11, 12, 13, 14, 15, 16}), 0.0);
  EXPECT_EQ(receive_errors(b), std::vector{code(LinkErrc::kUnexpectedFrame)});
  b.on_frame(make_frame(kIdA, {0x21, 17, 18, 19}), 0.0);
  EXPECT_EQ(messages(b), std::vector<Bytes>{iota_bytes(9, 11)});
  EXPECT_TRUE(b.pop_frame(0.0));  // two FCs were queued, one per FF
  EXPECT_TRUE(b.pop_frame(0.0));
  EXPECT_FALSE(b.pop_frame(0.0));
}

TEST(IsoTpReject, BadFlowControlEndsTheSend) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(20), 0.0), ok());
  pop(a);
  EXPECT_EQ(a.on_frame(make_frame(kIdB, {0x35, 0, 0}), 0.0).error, code(LinkErrc::kMalformedFrame));
  EXPECT_EQ(send_results(a), std::vector{code(LinkErrc::kMalformedFrame)});
  EXPECT_FALSE(a.sending());

  ASSERT_EQ(a.start_send(distinct_bytes(20), 0.0), ok());
  pop(a);
  EXPECT_EQ(a.on_frame(make_frame(kIdB, {0x30, 0}), 0.0).error, code(LinkErrc::kMalformedFrame));
  EXPECT_EQ(send_results(a), std::vector{code(LinkErrc::kMalformedFrame)});

  ASSERT_EQ(a.start_send(distinct_bytes(20), 0.0),
            ok());  // an FC before the FF went out is ignored
  EXPECT_EQ(a.on_frame(fc_continue(kIdB), 0.0).error, code(LinkErrc::kUnexpectedFrame));
  EXPECT_EQ(pop(a).data[0], 0x10);
  EXPECT_FALSE(a.pop_frame(0.0));
}

TEST(IsoTpReject, FramesForOtherIdsAreIgnoredNotCounted) {
  IsoTpEngine b(peer_of(classic(true)));
  EXPECT_EQ(b.on_frame(make_frame(0x123, {0x02, 1, 2}), 0.0).status, IsoTpFrameStatus::kNotForUs);
  EXPECT_EQ(b.on_frame(make_frame(kIdB, {0x02, 1, 2}), 0.0).status,
            IsoTpFrameStatus::kNotForUs);  // our own tx id
  EXPECT_EQ(b.stats().frames_ignored, 2u);
  EXPECT_EQ(b.stats().frames_received, 0u);
  EXPECT_TRUE(messages(b).empty());
}

TEST(IsoTpReject, AbortSendReportsTheGivenError) {
  IsoTpEngine a(classic(true));
  ASSERT_EQ(a.start_send(distinct_bytes(100), 0.0), ok());
  pop(a);
  a.abort_send(std::make_error_code(std::errc::io_error));
  EXPECT_EQ(send_results(a), std::vector{std::make_error_code(std::errc::io_error)});
  EXPECT_FALSE(a.sending());
  EXPECT_FALSE(a.pop_frame(10.0));
}

// ---- robustness properties --------------------------------------------------------------------

// The frames of a message, each cut to every shorter length in turn; content bytes (PCI +
// message bytes) per frame from the independent plan. With these configs no cut FF can be
// re-read against a padded last CF (ISO-TP has no checksum; such a cut would go unnoticed).
TEST(IsoTpProperty, EveryTruncationDeliversTheMessageWholeOrNothing) {
  for (const IsoTpConfig& config : {classic(true), classic(false), fd(64, true), fd(16, false)}) {
    for (std::size_t size : {5, 20, 100, 300}) {
      SCOPED_TRACE("tx_dl " + std::to_string(config.tx_dl) + " size " + std::to_string(size));
      const Bytes message = distinct_bytes(size, 9);
      IsoTpEngine a(config), b(peer_of(config));
      ASSERT_EQ(a.start_send(message, 0.0), ok());
      const PairRun run = pump(a, b);
      std::vector<CanFrame> data;
      for (const WireFrame& w : run.wire) {
        if (w.from == 'A') data.push_back(w.tx.frame);
      }
      const sim_link::IsoTpPlan plan = plan_isotp(size, config.tx_dl, config.padding.has_value());
      std::vector<std::size_t> content;
      for (const sim_link::IsoTpFrame& p : plan.frames) {
        if (p.type != IsoTpFrameType::kFlowControl)
          content.push_back(p.pci_bytes + p.payload_bytes);
      }
      ASSERT_EQ(data.size(), content.size());
      for (std::size_t i = 0; i < data.size(); ++i) {
        for (std::size_t len = 0; len < data[i].len; ++len) {
          IsoTpEngine rx(peer_of(config));
          for (std::size_t j = 0; j < data.size(); ++j) {
            CanFrame frame = data[j];
            if (j == i) frame.len = static_cast<uint8_t>(len);
            rx.on_frame(frame, 0.0);
          }
          // Only the final frame (SF or last CF) may lose bytes, and only padding, at a length
          // the frame format allows; any other cut loses message bytes or the FF/CF length.
          const bool survives = i + 1 == data.size() && len >= content[i] &&
                                (!config.fd || sim_link::is_valid_can_fd_length(len));
          if (survives) {
            EXPECT_EQ(messages(rx), std::vector<Bytes>{message}) << "frame " << i << " len " << len;
          } else {
            EXPECT_TRUE(messages(rx).empty()) << "frame " << i << " len " << len;
            EXPECT_FALSE(rx.stats().frames_dropped == 0 && !rx.receiving())
                << "frame " << i << " len " << len;  // refused, or still waiting for bytes
          }
        }
      }
    }
  }
}

CanFrame garbage_frame(std::mt19937& rng, const IsoTpConfig& config) {
  std::uniform_int_distribution<int> byte(0, 255), percent(0, 99);
  CanFrame frame;
  const int id_pick = percent(rng);
  frame.id = id_pick < 70 ? config.rx_id : (id_pick < 85 ? config.tx_id : 0x123);
  frame.extended = percent(rng) < 5;
  frame.fd = percent(rng) < 80;
  frame.brs = frame.fd && percent(rng) < 50;
  static constexpr uint8_t kLengths[] = {0,  1,  2,  3,  5,  7, 8,  12, 16,
                                         20, 24, 32, 48, 64, 9, 65, 255};
  frame.len = kLengths[std::uniform_int_distribution<std::size_t>(0, std::size(kLengths) - 1)(rng)];
  for (uint8_t& b : frame.data) b = static_cast<uint8_t>(byte(rng));
  // Mostly plausible PCIs: SF/FF/CF/FC with random nibbles, some small FF lengths.
  frame.data[0] = static_cast<uint8_t>(((percent(rng) % 5) << 4) | (byte(rng) & 0x0F));
  if (percent(rng) < 30) frame.data[1] = static_cast<uint8_t>(byte(rng) % 80);
  return frame;
}

TEST(IsoTpProperty, RandomGarbageNeverBreaksTheEngine) {
  IsoTpConfig config = peer_of(fd(64, false));
  config.block_size = 3;
  config.max_message_bytes = 3000;
  IsoTpEngine engine(config);
  std::mt19937 rng(20240611);
  std::uniform_real_distribution<double> step_s(0.0, 0.05);
  double now_s = 0.0;
  std::size_t delivered = 0, rx_errors = 0, results = 0, accepted = 0, dropped = 0;
  constexpr std::size_t kFrames = 10000;
  for (std::size_t i = 0; i < kFrames; ++i) {
    if (!engine.sending()) {
      EXPECT_EQ(engine.start_send(distinct_bytes(200), now_s), ok());
    }
    const IsoTpFrameResult result = engine.on_frame(garbage_frame(rng, config), now_s);
    accepted += result.status == IsoTpFrameStatus::kAccepted ? 1 : 0;
    dropped += result.status == IsoTpFrameStatus::kDropped ? 1 : 0;
    if (result.status == IsoTpFrameStatus::kDropped) {
      EXPECT_TRUE(result.error) << i;
    }
    while (std::optional<IsoTpTxFrame> tx = engine.pop_frame(now_s)) {
      EXPECT_TRUE(is_valid(tx->frame));
      EXPECT_EQ(tx->frame.id, config.tx_id);
    }
    for (const Bytes& m : messages(engine)) {
      EXPECT_GE(m.size(), 1u);
      EXPECT_LE(m.size(), config.max_message_bytes);
      ++delivered;
    }
    rx_errors += receive_errors(engine).size();
    results += send_results(engine).size();
    now_s += step_s(rng);
    engine.poll(now_s);
  }
  const IsoTpStats& stats = engine.stats();
  EXPECT_EQ(stats.frames_received + stats.frames_ignored, kFrames);
  EXPECT_EQ(stats.frames_dropped, dropped);
  EXPECT_EQ(accepted + dropped, stats.frames_received);
  EXPECT_EQ(stats.messages_received, delivered);
  EXPECT_EQ(stats.receive_failures, rx_errors);
  EXPECT_EQ(stats.messages_sent + stats.send_failures, results);
  // The generator reached every path: deliveries, abandoned receptions, ended sends.
  EXPECT_GT(delivered, 100u);
  EXPECT_GT(rx_errors, 10u);
  EXPECT_GT(results, 10u);
  EXPECT_GT(dropped, 1000u);

  // Afterwards the engine talks to a clean peer again.
  now_s += 10.0;
  engine.poll(now_s);
  IsoTpEngine peer(peer_of(config));
  ASSERT_EQ(peer.start_send(distinct_bytes(1500, 3), now_s), ok());
  const PairRun run = pump(peer, engine, now_s);
  EXPECT_EQ(run.b_received, std::vector<Bytes>{distinct_bytes(1500, 3)});
  EXPECT_EQ(run.a_results, std::vector{ok()});
}

}  // namespace
}  // namespace qlio::link
