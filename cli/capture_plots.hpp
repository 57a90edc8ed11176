#pragma once
// The figures of a capture analysis (`qlio capture analyze FILE --plots DIR`, the run report):
// bits per LiDAR scan over time (payload and overhead stacked), link utilization over time, the
// POSE_REQUEST -> STATE_UPDATE latency histogram and measurements per rQ bucket; for `compare`,
// the bits per scan of both captures. The builders are pure (data and script text, see plots.hpp).

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "captures/capture_analysis.hpp"
#include "cli/plots.hpp"

namespace qlio::cli {

/// One bin of a histogram: [lo, hi) (the last bin includes hi) and the values in it.
struct HistogramBin {
  double lo = 0.0;
  double hi = 0.0;
  uint64_t count = 0;
};

/// Equal-width bins over [min, max] of the values: ceil(sqrt(n)) bins, between 5 and 40; one bin
/// of width 1 around the value when all values are equal; none for no values.
std::vector<HistogramBin> histogram(const std::vector<double>& values);

/// Per-scan latencies [ms] of the scans that have one, in scan order.
std::vector<double> scan_latencies_ms(const captures::CaptureAnalysis& analysis);

/// "bits_per_frame": bits_per_frame.dat, columns
///   scan_id t_s payload_bits overhead_bits wire_bits measurements
/// with t_s the start of the scan's first frame (ScanStats::t_first_s: from the capture's first
/// frame).
Figure bits_per_frame_figure(const captures::CaptureAnalysis& analysis, const PlotConfig& config);
/// "utilization": utilization.dat, columns t_start_s busy_s wire_bits utilization (0..1).
Figure utilization_figure(const captures::CaptureAnalysis& analysis, const PlotConfig& config);
/// "latency": latency.dat (scan_id latency_ms) and latency_histogram.dat (lo_ms hi_ms count).
Figure latency_figure(const captures::CaptureAnalysis& analysis, const PlotConfig& config);
/// "buckets": buckets.dat, columns key measurements groups, by key.
Figure buckets_figure(const captures::CaptureAnalysis& analysis, const PlotConfig& config);
/// The four figures above.
std::vector<Figure> capture_figures(const captures::CaptureAnalysis& analysis,
                                    const PlotConfig& config);

/// "compare_bits_per_frame": compare_bits_per_frame.dat, columns
///   scan_id wire_bits_a wire_bits_b payload_bits_a payload_bits_b
/// over the scans in both captures; labels name A and B in the legend.
Figure compare_figure(const captures::CaptureComparison& comparison, const std::string& label_a,
                      const std::string& label_b, const PlotConfig& config);

/// Renders the four capture figures into dir; the PNG paths.
std::vector<std::filesystem::path> write_capture_plots(const captures::CaptureAnalysis& analysis,
                                                       const std::filesystem::path& dir,
                                                       const PlotConfig& config = {});

}  // namespace qlio::cli
