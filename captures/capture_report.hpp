#pragma once
// Text, CSV and JSON views of a CaptureAnalysis / CaptureComparison (qlio capture analyze /
// compare). Pure formatting: strings and JSON values, no files.

#include <nlohmann/json.hpp>
#include <string>

#include "captures/capture_analysis.hpp"

namespace qlio::captures {

/// The whole analysis: link, totals (frames, payload_bytes, wire_bits, ...), per_type, scans,
/// buckets, utilization bins, problems; with_messages adds the per-message records.
nlohmann::json to_json(const CaptureAnalysis& analysis, bool with_messages = false);
nlohmann::json to_json(const CaptureComparison& comparison);

/// The summary (totals, per message type, problems) as aligned text lines.
std::string format_summary(const CaptureAnalysis& analysis);
/// One line per scan: id, measurements, payload/overhead/wire bits, bits per measurement,
/// overhead share, busy time, latency.
std::string format_scan_table(const CaptureAnalysis& analysis);
/// The per-scan rows as CSV with a header line (the same columns as format_scan_table).
std::string format_scan_csv(const CaptureAnalysis& analysis);
/// Both captures' matched scans side by side with their differences, then the means.
std::string format_comparison(const CaptureComparison& comparison);

}  // namespace qlio::captures
