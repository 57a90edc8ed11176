#include "cli/capture_plots.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <sstream>

namespace qlio::cli {
namespace {

constexpr std::size_t kMaxLabeledBuckets = 40;  ///< more bucket keys: no key labels on the axis

std::string no_data_plot(const std::string& what) {
  return fmt::format("set label {} at graph 0.5,0.5 center\nplot [0:1] [0:1] NaN notitle\n",
                     gnuplot_quote("no " + what + " in this capture"));
}

}  // namespace

std::vector<HistogramBin> histogram(const std::vector<double>& values) {
  if (values.empty()) return {};
  const auto [lo_it, hi_it] = std::minmax_element(values.begin(), values.end());
  const double lo = *lo_it, hi = *hi_it;
  if (!(hi > lo)) return {{lo - 0.5, lo + 0.5, values.size()}};
  const auto n = static_cast<std::size_t>(
      std::clamp(std::ceil(std::sqrt(static_cast<double>(values.size()))), 5.0, 40.0));
  const double width = (hi - lo) / static_cast<double>(n);
  std::vector<HistogramBin> bins(n);
  for (std::size_t i = 0; i < n; ++i) {
    bins[i].lo = lo + width * static_cast<double>(i);
    bins[i].hi = i + 1 == n ? hi : lo + width * static_cast<double>(i + 1);
  }
  for (const double v : values) {
    auto i = static_cast<std::size_t>((v - lo) / width);
    i = std::min(i, n - 1);
    // Rounding at a bin edge: the value goes to the bin whose [lo, hi) holds it.
    while (i > 0 && v < bins[i].lo) --i;
    while (i + 1 < n && v >= bins[i + 1].lo) ++i;
    ++bins[i].count;
  }
  return bins;
}

std::vector<double> scan_latencies_ms(const captures::CaptureAnalysis& analysis) {
  std::vector<double> ms;
  for (const auto& s : analysis.scans) {
    if (s.latency_s) ms.push_back(1e3 * *s.latency_s);
  }
  return ms;
}

Figure bits_per_frame_figure(const captures::CaptureAnalysis& a, const PlotConfig& config) {
  Figure f;
  f.name = "bits_per_frame";
  f.title = fmt::format("Bits per LiDAR scan on the wire over {}: payload and overhead", a.link);
  std::ostringstream d;
  d << "# scan_id t_s payload_bits overhead_bits wire_bits measurements\n";
  for (const auto& s : a.scans) {
    d << s.scan_id << ' ' << plot_number(s.t_first_s) << ' ' << s.traffic.payload_bits << ' '
      << s.traffic.overhead_bits << ' ' << s.traffic.wire_bits << ' ' << s.traffic.measurements
      << '\n';
  }
  f.data.push_back({"bits_per_frame.dat", d.str()});
  f.script = gnuplot_preamble(f.name, f.title, config) +
             "set xlabel 'time since the first frame [s]'\n"
             "set ylabel 'bits per scan'\n"
             "set yrange [0:*]\n"
             "set style fill solid 0.85 noborder\n"
             "set boxwidth 0.9 relative\n" +
             (a.scans.empty() ? no_data_plot("scans")
                              : "plot 'bits_per_frame.dat' using 2:5 with boxes lc rgb '#d95f02' "
                                "title 'overhead (framing, protocol, stuffing, IFS)', \\\n"
                                "  '' using 2:3 with boxes lc rgb '#1b9e77' title 'payload "
                                "(QLIO message bits)'\n");
  return f;
}

Figure utilization_figure(const captures::CaptureAnalysis& a, const PlotConfig& config) {
  Figure f;
  f.name = "utilization";
  f.title = fmt::format("Link utilization over {} ({} s bins, {} channel{})", a.link,
                        plot_number(a.utilization_bin_s), a.totals.channels,
                        a.totals.channels == 1 ? "" : "s");
  std::ostringstream d;
  d << "# t_start_s busy_s wire_bits utilization\n";
  for (const auto& b : a.utilization) {
    d << plot_number(b.t_start_s) << ' ' << plot_number(b.busy_s) << ' ' << b.wire_bits << ' '
      << plot_number(b.utilization) << '\n';
  }
  f.data.push_back({"utilization.dat", d.str()});
  f.script = gnuplot_preamble(f.name, f.title, config) +
             "set xlabel 'time since the first frame [s]'\n"
             "set ylabel 'utilization [%]'\n"
             "set yrange [0:*]\n" +
             (a.utilization.empty()
                  ? no_data_plot("frames")
                  : fmt::format("plot 'utilization.dat' using 1:(100*$4) with steps lw 2 title "
                                "'busy time / bin', {:.6g} with lines dt 2 title 'mean {:.2f}%'\n",
                                100 * a.totals.utilization, 100 * a.totals.utilization));
  return f;
}

Figure latency_figure(const captures::CaptureAnalysis& a, const PlotConfig& config) {
  Figure f;
  f.name = "latency";
  f.title = fmt::format("POSE_REQUEST -> STATE_UPDATE latency per scan over {}", a.link);
  std::ostringstream raw;
  raw << "# scan_id latency_ms\n";
  for (const auto& s : a.scans) {
    if (s.latency_s) raw << s.scan_id << ' ' << plot_number(1e3 * *s.latency_s) << '\n';
  }
  const auto bins = histogram(scan_latencies_ms(a));
  std::ostringstream hist;
  hist << "# lo_ms hi_ms count\n";
  for (const auto& b : bins) {
    hist << plot_number(b.lo) << ' ' << plot_number(b.hi) << ' ' << b.count << '\n';
  }
  f.data.push_back({"latency.dat", raw.str()});
  f.data.push_back({"latency_histogram.dat", hist.str()});
  f.script = gnuplot_preamble(f.name, f.title, config) +
             "set xlabel 'latency [ms]'\n"
             "set ylabel 'scans'\n"
             "set yrange [0:*]\n"
             "set style fill solid 0.8 border -1\n" +
             (bins.empty() ? no_data_plot("scan with both POSE_REQUEST and STATE_UPDATE")
                           : "plot 'latency_histogram.dat' using (($1+$2)/2):3:($2-$1) with "
                             "boxes lc rgb '#7570b3' title 'scans per bin'\n");
  return f;
}

Figure buckets_figure(const captures::CaptureAnalysis& a, const PlotConfig& config) {
  Figure f;
  f.name = "buckets";
  f.title =
      fmt::format("Measurements per rQ bucket key over {} ({} keys)", a.link, a.buckets.size());
  std::ostringstream d;
  d << "# key measurements groups\n";
  for (const auto& b : a.buckets) d << b.key << ' ' << b.measurements << ' ' << b.groups << '\n';
  f.data.push_back({"buckets.dat", d.str()});
  const bool labeled = a.buckets.size() <= kMaxLabeledBuckets;
  f.script = gnuplot_preamble(f.name, f.title, config) +
             (labeled ? "set xlabel 'bucket key'\nset xtics rotate by -45\n"
                      : "set xlabel 'bucket (keys in increasing order)'\n") +
             "set ylabel 'measurements'\n"
             "set yrange [0:*]\n"
             "set style fill solid 0.8 border -1\n"
             "set boxwidth 0.8\n" +
             (a.buckets.empty()
                  ? no_data_plot("quantized measurements")
                  : std::string("plot 'buckets.dat' using 0:2") + (labeled ? ":xtic(1)" : "") +
                        " with boxes lc rgb '#e7298a' title 'measurements'\n");
  return f;
}

std::vector<Figure> capture_figures(const captures::CaptureAnalysis& a, const PlotConfig& config) {
  return {bits_per_frame_figure(a, config), utilization_figure(a, config),
          latency_figure(a, config), buckets_figure(a, config)};
}

Figure compare_figure(const captures::CaptureComparison& c, const std::string& label_a,
                      const std::string& label_b, const PlotConfig& config) {
  Figure f;
  f.name = "compare_bits_per_frame";
  f.title = fmt::format("Bits per LiDAR scan on the wire: {} vs {}", label_a, label_b);
  std::ostringstream d;
  d << "# scan_id wire_bits_a wire_bits_b payload_bits_a payload_bits_b\n";
  for (const auto& s : c.scans) {
    d << s.scan_id << ' ' << s.a.traffic.wire_bits << ' ' << s.b.traffic.wire_bits << ' '
      << s.a.traffic.payload_bits << ' ' << s.b.traffic.payload_bits << '\n';
  }
  f.data.push_back({"compare_bits_per_frame.dat", d.str()});
  f.script = gnuplot_preamble(f.name, f.title, config) +
             "set xlabel 'scan id'\n"
             "set ylabel 'bits per scan'\n"
             "set yrange [0:*]\n" +
             (c.scans.empty()
                  ? no_data_plot("scan common to both captures")
                  : fmt::format("plot 'compare_bits_per_frame.dat' using 1:2 with lines lw 2 title "
                                "{}, \\\n  '' using 1:3 with lines lw 2 title {}, \\\n"
                                "  '' using 1:4 with lines dt 2 title {}, \\\n"
                                "  '' using 1:5 with lines dt 2 title {}\n",
                                gnuplot_quote("A on the wire: " + label_a),
                                gnuplot_quote("B on the wire: " + label_b),
                                gnuplot_quote("A payload"), gnuplot_quote("B payload")));
  return f;
}

std::vector<std::filesystem::path> write_capture_plots(const captures::CaptureAnalysis& analysis,
                                                       const std::filesystem::path& dir,
                                                       const PlotConfig& config) {
  return render_figures(capture_figures(analysis, config), dir);
}

}  // namespace qlio::cli
