#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {
namespace {

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

/// The value following `flag` in a space-separated command line ("" if absent).
std::string arg_after(const std::string& line, const std::string& flag) {
  std::istringstream in(line);
  for (std::string word; in >> word;) {
    if (word == flag) {
      std::string value;
      in >> value;
      return value;
    }
  }
  return "";
}

std::string lnlz_key(int ln, int lz) {
  return "livox-night13-qlio-lp12-ln" + std::to_string(ln) + "-lz" + std::to_string(lz) +
         "-normal-rqrs-qmap";
}

void write_summary(const std::filesystem::path& out, const std::string& key,
                   const nlohmann::json& summary) {
  const auto dir = out / "runs" / key;
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "summary.json") << summary.dump(2);
}

/// The built `qlio` the sweep runs its subprocesses with. (Without --qlio a sweep spawns its own
/// executable, which in-process is this test binary.)
std::string qlio_binary() {
  const std::string path = std::string(QLIO_BINARY_DIR) + "/cli/qlio";
  EXPECT_TRUE(std::filesystem::exists(path)) << path << " (build the qlio target)";
  return path;
}

/// Checks one emitted job line of the lnlz table and returns its (l_n, l_z).
std::pair<int, int> check_lnlz_job(const std::string& line, const std::string& out) {
  EXPECT_EQ(arg_after(line, "run"), "--mode") << line;
  EXPECT_EQ(arg_after(line, "--mode"), "qlio") << line;
  EXPECT_EQ(arg_after(line, "--profile"), "mcd-livox") << line;
  EXPECT_EQ(arg_after(line, "--lp"), "12") << line;
  EXPECT_EQ(arg_after(line, "--rq-mode"), "normal") << line;
  EXPECT_EQ(arg_after(line, "--estimator"), "qmap") << line;
  EXPECT_EQ(arg_after(line, "--link"), "spi:10M") << line;
  EXPECT_EQ(line.find("--no-resample"), std::string::npos) << line;
  const int ln = std::stoi(arg_after(line, "--ln"));
  const int lz = std::stoi(arg_after(line, "--lz"));
  EXPECT_EQ(arg_after(line, "--out"), out + "/runs/" + lnlz_key(ln, lz)) << line;
  return {ln, lz};
}

std::set<std::pair<int, int>> all_lnlz() {
  std::set<std::pair<int, int>> expected;
  for (int ln = 1; ln <= 3; ++ln) {
    for (int lz = 1; lz <= 4; ++lz) expected.insert({ln, lz});
  }
  return expected;
}

// Table IV (l_n x l_z on the Mid-70's night13) is 12 `qlio run` jobs, one per (l_n, l_z), with
// the sweep's source, profile, duration and output directory.
TEST(SweepCommand, EmitJobsListsOneRunPerLnLz) {
  TempDir dir;
  const std::string out = (dir.path() / "sweep").string();
  const CliRun run =
      run_qlio({"sweep", "--emit-jobs", "--no-bags", "--tables", "lnlz", "--sensors", "livox",
                "--sequences", "night13", "--duration", "5", "--out", out, "--qlio", "qlio"});
  ASSERT_EQ(run.code, 0) << run.err;
  const auto lines = lines_of(run.out);
  ASSERT_EQ(lines.size(), 12u) << run.out;
  std::set<std::pair<int, int>> lnlz;
  for (const auto& line : lines) {
    EXPECT_EQ(line.rfind("qlio run ", 0), 0u) << line;
    EXPECT_EQ(arg_after(line, "--source"), "sim:night13") << line;
    EXPECT_EQ(arg_after(line, "--duration"), "5") << line;
    lnlz.insert(check_lnlz_job(line, out));
  }
  EXPECT_EQ(lnlz, all_lnlz());
  EXPECT_FALSE(std::filesystem::exists(std::filesystem::path(out) / "bags"));
}

