#pragma once
// Pieces shared by the daemons' reports.

#include <chrono>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <vector>

#include "link/transport.hpp"

namespace qlio::daemons {

struct LatencySummary {
  std::size_t count = 0;
  double p50_ms = 0.0, p99_ms = 0.0, max_ms = 0.0;
};

/// Nearest-rank percentiles (p99 of fewer than 100 values is the largest).
LatencySummary summarize_latency(std::vector<double> latencies_ms);

/// A time point of the steady clock (CLOCK_MONOTONIC: one per machine, shared by its processes)
/// in ns; 0 for a default one.
int64_t steady_ns(std::chrono::steady_clock::time_point t);

nlohmann::json to_json(const link::TransportStats& stats);
nlohmann::json to_json(const LatencySummary& latency);

}  // namespace qlio::daemons
