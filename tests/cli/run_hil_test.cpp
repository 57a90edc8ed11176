// `qlio run --hil` end to end: the emulator and both daemons as processes over each link kind,
// against the same configuration in virtual time (the oracle the issue names: ATE within 5%).

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <cctype>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <nlohmann/json.hpp>

#include "link/capture.hpp"
#include "tests/cli/capture_check.hpp"
#include "tests/cli/cli_test_util.hpp"
#include "tests/cli/plot_test_util.hpp"

namespace qlio::test {
namespace {

/// The end of each process's log in a HIL run directory (for a failing run's message).
std::string hil_logs(const std::filesystem::path& out) {
  std::string text;
  for (const char* name : {"link.log", "coprocessor.log", "host.log"}) {
    const std::string log = read_file_text(out / name);
    text += fmt::format("--- {} (last 3000 characters)\n{}\n", name,
                        log.substr(log.size() > 3000 ? log.size() - 3000 : 0));
  }
  return text;
}

/// A 5 s Livox bag simulated once for the suite.
class RunHil : public ::testing::TestWithParam<std::string> {
 protected:
  static void SetUpTestSuite() {
    data_ = new TempDir();
    const CliRun sim = run_qlio({"sim", "--sequence", "day02", "--sensor", "livox", "--duration",
                                 "5", "--out", data_->path().string()});
    ASSERT_EQ(sim.code, 0) << sim.err;
  }
  static void TearDownTestSuite() {
    delete data_;
    data_ = nullptr;
  }
  static TempDir* data_;
};
TempDir* RunHil::data_ = nullptr;

TEST_P(RunHil, MatchesTheVirtualTimeRunAndCapturesTheLink) {
  TempDir dir;
  const auto out = dir.path() / "hil";
  const std::string link = GetParam();
  const CliRun run = run_qlio(
      {"run", "--hil", "--link", link, "--source", "bag:" + (data_->path() / "day02.bag").string(),
       "--gt", (data_->path() / "groundtruth.tum").string(), "--profile", "mcd-livox", "--duration",
       "5", "--out", out.string(), "--report", (dir.path() / "report").string()});
  ASSERT_EQ(run.code, 0) << run.err << run.out << hil_logs(out);
  EXPECT_NE(run.out.find("scans fused"), std::string::npos) << run.out;
  const nlohmann::json report = read_json(out / "report.json");
  EXPECT_EQ(report["link"], link);
  EXPECT_GE(report["scans_replayed"].get<int>(), 45);
  EXPECT_EQ(report["scans_fused"], report["scans_replayed"]);
  // ATE within 5% of the in-process virtual-time run of the same configuration and data.
  ASSERT_TRUE(report.contains("ate_ratio_hil_to_virtual")) << report.dump(2);
  EXPECT_NEAR(report["ate_ratio_hil_to_virtual"].get<double>(), 1.0, 0.05);
#ifndef __SANITIZE_ADDRESS__  // instrumented daemons are several times slower in real time
  EXPECT_LT(report["latency_ms"]["p99_ms"].get<double>(), 100.0);
#endif
  // Both ends agree on what crossed: every message sent arrived.
  const auto& cop = report["coprocessor_transport"];
  const auto& host = report["host_transport"];
  EXPECT_EQ(cop["messages_sent"], host["messages_received"]);
  EXPECT_EQ(host["messages_sent"], cop["messages_received"]);
  EXPECT_EQ(cop["frames_dropped"], 0);
  EXPECT_EQ(host["frames_dropped"], 0);
  // The capture holds what crossed the link.
  const std::filesystem::path capture = report["capture"].get<std::string>();
  ASSERT_TRUE(std::filesystem::exists(capture)) << capture;
  if (capture.extension() == ".pcap") {
    const auto frames = link::read_can_pcap(capture.string());
    EXPECT_EQ(frames.size(), report["link_emulator"]["frames"].get<std::size_t>());
    EXPECT_EQ(frames.size(),
              cop["frames_sent"].get<std::size_t>() + host["frames_sent"].get<std::size_t>());
  } else {
    const auto packets = link::read_pcapng(capture.string());
    EXPECT_GT(packets.size(), 2 * report["scans_fused"].get<std::size_t>());
  }
  // qlio capture analyze counts what each sender counted, to the bit.
  expect_capture_matches_senders(report);
  // The run report gathers the ATE table, the trajectory and the capture figures; its figures
  // are the report.json's and the analysis's.
  const std::filesystem::path report_dir = dir.path() / "report";
  const std::string md = read_text(report_dir / "report.md");
  EXPECT_NE(md.find("## Accuracy"), std::string::npos) << md;
  EXPECT_NE(md.find("HIL (real time)"), std::string::npos) << md;
  EXPECT_NE(md.find("## Capture"), std::string::npos) << md;
  EXPECT_NE(md.find(capture.string()), std::string::npos) << md;
  EXPECT_NE(
      md.find(fmt::format("| scans replayed / fused | {} / {} |",
                          report["scans_replayed"].get<int>(), report["scans_fused"].get<int>())),
      std::string::npos)
      << md;
  if (have_gnuplot()) {
    for (const char* png :
         {"trajectory.png", "capture/bits_per_frame.png", "capture/utilization.png",
          "capture/latency.png", "capture/buckets.png"}) {
      EXPECT_NE(md.find(std::string("(") + png + ")"), std::string::npos) << png;
      EXPECT_TRUE(png_size(report_dir / png).has_value()) << png;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Links, RunHil,
                         ::testing::Values("canfd:1M/5M", "can:1M", "uart:921600", "spi:10M"),
                         [](const auto& info) {
                           std::string name = info.param;
                           for (char& c : name) {
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           }
                           return name;
                         });

/// What the emulator's report says it lost or corrupted (CAN frames lost at the receivers, UART
/// frames lost or corrupted per direction, SPI transfers lost or corrupted per line).
std::size_t emulator_losses(const nlohmann::json& e) {
  std::size_t n = e.value("frames_lost", std::size_t{0});
  for (const char* line : {"coprocessor_to_host", "host_to_coprocessor"}) {
    if (!e.contains(line)) continue;
    n += e[line].value("frames_lost", std::size_t{0}) +
         e[line].value("frames_corrupted", std::size_t{0});
  }
  for (const char* line : {"mosi", "miso"}) {
    if (!e.contains(line)) continue;
    n += e[line].value("segments_lost", std::size_t{0}) +
         e[line].value("segments_corrupted", std::size_t{0});
  }
  return n;
}

/// A lossy link through qlio-link's --impair: both daemons go on to the end of the data (every
/// lost message costs its scan, not the run), and the virtual-time run of the same impairments
/// loses messages too. Which frames the seeded draws hit depends on the real-time interleaving
/// and on every message's size (8 more HANDSHAKE bytes moved can:1M at loss=0.0015 from 35-36 to
/// 28-32 of 50 fused, virtual time from 35 to 33), and what a lost frame costs depends on the
/// message it hits (nothing for a HEARTBEAT, its scan for MEASUREMENTS, sometimes a neighbour
/// too). So the bound is per lost frame: two scans each, and two still pending when the drain
/// ends, with at least half the scans fused; the virtual-time run, deterministic, is held to 60%.
/// can:1M at loss=0.001 over seeds 3-10: 34-39 of 50 fused (virtual time 34-39).
TEST_P(RunHil, ALossyLinkCostsScansNotTheRun) {
  TempDir dir;
  const auto out = dir.path() / "hil";
  const std::string link = GetParam();
  // A few lost or hit messages in 5 s (CAN: frames lost at the receivers; SPI: transfers).
  const std::string impair = link.starts_with("canfd")  ? "loss=0.004,seed=3"
                             : link.starts_with("can")  ? "loss=0.001,seed=3"
                             : link.starts_with("uart") ? "loss=0.03,ber=1e-6,seed=3"
                                                        : "loss=0.02,ber=1e-6,seed=3";
  const CliRun run = run_qlio(
      {"run", "--hil", "--link", link, "--source", "bag:" + (data_->path() / "day02.bag").string(),
       "--gt", (data_->path() / "groundtruth.tum").string(), "--profile", "mcd-livox", "--duration",
       "5", "--impair", impair, "--out", out.string()});
  ASSERT_EQ(run.code, 0) << run.err << run.out << hil_logs(out);
  const nlohmann::json report = read_json(out / "report.json");
  const std::size_t lost = emulator_losses(report["link_emulator"]);
  EXPECT_GT(lost, 0u) << report["link_emulator"].dump(2);
  const int replayed = report["scans_replayed"].get<int>();
  const int fused = report["scans_fused"].get<int>();
  const int abandoned = report["scans_abandoned"].get<int>();
  EXPECT_GE(replayed, 45);
  EXPECT_LE(fused + abandoned, replayed);
  EXPECT_LE(abandoned, 2 * static_cast<int>(lost) + 2) << report.dump(2);
  EXPECT_GE(fused, replayed / 2) << report.dump(2);
  EXPECT_GT(report["virtual_time"]["messages_lost"].get<int>(), 0) << report.dump(2);
  EXPECT_GE(report["virtual_time"]["scans_fused"].get<int>(), replayed * 6 / 10);
  std::cout << "[ measured ] --hil --link " << link << " --impair " << impair << ": " << fused
            << " of " << replayed << " scans fused, " << abandoned << " abandoned, "
            << report["scans_timed_out"] << " timed out; the emulator lost or corrupted " << lost
            << "; virtual time: " << report["virtual_time"]["scans_fused"] << " fused, "
            << report["virtual_time"]["messages_lost"] << " messages lost\n";
}

// A sim: source is simulated for the sensor the profile names, a profile given by path too.
TEST(RunHilSources, ASimSourceIsSimulatedForTheProfilesSensor) {
  TempDir dir;
  const auto profile = dir.path() / "livox-copy.yaml";
  std::ofstream(profile) << edited_profile("mcd-livox", {});
  const auto out = dir.path() / "hil";
  const CliRun run =
      run_qlio({"run", "--hil", "--link", "spi:10M", "--source", "sim:day02", "--profile",
                profile.string(), "--duration", "2", "--out", out.string()});
  ASSERT_EQ(run.code, 0) << run.err << run.out << hil_logs(out);
  const nlohmann::json report = read_json(out / "report.json");
  EXPECT_GE(report["scans_fused"].get<int>(), 15) << report.dump(2);
  const std::string log = read_file_text(out / "sim.log");
  EXPECT_NE(log.find("mid-70"), std::string::npos) << log;
}

TEST(RunHilErrors, AnUnsupportedLinkIsNamed) {
  TempDir dir;
  const CliRun run = run_qlio({"run", "--hil", "--link", "ideal", "--out", dir.path().string()});
  EXPECT_NE(run.code, 0);
  EXPECT_NE(run.err.find("HIL runs over"), std::string::npos) << run.err;
  const CliRun iface =
      run_qlio({"run", "--hil", "--link", "can:vcan0", "--out", dir.path().string()});
  EXPECT_EQ(iface.code, 2);
  EXPECT_NE(iface.err.find("the daemons' own --link can:IFACE"), std::string::npos) << iface.err;
  const CliRun baud =
      run_qlio({"run", "--hil", "--link", "uart:12345", "--out", dir.path().string()});
  EXPECT_EQ(baud.code, 2);
  EXPECT_NE(baud.err.find("12345 baud is not a standard termios rate"), std::string::npos)
      << baud.err;
  EXPECT_FALSE(std::filesystem::exists(dir.path() / "link.log")) << "no process was started";
}

// The daemons take their settings from --profile alone: a flag that would be dropped on the way
// is refused, named, before any process starts.
TEST(RunHilErrors, AFlagTheDaemonsDoNotTakeIsRefusedByName) {
  TempDir dir;
  const CliRun run = run_qlio({"run", "--hil", "--link", "can:1M", "--max-bytes", "1500",
                               "--no-resample", "--noise-seed", "3", "--out", dir.path().string()});
  EXPECT_NE(run.code, 0);
  EXPECT_NE(run.err.find("--no-resample, --max-bytes, --noise-seed not taken"), std::string::npos)
      << run.err;
  EXPECT_NE(run.err.find("--profile PATH"), std::string::npos) << run.err;
  EXPECT_FALSE(std::filesystem::exists(dir.path() / "link_report.json"));
}

TEST(RunHilErrors, AModeTheDaemonsDoNotRunIsRefused) {
  TempDir dir;
  for (const char* mode : {"central", "int8"}) {
    const CliRun run = run_qlio({"run", "--hil", "--mode", mode, "--out", dir.path().string()});
    EXPECT_EQ(run.code, 2) << mode;
    EXPECT_NE(run.err.find(std::string("--hil --mode ") + mode +
                           ": the daemons run the split modes only (qlio, rqrs)"),
              std::string::npos)
        << run.err;
  }
  EXPECT_FALSE(std::filesystem::exists(dir.path() / "report.json"));
}

// A daemon's own error reaches the terminal, not only its log.
TEST(RunHilErrors, ADaemonsErrorIsShownWithItsLog) {
  TempDir dir;
  const auto bag = dir.path() / "garbage.bag";
  std::ofstream(bag) << std::string(5000, 'x');
  const CliRun run = run_qlio({"run", "--hil", "--duration", "2", "--source", "bag:" + bag.string(),
                               "--out", (dir.path() / "out").string()});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("qlio-host did not come up"), std::string::npos) << run.err;
  EXPECT_NE(run.err.find("host.log; its last lines:\n  qlio-host: bag " + bag.string() +
                         ": not a ROS bag"),
            std::string::npos)
      << run.err;
}

TEST(RunHilErrors, WhatTheLinkCannotHaveIsRefusedBeforeAnyProcessStarts) {
  TempDir dir;
  const struct {
    const char* link;
    const char* option;
    const char* value;
    const char* says;
  } cases[] = {
      {"spi:10M", "--impair", "loss=0.01,jitter=1ms", "delay/jitter impairments are not modelled"},
      {"uart:921600", "--background", "0x100:10:8", "--background is traffic of other ECUs"},
      {"can:1M", "--impair", "loss=2", "loss"},
  };
  for (const auto& c : cases) {
    const CliRun run = run_qlio({"run", "--hil", "--link", c.link, c.option, c.value, "--out",
                                 (dir.path() / c.link).string()});
    EXPECT_NE(run.code, 0) << c.link;
    EXPECT_NE(run.err.find(c.says), std::string::npos) << c.link << ": " << run.err;
    EXPECT_FALSE(std::filesystem::exists(dir.path() / c.link / "link_report.json")) << c.link;
  }
}

}  // namespace
}  // namespace qlio::test
