#pragma once
// The capture analyzer against the senders' own counters: `qlio capture analyze CAPTURE --json`
// on a HIL run's capture (the link spec from the report.json next to it) must count, per
// direction, exactly the frames, link bytes, messages and message bytes that each daemon's
// TransportStats counted as sent (report.json: coprocessor_transport, host_transport).

#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {

inline void expect_capture_matches_senders(const nlohmann::json& report) {
  const std::string capture = report["capture"].get<std::string>();
  const CliRun run = run_qlio({"capture", "analyze", capture, "--json"});
  ASSERT_EQ(run.code, 0) << run.err;
  const nlohmann::json a = nlohmann::json::parse(run.out);
  const auto& totals = a["totals"];
  const auto& cop = report["coprocessor_transport"];
  const auto& host = report["host_transport"];
  EXPECT_EQ(a["link"], report["link"]);
  EXPECT_EQ(a["problems"]["total"], 0) << a["problems"].dump(2);
  const auto sent = [](const nlohmann::json& stats, const char* key) {
    return stats[key].get<uint64_t>();
  };
  for (const auto& [direction, stats] :
       {std::pair<std::string, nlohmann::json>{"coprocessor_to_host", cop},
        std::pair<std::string, nlohmann::json>{"host_to_coprocessor", host}}) {
    SCOPED_TRACE(direction);
    const auto& d = totals[direction];
    // Link frames and their bytes (CAN: data frames and flow control, data bytes; UART: frames,
    // wire bytes; SPI: transfers carrying a segment, bytes clocked out).
    EXPECT_EQ(d["frames"].get<uint64_t>(), sent(stats, "frames_sent"));
    EXPECT_EQ(d["payload_bytes"].get<uint64_t>(), sent(stats, "wire_bytes_sent"));
    // QLIO messages and their bits.
    EXPECT_EQ(d["messages"]["messages"].get<uint64_t>(), sent(stats, "messages_sent"));
    EXPECT_EQ(d["messages"]["payload_bits"].get<uint64_t>(), 8 * sent(stats, "payload_bytes_sent"));
  }
  const std::string link = report["link"].get<std::string>();
  if (link.starts_with("can")) {
    EXPECT_EQ(totals["frames"].get<uint64_t>(),
              sent(cop, "frames_sent") + sent(host, "frames_sent"));
    EXPECT_EQ(totals["payload_bytes"].get<uint64_t>(),
              sent(cop, "wire_bytes_sent") + sent(host, "wire_bytes_sent"));
  }
  EXPECT_EQ(totals["payload_bits"].get<uint64_t>(),
            8 * (sent(cop, "payload_bytes_sent") + sent(host, "payload_bytes_sent")));
  EXPECT_GT(a["scans"].size(), 0u);
}

}  // namespace qlio::test
