// `qlio capture analyze|compare` on captures the test writes (messages it encoded, sent by the
// project's ISO-TP engine): the options, the outputs and the errors.

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>

#include "link/capture.hpp"
#include "tests/captures/capture_test_support.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {
namespace {

constexpr int64_t kT0Ns = 1'700'000'000'000'000'000;

/// The test conversation over CAN (FD or classic) into DIR/NAME; the frames written.
std::vector<captures::test::TimedFrame> write_can_capture(const std::filesystem::path& path,
                                                          bool fd) {
  const auto link = sim_link::parse_link_spec(fd ? "canfd:1M/5M" : "can:1M");
  const auto frames =
      captures::test::can_frames(captures::test::conversation(), fd, link, kT0Ns, 1'000'000);
  link::CanPcapWriter writer(path.string());
  for (const auto& f : frames) writer.write_ns(f.t_end_ns, f.frame);
  return frames;
}

TEST(CaptureCommand, AnalyzeWithoutALinkSaysHowToGiveOne) {
  TempDir dir;
  const auto path = dir.file("can.pcap");
  write_can_capture(path, false);
  const CliRun run = run_qlio({"capture", "analyze", path.string()});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("give --link SPEC"), std::string::npos) << run.err;
}

TEST(CaptureCommand, AnalyzePrintsSummaryScansCsvAndJson) {
  TempDir dir;
  const auto path = dir.file("can.pcap");
  const auto frames = write_can_capture(path, false);
  const auto csv = dir.file("scans.csv");
  const CliRun text = run_qlio(
      {"capture", "analyze", path.string(), "--link", "can:1M", "--scans", "--csv", csv.string()});
  ASSERT_EQ(text.code, 0) << text.err;
  EXPECT_NE(text.out.find("capture over can:1M (pcap), 3 scans"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("frames             " + std::to_string(frames.size())), std::string::npos)
      << text.out;
  EXPECT_NE(text.out.find("latency_ms"), std::string::npos) << text.out;  // the scan table
  std::ifstream in(csv);
  std::string line;
  std::vector<std::string> lines;
  while (std::getline(in, line)) lines.push_back(line);
  ASSERT_EQ(lines.size(), 4u);
  EXPECT_EQ(lines[1].rfind("1,", 0), 0u);

  const CliRun json = run_qlio({"capture", "analyze", path.string(), "--link", "can:1M", "--json"});
  ASSERT_EQ(json.code, 0) << json.err;
  const auto j = nlohmann::json::parse(json.out);
  uint64_t bytes = 0;
  for (const auto& f : frames) bytes += f.frame.len;
  EXPECT_EQ(j["totals"]["frames"], frames.size());
  EXPECT_EQ(j["totals"]["payload_bytes"], bytes);
  EXPECT_EQ(j["scans"].size(), 3u);
}

TEST(CaptureCommand, TheLinkComesFromTheReportNextToTheCapture) {
  TempDir dir;
  const auto path = dir.file("capture.pcap");
  write_can_capture(path, true);
  std::ofstream(dir.file("report.json")) << R"({"link": "canfd:1M/5M"})";
  const CliRun run = run_qlio({"capture", "analyze", path.string(), "--json"});
  ASSERT_EQ(run.code, 0) << run.err;
  EXPECT_EQ(nlohmann::json::parse(run.out)["link"], "canfd:1M/5M");
}

TEST(CaptureCommand, CompareShowsBothLinksSideBySide) {
  TempDir dir;
  const auto a = dir.file("a.pcap"), b = dir.file("b.pcap");
  write_can_capture(a, false);
  write_can_capture(b, true);
  const CliRun run = run_qlio({"capture", "compare", a.string(), b.string(), "--link-a", "can:1M",
                               "--link-b", "canfd:1M/5M", "--json"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto j = nlohmann::json::parse(run.out);
  EXPECT_EQ(j["link_a"], "can:1M");
  EXPECT_EQ(j["link_b"], "canfd:1M/5M");
  ASSERT_EQ(j["scans"].size(), 3u);
  for (const auto& s : j["scans"]) {
    EXPECT_EQ(s["a"]["payload_bits"], s["b"]["payload_bits"]);
    EXPECT_EQ(s["wire_bits_diff"].get<double>(),
              s["b"]["wire_bits"].get<double>() - s["a"]["wire_bits"].get<double>());
  }
  const CliRun text = run_qlio({"capture", "compare", a.string(), b.string(), "--link-a", "can:1M",
                                "--link-b", "canfd:1M/5M"});
  ASSERT_EQ(text.code, 0) << text.err;
  EXPECT_NE(text.out.find("A: can:1M   B: canfd:1M/5M   (3 scans matched"), std::string::npos)
      << text.out;
}

TEST(CaptureCommand, BadFilesAndSpecsAreNamed) {
  TempDir dir;
  const auto junk = dir.file("junk.bin");
  std::ofstream(junk) << "GIF89a not a capture";
  CliRun run = run_qlio({"capture", "analyze", junk.string(), "--link", "can:1M"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("unknown capture format"), std::string::npos) << run.err;
  const auto path = dir.file("can.pcap");
  write_can_capture(path, false);
  run = run_qlio({"capture", "analyze", path.string(), "--link", "can:fast"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("bitrate 'fast'"), std::string::npos) << run.err;
  run = run_qlio({"capture", "analyze", path.string(), "--link", "uart:921600"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("holds CAN frames"), std::string::npos) << run.err;
}

TEST(CaptureCommand, FdFramesOnAClassicLinkAreCountedAndNamed) {
  TempDir dir;
  const auto path = dir.file("fd.pcap");
  const auto frames = write_can_capture(path, true);
  const auto fd_frames =
      std::count_if(frames.begin(), frames.end(), [](const auto& f) { return f.frame.fd; });
  ASSERT_GT(fd_frames, 0);
  const CliRun run = run_qlio({"capture", "analyze", path.string(), "--link", "can:1M", "--json"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto j = nlohmann::json::parse(run.out);
  EXPECT_EQ(j["problems"]["frames_fd_on_classic"], fd_frames);
  const CliRun text = run_qlio({"capture", "analyze", path.string(), "--link", "can:1M"});
  EXPECT_NE(text.out.find("but the link is can:1M (classic CAN), not canfd:ARB/DATA"),
            std::string::npos)
      << text.out;
  const CliRun right =
      run_qlio({"capture", "analyze", path.string(), "--link", "canfd:1M/5M", "--json"});
  ASSERT_EQ(right.code, 0) << right.err;
  EXPECT_EQ(nlohmann::json::parse(right.out)["problems"]["frames_fd_on_classic"], 0);
}

// Frames of other ECUs only: the summary is printed, and the exit says nothing was decoded.
TEST(CaptureCommand, ACaptureWithNoQlioMessageIsAnError) {
  TempDir dir;
  const auto path = dir.file("others.pcap");
  {
    const auto frames =
        captures::test::can_frames(captures::test::conversation(), false,
                                   sim_link::parse_link_spec("can:1M"), kT0Ns, 1'000'000);
    link::CanPcapWriter writer(path.string());
    for (auto f : frames) {
      f.frame.id = 0x555;
      writer.write_ns(f.t_end_ns, f.frame);
    }
  }
  const CliRun run = run_qlio({"capture", "analyze", path.string(), "--link", "can:1M"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.out.find("capture over can:1M"), std::string::npos) << run.out;
  EXPECT_NE(run.err.find("no QLIO message decoded from its"), std::string::npos) << run.err;
  EXPECT_NE(run.err.find("is the link can:1M right?"), std::string::npos) << run.err;
}

TEST(CaptureCommand, CompareNamesTheOptionOfABadSpec) {
  TempDir dir;
  const auto a = dir.file("a.pcap");
  write_can_capture(a, false);
  const CliRun run = run_qlio(
      {"capture", "compare", a.string(), a.string(), "--link-a", "can:1M", "--link-b", "foo"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("--link-b: link 'foo'"), std::string::npos) << run.err;
}

}  // namespace
}  // namespace qlio::test