// With bags (the default) the sweep simulates the sequence once into DIR/bags/ and the jobs read
// that bag and its ground truth; a job whose summary exists is not listed again, and the bag is
// not simulated again.
TEST(SweepCommand, EmitJobsSimulatesTheBagOnceAndSkipsFinishedRuns) {
  TempDir dir;
  const std::string out = (dir.path() / "sweep").string();
  const std::string qlio = qlio_binary();
  ASSERT_TRUE(std::filesystem::exists(qlio));
  const std::vector<std::string> args = {
      "sweep",   "--emit-jobs", "--tables", "lnlz",  "--sensors", "livox",  "--sequences",
      "night13", "--duration",  "2",        "--out", out,         "--qlio", qlio};
  const CliRun run = run_qlio(args);
  ASSERT_EQ(run.code, 0) << run.err;
  const auto bags = std::filesystem::path(out) / "bags" / "livox-night13";
  ASSERT_TRUE(std::filesystem::exists(bags / "night13.bag")) << run.err;
  ASSERT_TRUE(std::filesystem::exists(bags / "pose_inW.csv"));
  const auto bag_time = std::filesystem::last_write_time(bags / "night13.bag");
  const auto lines = lines_of(run.out);
  ASSERT_EQ(lines.size(), 12u) << run.out;
  std::set<std::pair<int, int>> lnlz;
  for (const auto& line : lines) {
    EXPECT_EQ(line.rfind(qlio + " run ", 0), 0u) << line;
    EXPECT_EQ(arg_after(line, "--source"), "bag:" + (bags / "night13.bag").string()) << line;
    EXPECT_EQ(arg_after(line, "--gt"), (bags / "pose_inW.csv").string()) << line;
    lnlz.insert(check_lnlz_job(line, out));
  }
  EXPECT_EQ(lnlz, all_lnlz());

  write_summary(out, lnlz_key(2, 3), {{"diverged", false}});
  const CliRun again = run_qlio(args);
  ASSERT_EQ(again.code, 0) << again.err;
  const auto rest = lines_of(again.out);
  EXPECT_EQ(rest.size(), 11u);
  for (const auto& line : rest) EXPECT_EQ(line.find(lnlz_key(2, 3)), std::string::npos) << line;
  EXPECT_EQ(std::filesystem::last_write_time(bags / "night13.bag"), bag_time);
  EXPECT_EQ(again.err.find("simulating"), std::string::npos) << again.err;
}

// The other tables' jobs on both sensors, against the set the paper's tables call for: Table I's
// five methods; l_n 1-3 and l_z 1-4 (Table III); l_p with and without rQrs on the OS1-128 only
// (Table V); both rQ modes; QMAP, sequential QMAP and midpoint at l_z = 1 and 2. A configuration
// two tables share (the default QLIO run) is listed once.
TEST(SweepCommand, EmitJobsCoverEveryTableOnceOnBothSensors) {
  TempDir dir;
  const std::string out = (dir.path() / "sweep").string();
  const CliRun run = run_qlio({"sweep", "--emit-jobs", "--no-bags", "--tables",
                               "methods,ln,lz,lp,rqmode,estimator", "--sensors", "ouster,livox",
                               "--sequences", "day02", "--lp-values", "3,6,12", "--duration", "5",
                               "--out", out, "--qlio", "qlio"});
  ASSERT_EQ(run.code, 0) << run.err;
  // (profile, mode, l_p, l_n, l_z, rQ mode, rQrs, estimator); non-QLIO modes carry no quantizer.
  using Config =
      std::tuple<std::string, std::string, int, int, int, std::string, bool, std::string>;
  std::set<Config> expected;
  for (const std::string profile : {"mcd-ouster", "mcd-livox"}) {
    for (const char* mode : {"central", "rqrs", "int8", "draco"}) {
      expected.insert({profile, mode, 0, 0, 0, "", false, ""});
    }
    auto qlio = [&](int lp, int ln, int lz, const char* rq, bool rqrs, const char* est) {
      expected.insert({profile, "qlio", lp, ln, lz, rq, rqrs, est});
    };
    qlio(12, 3, 2, "normal", true, "qmap");  // Table I's QLIO row
    for (int ln = 1; ln <= 3; ++ln) qlio(12, ln, 2, "normal", true, "qmap");
    for (int lz = 1; lz <= 4; ++lz) qlio(12, 3, lz, "normal", true, "qmap");
    if (profile == "mcd-ouster") {
      for (int lp : {3, 6, 12}) {
        for (bool rqrs : {false, true}) qlio(lp, 3, 2, "normal", rqrs, "qmap");
      }
    }
    qlio(12, 3, 2, "residual", true, "qmap");
    for (int lz = 1; lz <= 2; ++lz) {
      for (const char* est : {"qmap", "qmap-seq", "midpoint"}) qlio(12, 3, lz, "normal", true, est);
    }
  }
  std::set<Config> listed;
  const auto lines = lines_of(run.out);
  for (const auto& line : lines) {
    EXPECT_EQ(arg_after(line, "--source"), "sim:day02") << line;
    EXPECT_EQ(arg_after(line, "--link"), "spi:10M") << line;
    const std::string mode = arg_after(line, "--mode");
    Config c{arg_after(line, "--profile"), mode, 0, 0, 0, "", false, ""};
    if (mode == "qlio") {
      c = {std::get<0>(c),
           mode,
           std::stoi(arg_after(line, "--lp")),
           std::stoi(arg_after(line, "--ln")),
           std::stoi(arg_after(line, "--lz")),
           arg_after(line, "--rq-mode"),
           line.find("--no-resample") == std::string::npos,
           arg_after(line, "--estimator")};
    } else {
      EXPECT_EQ(line.find("--lz"), std::string::npos) << line;
    }
    EXPECT_TRUE(listed.insert(c).second) << "listed twice: " << line;
  }
  EXPECT_EQ(lines.size(), 35u);  // 4 + 16 on the OS1-128, 4 + 11 on the Mid-70
  EXPECT_EQ(listed, expected);
}

