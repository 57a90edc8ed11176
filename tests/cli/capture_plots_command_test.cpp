// `qlio capture analyze FILE --plots DIR` and `qlio capture compare A B --plots DIR` on CAN
// captures of a known conversation (tests/captures/capture_test_support.hpp): the plotted data are
// what was sent (payload bits and measurements per scan, member counts per rQ key), the PNGs are
// valid.

#include <gtest/gtest.h>

#include <map>
#include <string>

#include "link/capture.hpp"
#include "tests/captures/capture_test_support.hpp"
#include "tests/cli/cli_test_util.hpp"
#include "tests/cli/plot_test_util.hpp"

namespace qlio::test {
namespace {

namespace fs = std::filesystem;
namespace ct = captures::test;

fs::path write_capture(const fs::path& path, const std::string& spec, bool fd) {
  const auto frames = ct::can_frames(ct::conversation(), fd, sim_link::parse_link_spec(spec),
                                     1'000'000'000, 2'000'000);
  link::CanPcapWriter writer(path.string());
  for (const auto& f : frames) writer.write_ns(f.t_end_ns, f.frame);
  return path;
}

TEST(CapturePlotsCommand, AnalyzePlotsWhatWasSent) {
  QLIO_SKIP_WITHOUT_GNUPLOT();
  TempDir dir;
  const auto capture = write_capture(dir.file("can.pcap"), "can:1M", false);
  const auto plots = dir.path() / "plots";
  const CliRun run = run_qlio(
      {"capture", "analyze", capture.string(), "--link", "can:1M", "--plots", plots.string()});
  ASSERT_EQ(run.code, 0) << run.err;
  for (const char* name : {"bits_per_frame", "utilization", "latency", "buckets"}) {
    const auto size = png_size(plots / (std::string(name) + ".png"));
    ASSERT_TRUE(size) << name;
    EXPECT_EQ(size->width, 1000u);
    EXPECT_EQ(size->height, 600u);
    EXPECT_TRUE(fs::exists(plots / (std::string(name) + ".gp"))) << name;
  }
  // The oracle: the conversation as sent, summed per scan and per key.
  std::map<uint32_t, std::pair<double, double>> per_scan;  // payload bits, measurements
  std::map<uint32_t, double> per_key;
  for (const auto& m : ct::conversation()) {
    for (const auto& b : m.buckets) per_key[b.key] += static_cast<double>(b.measurements);
    if (m.scan_id == 0) continue;
    per_scan[m.scan_id].first += 8.0 * static_cast<double>(m.bytes.size());
    per_scan[m.scan_id].second += static_cast<double>(m.measurements);
  }
  const auto scans = data_rows(read_file_text(plots / "bits_per_frame.dat"));
  ASSERT_EQ(scans.size(), per_scan.size());
  for (const auto& row : scans) {
    const auto id = static_cast<uint32_t>(row[0]);
    ASSERT_TRUE(per_scan.contains(id)) << id;
    EXPECT_EQ(row[2], per_scan[id].first) << "payload bits of scan " << id;
    EXPECT_EQ(row[4], row[2] + row[3]) << "wire = payload + overhead";
    EXPECT_GT(row[3], 0.0);
    EXPECT_EQ(row[5], per_scan[id].second) << "measurements of scan " << id;
  }
  const auto buckets = data_rows(read_file_text(plots / "buckets.dat"));
  ASSERT_EQ(buckets.size(), per_key.size());
  for (const auto& row : buckets) {
    EXPECT_EQ(row[1], per_key[static_cast<uint32_t>(row[0])]) << "key " << row[0];
  }
  // Every scan has a POSE_REQUEST and a STATE_UPDATE: one latency each.
  EXPECT_EQ(data_rows(read_file_text(plots / "latency.dat")).size(), per_scan.size());
}

TEST(CapturePlotsCommand, ComparePlotsBothCaptures) {
  QLIO_SKIP_WITHOUT_GNUPLOT();
  TempDir dir;
  const auto a = write_capture(dir.file("classic.pcap"), "can:1M", false);
  const auto b = write_capture(dir.file("fd.pcap"), "canfd:1M/5M", true);
  const auto plots = dir.path() / "plots";
  const CliRun run = run_qlio({"capture", "compare", a.string(), b.string(), "--link-a", "can:1M",
                               "--link-b", "canfd:1M/5M", "--plots", plots.string()});
  ASSERT_EQ(run.code, 0) << run.err;
  ASSERT_TRUE(png_size(plots / "compare_bits_per_frame.png"));
  const auto rows = data_rows(read_file_text(plots / "compare_bits_per_frame.dat"));
  ASSERT_EQ(rows.size(), 3u);  // scans 1..3 in both
  for (const auto& row : rows) {
    EXPECT_EQ(row[3], row[4]) << "the same messages: the same payload over both links";
    EXPECT_GT(row[1], row[3]);
    EXPECT_GT(row[2], row[4]);
  }
}

}  // namespace
}  // namespace qlio::test
