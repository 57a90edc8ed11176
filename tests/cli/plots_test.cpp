// The PNG figures (cli/plots.hpp, cli/capture_plots.hpp): the data files carry exactly the values
// of the analysis they are drawn from, gnuplot draws valid PNGs of the configured size, and the
// .dat/.gp stay next to them.

#include "cli/plots.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <string>

#include "cli/capture_plots.hpp"
#include "common/error.hpp"
#include "tests/cli/plot_test_util.hpp"
#include "tests/test_util.hpp"

namespace qlio::test {
namespace {

namespace fs = std::filesystem;
using cli::Figure;

/// An analysis with uneven values (latency only on some scans), built by hand: the oracle.
captures::CaptureAnalysis sample_analysis() {
  captures::CaptureAnalysis a;
  a.link = "canfd:1M/5M";
  a.t0_s = 1700000000.25;
  a.utilization_bin_s = 0.5;
  a.totals.channels = 1;
  a.totals.utilization = 0.4375;
  for (uint32_t i = 0; i < 23; ++i) {
    captures::ScanStats s;
    s.scan_id = 3 + i;
    s.t_first_s = 0.1 * i + 0.0131;  // from the first frame
    s.traffic.payload_bits = 8 * (900 + 37 * i);
    s.traffic.overhead_bits = 300 + 11 * i * i;
    s.traffic.wire_bits = s.traffic.payload_bits + s.traffic.overhead_bits;
    s.traffic.measurements = 50 + (i * 7) % 13;
    if (i % 3 != 0) s.latency_s = 0.0103 + 0.00071 * i;
    a.scans.push_back(s);
  }
  for (int b = 0; b < 5; ++b) {
    a.utilization.push_back(
        {0.5 * b, 0.11 + 0.013 * b, uint64_t(200000 + 999 * b), (0.11 + 0.013 * b) / 0.5});
  }
  a.buckets = {{5, 120, 9}, {17, 3, 1}, {300, 77, 12}};
  return a;
}

const cli::PlotData& data_named(const Figure& f, const std::string& file_name) {
  for (const auto& d : f.data) {
    if (d.file_name == file_name) return d;
  }
  ADD_FAILURE() << f.name << " has no " << file_name;
  static const cli::PlotData none;
  return none;
}

TEST(Plots, BitsPerFrameDataIsTheAnalysisPerScan) {
  const auto a = sample_analysis();
  const Figure f = cli::bits_per_frame_figure(a, {});
  EXPECT_EQ(f.name, "bits_per_frame");
  const auto rows = data_rows(data_named(f, "bits_per_frame.dat").text);
  ASSERT_EQ(rows.size(), a.scans.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    const auto& s = a.scans[i];
    ASSERT_EQ(rows[i].size(), 6u);
    EXPECT_EQ(rows[i][0], s.scan_id);
    EXPECT_EQ(rows[i][1], s.t_first_s);  // exact: the shortest round-trip decimal
    EXPECT_EQ(rows[i][2], s.traffic.payload_bits);
    EXPECT_EQ(rows[i][3], s.traffic.overhead_bits);
    EXPECT_EQ(rows[i][4], s.traffic.wire_bits);
    EXPECT_EQ(rows[i][5], s.traffic.measurements);
  }
  EXPECT_NE(f.script.find("'bits_per_frame.dat'"), std::string::npos) << f.script;
  EXPECT_NE(f.script.find("set output 'bits_per_frame.png'"), std::string::npos);
}

TEST(Plots, UtilizationLatencyAndBucketDataAreTheAnalysis) {
  const auto a = sample_analysis();
  const auto util = data_rows(data_named(cli::utilization_figure(a, {}), "utilization.dat").text);
  ASSERT_EQ(util.size(), a.utilization.size());
  for (size_t i = 0; i < util.size(); ++i) {
    EXPECT_EQ(util[i][0], a.utilization[i].t_start_s);
    EXPECT_EQ(util[i][1], a.utilization[i].busy_s);
    EXPECT_EQ(util[i][2], a.utilization[i].wire_bits);
    EXPECT_EQ(util[i][3], a.utilization[i].utilization);
  }

  const Figure latency = cli::latency_figure(a, {});
  const auto raw = data_rows(data_named(latency, "latency.dat").text);
  size_t k = 0;
  for (const auto& s : a.scans) {
    if (!s.latency_s) continue;
    ASSERT_LT(k, raw.size());
    EXPECT_EQ(raw[k][0], s.scan_id);
    EXPECT_EQ(raw[k][1], 1e3 * *s.latency_s);
    ++k;
  }
  EXPECT_EQ(k, raw.size());
  // The histogram holds every latency once, each in the bin that spans it.
  const auto hist = data_rows(data_named(latency, "latency_histogram.dat").text);
  ASSERT_FALSE(hist.empty());
  double counted = 0;
  for (const auto& bin : hist) counted += bin[2];
  EXPECT_EQ(counted, static_cast<double>(raw.size()));
  for (const auto& r : raw) {
    int holders = 0;
    for (size_t b = 0; b < hist.size(); ++b) {
      const bool last = b + 1 == hist.size();
      holders += r[1] >= hist[b][0] && (r[1] < hist[b][1] || (last && r[1] <= hist[b][1]));
    }
    EXPECT_EQ(holders, 1) << r[1];
  }

  const auto buckets = data_rows(data_named(cli::buckets_figure(a, {}), "buckets.dat").text);
  ASSERT_EQ(buckets.size(), a.buckets.size());
  for (size_t i = 0; i < buckets.size(); ++i) {
    EXPECT_EQ(buckets[i][0], a.buckets[i].key);
    EXPECT_EQ(buckets[i][1], a.buckets[i].measurements);
    EXPECT_EQ(buckets[i][2], a.buckets[i].groups);
  }
}

TEST(Plots, HistogramOfEvenlySpreadValues) {
  std::vector<double> values;
  for (int i = 0; i < 100; ++i) values.push_back(i);  // 0..99: 10 bins of 9.9, 10 values each
  const auto bins = cli::histogram(values);
  ASSERT_EQ(bins.size(), 10u);
  for (const auto& b : bins) {
    EXPECT_EQ(b.count, 10u) << b.lo;
    EXPECT_NEAR(b.hi - b.lo, 9.9, 1e-9);
  }
  EXPECT_EQ(bins.front().lo, 0.0);
  EXPECT_EQ(bins.back().hi, 99.0);
  EXPECT_TRUE(cli::histogram({}).empty());
  const auto one = cli::histogram({4.0, 4.0, 4.0});
  ASSERT_EQ(one.size(), 1u);
  EXPECT_EQ(one[0].count, 3u);
  EXPECT_LT(one[0].lo, 4.0);
  EXPECT_GT(one[0].hi, 4.0);
}

TEST(Plots, CompareDataIsBothCapturesPerScan) {
  const auto a = sample_analysis();
  captures::CaptureComparison c;
  for (size_t i = 0; i < 4; ++i) {
    captures::ScanComparison s;
    s.scan_id = a.scans[i].scan_id;
    s.a = a.scans[i];
    s.b = a.scans[i + 5];
    c.scans.push_back(s);
  }
  const Figure f = cli::compare_figure(c, "can:1M", "canfd:1M/5M", {});
  const auto rows = data_rows(data_named(f, "compare_bits_per_frame.dat").text);
  ASSERT_EQ(rows.size(), c.scans.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    EXPECT_EQ(rows[i][0], c.scans[i].scan_id);
    EXPECT_EQ(rows[i][1], c.scans[i].a.traffic.wire_bits);
    EXPECT_EQ(rows[i][2], c.scans[i].b.traffic.wire_bits);
    EXPECT_EQ(rows[i][3], c.scans[i].a.traffic.payload_bits);
    EXPECT_EQ(rows[i][4], c.scans[i].b.traffic.payload_bits);
  }
  EXPECT_NE(f.script.find("can:1M"), std::string::npos);
}

TEST(Plots, TrajectoryDataIsThePositions) {
  common::Trajectory t;
  for (int i = 0; i < 7; ++i) {
    common::StampedPose p;
    p.stamp = common::Stamp::from_sec(10.0 + 0.1 * i);
    p.T_world_body.translation() = Eigen::Vector3d(0.3 * i, std::sin(i), -0.01 * i);
    t.push_back(p);
  }
  const Figure f = cli::trajectory_figure({{"ground truth", "gt", t}, {"it's mine", "est", t}}, {});
  const auto rows = data_rows(data_named(f, "gt.dat").text);
  ASSERT_EQ(rows.size(), t.size());
  for (size_t i = 0; i < t.size(); ++i) {
    EXPECT_NEAR(rows[i][0], t[i].stamp.sec(), 1e-9);  // written with 9 decimals
    EXPECT_EQ(rows[i][1], t[i].T_world_body.translation().x());
    EXPECT_EQ(rows[i][2], t[i].T_world_body.translation().y());
    EXPECT_EQ(rows[i][3], t[i].T_world_body.translation().z());
  }
  EXPECT_NE(f.script.find("'it''s mine'"), std::string::npos) << "quotes doubled for gnuplot";
  EXPECT_NE(f.script.find("set size ratio -1"), std::string::npos);
}

TEST(Plots, GnuplotDrawsPngsOfTheConfiguredSizeAndKeepsItsFiles) {
  QLIO_SKIP_WITHOUT_GNUPLOT();
  TempDir dir;
  const auto a = sample_analysis();
  const cli::PlotConfig config{640, 410};
  const auto pngs = cli::write_capture_plots(a, dir.path() / "plots", config);
  const auto figures = cli::capture_figures(a, config);
  ASSERT_EQ(pngs.size(), figures.size());
  for (size_t i = 0; i < pngs.size(); ++i) {
    const auto& f = figures[i];
    EXPECT_EQ(pngs[i], dir.path() / "plots" / (f.name + ".png"));
    const auto size = png_size(pngs[i]);
    ASSERT_TRUE(size) << pngs[i] << " is not a PNG";
    EXPECT_EQ(size->width, 640u);
    EXPECT_EQ(size->height, 410u);
    EXPECT_EQ(read_file_text(dir.path() / "plots" / (f.name + ".gp")), f.script);
    for (const auto& d : f.data) {
      EXPECT_EQ(read_file_text(dir.path() / "plots" / d.file_name), d.text) << d.file_name;
    }
  }
  // An analysis without scans or frames still gives every figure (saying there is no data).
  const auto empty = cli::write_capture_plots({}, dir.path() / "empty", config);
  for (const auto& p : empty) EXPECT_TRUE(png_size(p)) << p;
}

TEST(Plots, GnuplotErrorsAreReportedWithTheScript) {
  QLIO_SKIP_WITHOUT_GNUPLOT();
  TempDir dir;
  Figure bad{"bad", "bad", {}, cli::gnuplot_preamble("bad", "bad", {}) + "plot 'missing.dat'\n"};
  try {
    cli::render_figures({bad}, dir.path());
    FAIL() << "a failing script must throw";
  } catch (const common::InputError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("bad.gp"), std::string::npos) << what;
    EXPECT_NE(what.find("missing.dat"), std::string::npos) << what;
  }
  EXPECT_THROW(cli::gnuplot_preamble("x", "x", {0, 600}), common::InputError);
}

TEST(Plots, MissingGnuplotIsNamed) {
  TempDir dir;
  const char* old = std::getenv("PATH");
  const std::string saved = old ? old : "";
  ::setenv("PATH", dir.path().c_str(), 1);  // a directory without gnuplot
  try {
    cli::render_figures({}, dir.path());
    ADD_FAILURE() << "no gnuplot must throw";
  } catch (const common::InputError& e) {
    EXPECT_STREQ(e.what(), "gnuplot not found (apt-get install gnuplot-nox)");
  }
  ::setenv("PATH", saved.c_str(), 1);
}

}  // namespace
}  // namespace qlio::test