// --collect reads the runs' summaries into sweep.csv (one row per job, its values or "missing")
// and tables.md (ATE m/deg, X for a missing or diverged run).
TEST(SweepCommand, CollectTabulatesTheSummariesAndMarksTheRestX) {
  TempDir dir;
  const auto out = dir.path() / "sweep";
  write_summary(out, lnlz_key(1, 1),
                {{"diverged", false},
                 {"accuracy", {{"ate_trans_rmse_m", 0.123}, {"ate_rot_rmse_deg", 0.456}}},
                 {"bits_per_measurement", 41.5},
                 {"paper_bits_per_measurement", 15.25},
                 {"measurements_per_scan_mean", 321.5},
                 {"bytes_per_scan_mean", 1700.0},
                 {"bytes_per_scan_max", 2100.0},
                 {"encode_decode_ms_mean", 0.75},
                 {"latency_ms", {{"median_ms", 3.0}, {"p99_ms", 9.5}, {"max_ms", 12.0}}}});
  write_summary(out, lnlz_key(3, 2),
                {{"diverged", false},
                 {"accuracy", {{"ate_trans_rmse_m", 0.789}, {"ate_rot_rmse_deg", 0.321}}},
                 {"bits_per_measurement", 44.0}});
  write_summary(out, lnlz_key(2, 4), {{"diverged", true}, {"bits_per_measurement", 40.0}});
  const CliRun run =
      run_qlio({"sweep", "--collect", "--tables", "lnlz", "--sensors", "livox", "--sequences",
                "night13", "--duration", "5", "--out", out.string(), "--qlio", qlio_binary()});
  ASSERT_EQ(run.code, 0) << run.err;

  const auto csv = read_lines(out / "sweep.csv");
  ASSERT_EQ(csv.size(), 13u);
  EXPECT_EQ(csv[0].rfind("key,sensor,sequence,mode,l_p,l_n,l_z,", 0), 0u) << csv[0];
  std::map<std::string, std::string> rows;
  for (std::size_t i = 1; i < csv.size(); ++i) rows[csv[i].substr(0, csv[i].find(','))] = csv[i];
  ASSERT_EQ(rows.size(), 12u);
  EXPECT_EQ(rows[lnlz_key(1, 1)],
            lnlz_key(1, 1) +
                ",livox,night13,qlio,12,1,1,normal,1,qmap,ok,0.12300,0.45600,321.50,1700.0,2100,"
                "41.500,15.250,0.7500,9.50");
  EXPECT_NE(rows[lnlz_key(3, 2)].find(",3,2,normal,1,qmap,ok,0.78900,0.32100,"), std::string::npos)
      << rows[lnlz_key(3, 2)];
  EXPECT_NE(rows[lnlz_key(3, 2)].find(",44.000,"), std::string::npos) << rows[lnlz_key(3, 2)];
  EXPECT_NE(rows[lnlz_key(2, 4)].find(",diverged,"), std::string::npos) << rows[lnlz_key(2, 4)];
  std::size_t missing = 0;
  for (const auto& [key, row] : rows) missing += row.find(",missing,") != std::string::npos;
  EXPECT_EQ(missing, 9u);

  std::ifstream md_in(out / "tables.md");
  std::stringstream md;
  md << md_in.rdbuf();
  EXPECT_EQ(md.str(), run.out);
  EXPECT_NE(md.str().find("Table IV"), std::string::npos) << md.str();
  EXPECT_NE(md.str().find("| l_z=1 | 0.123/0.456 | X | X |"), std::string::npos) << md.str();
  EXPECT_NE(md.str().find("| l_z=2 | X | X | 0.789/0.321 |"), std::string::npos) << md.str();
  EXPECT_NE(md.str().find("| l_z=3 | X | X | X |"), std::string::npos) << md.str();
  EXPECT_NE(md.str().find("| l_z=4 | X | X | X |"), std::string::npos) << md.str();
}

