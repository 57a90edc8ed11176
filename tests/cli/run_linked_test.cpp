#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "dataset/trajectory_io.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {
namespace {

/// scans.csv as a header name -> column index map and rows of numbers.
struct Csv {
  std::map<std::string, std::size_t> column;
  std::vector<std::vector<double>> rows;
  std::vector<std::string> abandoned;  ///< the text column: why the co-processor gave a scan up
  double at(std::size_t row, const std::string& name) const {
    return rows[row].at(column.at(name));
  }
};

Csv read_csv(const std::filesystem::path& path) {
  std::ifstream in(path);
  Csv csv;
  std::string line;
  std::getline(in, line);
  std::istringstream header(line);
  for (std::string name; std::getline(header, name, ',');) {
    csv.column[name] = csv.column.size();
  }
  while (std::getline(in, line)) {
    std::vector<std::string> fields(1);
    for (const char c : line) {  // keeps empty fields, the last one too
      if (c == ',') {
        fields.emplace_back();
      } else {
        fields.back() += c;
      }
    }
    EXPECT_EQ(fields.size(), csv.column.size()) << line;
    std::vector<double> row;
    for (std::size_t i = 0; i < fields.size(); ++i) {
      const bool text = csv.column.contains("abandoned") && i == csv.column.at("abandoned");
      if (text) csv.abandoned.push_back(fields[i]);
      row.push_back(text ? std::nan("") : std::stod(fields[i]));
    }
    csv.rows.push_back(std::move(row));
  }
  return csv;
}

// A QLIO run over CAN FD: the summary's byte and bit figures are those of the per-scan CSV (the
// scans that carried measurements), the paper's bit count is below the honest one, the latency
// covers the link time, and the trajectory has one pose per fused scan.
TEST(RunLinked, QlioOverCanFdSummarizesWhatCrossedTheLink) {
  TempDir dir;
  const auto out = dir.path() / "run";
  const CliRun run = run_qlio({"run", "--mode", "qlio", "--link", "canfd:1M/5M", "--source",
                               "sim:day02", "--profile", "mcd-livox", "--duration", "4", "--out",
                               out.string(), "--json", "--quiet"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto printed = nlohmann::json::parse(run.out);
  const auto summary = read_json(out / "summary.json");
  EXPECT_EQ(printed["bits_per_measurement"], summary["bits_per_measurement"]);
  EXPECT_EQ(summary["mode"], "qlio");
  EXPECT_EQ(summary["link"], "canfd:1M/5M");
  EXPECT_FALSE(summary["diverged"].get<bool>());

  const Csv csv = read_csv(out / "scans.csv");
  ASSERT_GT(csv.rows.size(), 30u);
  // No loss on this link: nothing abandoned, nothing timed out.
  ASSERT_EQ(csv.abandoned.size(), csv.rows.size());
  EXPECT_EQ(std::count(csv.abandoned.begin(), csv.abandoned.end(), ""),
            static_cast<std::ptrdiff_t>(csv.rows.size()));
  EXPECT_EQ(summary["scans_abandoned"].get<int64_t>(), 0);
  EXPECT_EQ(summary["scans_timed_out"].get<int64_t>(), 0);
  double bytes = 0, meas = 0, bytes_max = 0, all_bytes = 0;
  std::size_t fused = 0, measured = 0;
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    if (csv.at(i, "fused") == 0) continue;
    ++fused;
    all_bytes += csv.at(i, "message_bytes");
    EXPECT_EQ(csv.at(i, "points_sent"), 0.0) << "the split sends no points";
    if (csv.at(i, "measurements") == 0) continue;
    ++measured;
    bytes += csv.at(i, "message_bytes");
    meas += csv.at(i, "measurements");
    bytes_max = std::max(bytes_max, csv.at(i, "message_bytes"));
    EXPECT_GE(csv.at(i, "latency_ms"), csv.at(i, "link_ms")) << "row " << i;
    EXPECT_GT(csv.at(i, "link_ms"), 0.0) << "row " << i;
  }
  ASSERT_GT(measured, 30u);
  EXPECT_GE(measured + 1, fused);  // only the first scan (it starts the map) carries none
  EXPECT_EQ(summary["scans"].get<std::size_t>(), fused);
  EXPECT_EQ(dataset::read_tum(out / "trajectory.tum").size(), fused);

  const double n = static_cast<double>(measured);
  EXPECT_GT(summary["measurements_per_scan_mean"].get<double>(), 0.0);
  EXPECT_NEAR(summary["measurements_per_scan_mean"].get<double>(), meas / n, 1e-9);
  EXPECT_NEAR(summary["bytes_per_scan_mean"].get<double>(), bytes / n, 1e-9);
  EXPECT_EQ(summary["bytes_per_scan_max"].get<double>(), bytes_max);
  EXPECT_GE(summary["bytes_per_scan_max"].get<double>(),
            summary["bytes_per_scan_mean"].get<double>());
  // Bits per measurement charge every MEASUREMENTS message, the first scan's empty one too.
  const double bits = summary["bits_per_measurement"].get<double>();
  EXPECT_GT(all_bytes, bytes);
  EXPECT_NEAR(bits, 8.0 * all_bytes / meas, 1e-9);
  EXPECT_FALSE(summary.contains("points_sent_per_scan_mean"));
  EXPECT_GT(summary["paper_bits_per_measurement"].get<double>(), 0.0);
  EXPECT_LT(summary["paper_bits_per_measurement"].get<double>(), bits);
  // l_z + 3 l_p = 38 bits per member is a floor of the honest count with the default quantizer.
  EXPECT_GT(bits, 38.0);
  for (const char* key : {"encode_ms", "decode_ms", "latency_ms", "link_ms"}) {
    ASSERT_TRUE(summary.contains(key)) << key;
    EXPECT_GE(summary[key]["max_ms"].get<double>(), summary[key]["median_ms"].get<double>());
  }
  EXPECT_GT(summary["encode_ms"]["median_ms"].get<double>(), 0.0);
  EXPECT_GT(summary["decode_ms"]["median_ms"].get<double>(), 0.0);
  EXPECT_GT(summary["latency_ms"]["median_ms"].get<double>(),
            summary["link_ms"]["median_ms"].get<double>());
  ASSERT_TRUE(summary.contains("accuracy"));
  EXPECT_GT(summary["accuracy"]["path_length_m"].get<double>(), 5.0);
  EXPECT_LT(summary["accuracy"]["ate_trans_percent_of_path"].get<double>(), 2.0);
  EXPECT_GE(summary["link_totals"]["message_bytes"].get<double>(), bytes);
}

// A compressed-scan mode sends points: its summary gives the points sent per scan (those in
// SCAN_DATA) next to the measurements (the points the host's estimator used), and no paper's
// count, which is of quantized residual codes.
TEST(RunLinked, ScanModesCountThePointsSentAndThoseUsed) {
  TempDir dir;
  const auto out = dir.path() / "int8";
  const CliRun run =
      run_qlio({"run", "--mode", "int8", "--link", "spi:10M", "--source", "sim:day02", "--profile",
                "mcd-livox", "--duration", "2", "--out", out.string(), "--quiet"});
  ASSERT_EQ(run.code, 0) << run.err;
  EXPECT_NE(run.out.find(" / points used; "), std::string::npos) << run.out;
  EXPECT_EQ(run.out.find("paper's accounting"), std::string::npos) << run.out;
  const auto summary = read_json(out / "summary.json");
  EXPECT_FALSE(summary.contains("paper_bits_per_measurement"));
  const Csv csv = read_csv(out / "scans.csv");
  double sent = 0, used = 0, bytes = 0, n = 0;
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    if (csv.at(i, "fused") == 0) continue;
    ++n;
    sent += csv.at(i, "points_sent");
    used += csv.at(i, "measurements");
    bytes += csv.at(i, "message_bytes");
    EXPECT_LE(csv.at(i, "measurements"), csv.at(i, "points_sent")) << "row " << i;
    // INT8: 36 + 4 n bytes of payload (protocol/scan_codec.hpp), after the message header.
    EXPECT_GT(csv.at(i, "message_bytes"), 36 + 4 * csv.at(i, "points_sent")) << "row " << i;
  }
  ASSERT_GT(n, 10);
  EXPECT_GT(used, 0.0);
  EXPECT_LT(used, sent) << "not every point sent finds a plane";
  EXPECT_NEAR(summary["points_sent_per_scan_mean"].get<double>(), sent / n, 1e-9);
  EXPECT_NEAR(summary["measurements_per_scan_mean"].get<double>(), used / n, 1e-9);
  EXPECT_NEAR(summary["bits_per_measurement"].get<double>(), 8 * bytes / used, 1e-9);
}

// The quantizer is the profile's unless a flag says otherwise: what crossed the link is counted
// against the widths the summary reports (every member carries l_z + 3 l_p bits at least).
TEST(RunLinked, TheProfilesQuantizerIsUsedUnlessAFlagOverridesIt) {
  TempDir dir;
  const std::string yaml =
      edited_profile("mcd-livox", {{"  l_p: 12 ", "  l_p: 14 "},
                                   {"  l_z: 2 ", "  l_z: 3 "},
                                   {"  rq_mode: normal ", "  rq_mode: residual "}});
  const auto profile = dir.path() / "wide.yaml";
  std::ofstream(profile) << yaml;
  const auto run = [&](const std::vector<std::string>& flags) {
    std::vector<std::string> args{"run",       "--mode",    "qlio",           "--source",
                                  "sim:day02", "--profile", profile.string(), "--duration",
                                  "1.5",       "--quiet",   "--json"};
    args.insert(args.end(), flags.begin(), flags.end());
    const CliRun r = run_qlio(args);
    EXPECT_EQ(r.code, 0) << r.err;
    return r.code == 0 ? nlohmann::json::parse(r.out) : nlohmann::json{};
  };
  const auto from_profile = run({});
  ASSERT_TRUE(from_profile.contains("quantizer"));
  EXPECT_EQ(from_profile["quantizer"]["l_p"], 14);
  EXPECT_EQ(from_profile["quantizer"]["l_n"], 3);
  EXPECT_EQ(from_profile["quantizer"]["l_z"], 3);
  EXPECT_EQ(from_profile["quantizer"]["rq_mode"], "residual");
  EXPECT_GT(from_profile["bits_per_measurement"].get<double>(), 3.0 + 3 * 14);

  const auto from_flags = run({"--lp", "6", "--lz", "1", "--ln", "2", "--rq-mode", "normal"});
  ASSERT_TRUE(from_flags.contains("quantizer"));
  EXPECT_EQ(from_flags["quantizer"]["l_p"], 6);
  EXPECT_EQ(from_flags["quantizer"]["l_n"], 2);
  EXPECT_EQ(from_flags["quantizer"]["l_z"], 1);
  EXPECT_EQ(from_flags["quantizer"]["rq_mode"], "normal");
  const double bits = from_flags["bits_per_measurement"].get<double>();
  EXPECT_GT(bits, 1.0 + 3 * 6);
  EXPECT_LT(bits, 3.0 + 3 * 14) << "the narrower widths crossed the link";
}

// One scan's messages that take more of a scan period on the link than the cycle leaves is warned
// of, with their time. At the 1500 B cap on classic CAN, MEASUREMENTS over ISO-TP alone are 215
// frames (a 6 B first frame, 7 B per consecutive frame) of at least 111 bits and 3 of
// intermission; the request, the response (4 motion samples, the prior spread) and the state
// update add under 60 frames, each at most 163 bits with worst-case stuffing.
TEST(RunLinked, AScanCycleThatCrowdsTheScanPeriodIsWarnedOf) {
  TempDir dir;
  const auto run = [&](const std::string& link) {
    return run_qlio({"run", "--mode", "qlio", "--link", link, "--max-bytes", "1500", "--source",
                     "sim:day02", "--profile", "mcd-livox", "--duration", "0.5", "--quiet", "--out",
                     (dir.path() / link).string()});
  };
  const CliRun slow = run("can:500k");
  const std::string says = "warning: one scan's messages, MEASUREMENTS at the cap of 1500 B, take ";
  const auto at = slow.err.find(says);
  ASSERT_NE(at, std::string::npos) << slow.err;
  const double ms = std::stod(slow.err.substr(at + says.size()));
  EXPECT_GE(ms, 215 * 114 / 500e3 * 1e3) << slow.err;
  EXPECT_LE(ms, (215 + 60) * 163 / 500e3 * 1e3) << slow.err;
  EXPECT_NE(slow.err.find("ms on can:500k"), std::string::npos) << slow.err;
  for (const std::string fast : {"can:1M", "spi:10M"}) {
    const CliRun r = run(fast);
    EXPECT_EQ(r.err.find("warning: one scan's messages"), std::string::npos)
        << fast << ": " << r.err;
  }
}

TEST(RunLinked, BadLinkAndModeAreUsageErrors) {
  TempDir dir;
  const auto out = dir.path() / "x";
  const CliRun bad_link = run_qlio({"run", "--mode", "qlio", "--link", "can:fast", "--source",
                                    "sim:day02", "--profile", "mcd-livox", "--out", out.string()});
  EXPECT_EQ(bad_link.code, 2);
  EXPECT_NE(bad_link.err.find("--link: link 'can:fast': bitrate 'fast' is not a number"),
            std::string::npos)
      << bad_link.err;
  EXPECT_FALSE(std::filesystem::exists(out)) << "nothing is written for a rejected link";

  // A residual range above the profile's gate (mcd-livox: 0.3 m) is refused before the run.
  const CliRun bad_range = run_qlio({"run", "--mode", "qlio", "--rthr", "0.4", "--source",
                                     "sim:day02", "--profile", "mcd-livox", "--out", out.string()});
  EXPECT_EQ(bad_range.code, 2);
  EXPECT_NE(bad_range.err.find("--rthr/--gate with profile mcd-livox: QuantizerParams.r_gate_m = "
                               "0.300000 must be 0"),
            std::string::npos)
      << bad_range.err;
  EXPECT_FALSE(std::filesystem::exists(out));

  // The sequential QMAP update is single pass: Newton steps with it are refused before the run.
  const CliRun bad_steps =
      run_qlio({"run", "--mode", "qlio", "--estimator", "qmap-seq", "--newton-steps", "2",
                "--source", "sim:day02", "--profile", "mcd-livox", "--out", out.string()});
  EXPECT_EQ(bad_steps.code, 2);
  EXPECT_NE(bad_steps.err.find("--newton-steps: the sequential QMAP update (qmap-seq) is single"),
            std::string::npos)
      << bad_steps.err;
  EXPECT_FALSE(std::filesystem::exists(out));

  const CliRun bad_mode = run_qlio({"run", "--mode", "bogus", "--out", out.string()});
  EXPECT_NE(bad_mode.code, 0);
  EXPECT_NE(bad_mode.code, 2);  // a parse (usage) error, not an input error
  EXPECT_NE(bad_mode.err.find("--mode"), std::string::npos) << bad_mode.err;
  EXPECT_NE(bad_mode.err.find("bogus"), std::string::npos) << bad_mode.err;
  EXPECT_FALSE(std::filesystem::exists(out));
}

}  // namespace
}  // namespace qlio::test
