#pragma once
// Helpers for the transport tests: drive an io_context until a condition holds, test payloads.

#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <functional>
#include <string>
#include <system_error>
#include <vector>

#include "link/isotp.hpp"
#include "link/transport.hpp"
#include "tests/link/bytes_test_util.hpp"

namespace qlio::link::test {

/// The ISO-TP settings of one end as the daemons use them (daemons::isotp_config: ids 0x7E0 from
/// the co-processor end, 0x7E8 from the other, CAN FD with BRS and tx_dl 64, 0xCC padding).
inline IsoTpConfig daemon_isotp_config(bool coprocessor_end, bool fd) {
  IsoTpConfig c;
  c.tx_id = coprocessor_end ? 0x7E0 : 0x7E8;
  c.rx_id = coprocessor_end ? 0x7E8 : 0x7E0;
  c.fd = fd;
  c.tx_dl = fd ? 64 : 8;
  c.brs = fd;
  c.padding = 0xCC;
  return c;
}

/// Runs io until done() or the timeout; true if done.
inline bool run_until(boost::asio::io_context& io, const std::function<bool()>& done,
                      std::chrono::milliseconds timeout = std::chrono::seconds(5)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!done() && std::chrono::steady_clock::now() < deadline) {
    if (io.stopped()) io.restart();  // it ran out of work once; later posts need a restart
    io.run_one_for(std::chrono::milliseconds(10));
  }
  return done();
}

/// The name of the vcan interface the SocketCAN tests use: $QLIO_VCAN, else vcan0.
inline std::string vcan_name() {
  const char* name = std::getenv("QLIO_VCAN");
  return name != nullptr && *name != '\0' ? name : "vcan0";
}

/// Receives `count` messages on `end` one after the other into out (errors end the loop).
inline void receive_n(Transport& end, std::size_t count, std::vector<Bytes>& out,
                      std::vector<std::error_code>& errors) {
  if (out.size() + errors.size() >= count) return;
  end.async_receive([&end, count, &out, &errors](std::error_code ec, Bytes message) {
    if (ec) {
      errors.push_back(ec);
      return;
    }
    out.push_back(std::move(message));
    receive_n(end, count, out, errors);
  });
}

}  // namespace qlio::link::test