TEST(SweepCommand, CollectWithNoFinishedRunIsAnInputError) {
  TempDir dir;
  const auto out = dir.path() / "sweep";
  const CliRun run = run_qlio({"sweep", "--collect", "--tables", "lnlz", "--sensors", "livox",
                               "--sequences", "night13", "--out", out.string()});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("--collect: none of the 12 runs has a summary.json under " +
                         (out / "runs").string()),
            std::string::npos)
      << run.err;
}

// A run that leaves no summary (here: its binary rejects every run) fails the sweep and names
// the run's log; the tables are still written, X for it.
TEST(SweepCommand, ARunWithoutASummaryFailsTheSweep) {
  TempDir dir;
  const auto out = dir.path() / "sweep";
  const auto fake = dir.path() / "fake-qlio";
  {
    std::ofstream script(fake);
    script << "#!/bin/sh\necho \"fake-qlio: error: no\" >&2\nexit 2\n";
  }
  std::filesystem::permissions(fake, std::filesystem::perms::owner_all);
  const CliRun run =
      run_qlio({"sweep", "--no-bags", "--tables", "lnlz", "--sensors", "livox", "--sequences",
                "night13", "--out", out.string(), "--qlio", fake.string(), "-j", "2"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("12 of 12 runs failed without a summary.json"), std::string::npos)
      << run.err;
  EXPECT_NE(run.err.find("stderr.txt; its last lines:\n  fake-qlio: error: no"), std::string::npos)
      << run.err;
  EXPECT_TRUE(std::filesystem::exists(out / "tables.md"));
}

TEST(SweepCommand, ABadLinkOrBinaryIsNamedBeforeAnyRun) {
  TempDir dir;
  const auto out = dir.path() / "sweep";
  const CliRun link = run_qlio({"sweep", "--emit-jobs", "--link", "can:abc", "--out", out.string(),
                                "--qlio", qlio_binary()});
  EXPECT_EQ(link.code, 2);
  EXPECT_NE(link.err.find("--link: link 'can:abc'"), std::string::npos) << link.err;
  EXPECT_TRUE(link.out.empty()) << link.out;
  const CliRun binary =
      run_qlio({"sweep", "--tables", "lnlz", "--out", out.string(), "--qlio", "/nonexistent/q"});
  EXPECT_EQ(binary.code, 2);
  EXPECT_NE(binary.err.find("--qlio /nonexistent/q: not an executable file"), std::string::npos)
      << binary.err;
  const CliRun bare = run_qlio(
      {"sweep", "--tables", "lnlz", "--out", out.string(), "--qlio", "no-such-qlio-binary"});
  EXPECT_EQ(bare.code, 2);
  EXPECT_NE(bare.err.find("--qlio no-such-qlio-binary: not an executable file on PATH"),
            std::string::npos)
      << bare.err;
  EXPECT_FALSE(std::filesystem::exists(out));
  // A bare name is looked up on PATH, as the shell that runs the jobs does: `true` is found,
  // runs, and leaves no summary.
  const CliRun on_path =
      run_qlio({"sweep", "--no-bags", "--tables", "lnlz", "--sensors", "livox", "--sequences",
                "night13", "--out", out.string(), "--qlio", "true"});
  EXPECT_EQ(on_path.code, 2);
  EXPECT_NE(on_path.err.find("12 of 12 runs failed without a summary.json"), std::string::npos)
      << on_path.err;
}

TEST(SweepCommand, UnknownSequenceIsAnInputError) {
  TempDir dir;
  const auto out = dir.path() / "sweep";
  const CliRun run = run_qlio({"sweep", "--emit-jobs", "--tables", "lnlz", "--sequences",
                               "night13,day99", "--out", out.string(), "--qlio", qlio_binary()});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("unknown sequence 'day99'"), std::string::npos) << run.err;
  EXPECT_TRUE(run.out.empty()) << run.out;
  EXPECT_FALSE(std::filesystem::exists(out));
}

}  // namespace
}  // namespace qlio::test
