#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "dataset/trajectory_io.hpp"
#include "tests/cli/cli_test_util.hpp"

namespace qlio::test {
namespace {

// `qlio run` on a short simulation writes the three outputs, consistent with each other, and
// reports ATE against the simulator's ground truth.
TEST(RunCommand, CentralOnSimWritesTrajectoryScansAndSummary) {
  TempDir dir;
  const auto out = dir.path() / "run";
  const CliRun run = run_qlio({"run", "--mode", "central", "--source", "sim:day02", "--profile",
                               "mcd-livox", "--duration", "5", "--out", out.string()});
  ASSERT_EQ(run.code, 0) << run.err;
  EXPECT_NE(run.out.find("ATE"), std::string::npos) << run.out;
  const auto summary = read_json(out / "summary.json");
  const auto trajectory = dataset::read_tum(out / "trajectory.tum");
  const auto rows = read_lines(out / "scans.csv");
  const auto scans = summary["scans"].get<size_t>();
  EXPECT_GE(scans, 45u);
  EXPECT_EQ(trajectory.size(), scans);
  ASSERT_EQ(rows.size(), scans + 1);  // header
  EXPECT_EQ(rows[0].substr(0, 28), "stamp_s,points_in,points_pre");
  EXPECT_FALSE(summary["diverged"].get<bool>());
  ASSERT_TRUE(summary.contains("accuracy"));
  EXPECT_LT(summary["accuracy"]["ate_trans_percent_of_path"].get<double>(), 1.0);
  EXPECT_GT(summary["stages"]["total"]["median_ms"].get<double>(), 0.0);
  EXPECT_TRUE(std::filesystem::exists(out / "groundtruth.tum"));
  // The per-scan CSV stamps are the trajectory's.
  std::istringstream last(rows.back());
  double stamp = 0;
  last >> stamp;
  EXPECT_NEAR(stamp, trajectory.back().stamp.sec(), 1e-6);
}

// The same simulated data through a bag (written by `qlio sim`, read by BagSource) gives the
// same trajectory as the in-process simulation: the reader is a faithful peer of the source.
TEST(RunCommand, BagSourceMatchesInProcessSimulation) {
  TempDir dir;
  const auto sim_dir = dir.path() / "sim";
  ASSERT_EQ(run_qlio({"sim", "--sequence", "day10", "--sensor", "livox", "--duration", "4", "--out",
                      sim_dir.string()})
                .code,
            0);
  const CliRun from_bag = run_qlio(
      {"run", "--source", "bag:" + (sim_dir / "day10.bag").string(), "--profile", "mcd-livox",
       "--gt", (sim_dir / "pose_inW.csv").string(), "--out", (dir.path() / "bag").string()});
  ASSERT_EQ(from_bag.code, 0) << from_bag.err;
  const CliRun from_sim = run_qlio({"run", "--source", "sim:day10", "--profile", "mcd-livox",
                                    "--duration", "4", "--out", (dir.path() / "sim-run").string()});
  ASSERT_EQ(from_sim.code, 0) << from_sim.err;
  const auto a = dataset::read_tum(dir.path() / "bag" / "trajectory.tum");
  const auto b = dataset::read_tum(dir.path() / "sim-run" / "trajectory.tum");
  ASSERT_EQ(a.size(), b.size());
  ASSERT_GT(a.size(), 30u);
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].stamp, b[i].stamp);
    EXPECT_LT((a[i].T_world_body.translation() - b[i].T_world_body.translation()).norm(), 1e-4)
        << i;
  }
  EXPECT_TRUE(read_json(dir.path() / "bag" / "summary.json").contains("accuracy"));
}

/// Runs `qlio run ARGS --out OUT` and expects exit code 2 with `needle` on stderr.
void expect_input_error(std::vector<std::string> args, const std::string& out,
                        const std::string& needle) {
  args.insert(args.begin(), "run");
  args.insert(args.end(), {"--out", out});
  const CliRun run = run_qlio(args);
  EXPECT_EQ(run.code, 2) << needle;
  EXPECT_NE(run.err.find(needle), std::string::npos) << run.err;
}

TEST(RunCommand, BadInputsExitWithTwoAndSayWhy) {
  TempDir dir;
  const std::string out = (dir.path() / "x").string();
  expect_input_error({"--source", "sim:day99"}, out, "unknown sequence");
  expect_input_error({"--source", "file.bag"}, out, "expected sim:SEQUENCE");
  expect_input_error({"--source", "bag:/nonexistent/a.bag"}, out, "/nonexistent/a.bag");
  expect_input_error({"--source", "sim:day02", "--profile", "nope"}, out, "profile 'nope'");
  expect_input_error({"--source", "sim:day02", "--gt", "gt.tum"}, out,
                     "--gt applies to bag sources");
  // Numbers CLI11's own checks would let through: NaN, and a negative seed wrapped to 2^64 - 1.
  const struct {
    std::vector<std::string> args;
    std::string says;
  } numbers[] = {
      {{"--rthr", "nan"}, "--rthr: 'nan' is not a finite number in [0, 10]"},
      {{"--limit", "-1"}, "--limit: '-1' is not a finite number >= 0"},
      {{"--noise-seed", "-1"}, "--noise-seed: '-1' is not a whole number"},
      {{"--seed", "99999999999999999999"}, "--seed: '99999999999999999999' is not a whole number"},
  };
  for (const auto& n : numbers) {
    std::vector<std::string> args{"run", "--out", out};
    args.insert(args.end(), n.args.begin(), n.args.end());
    const CliRun bad = run_qlio(args);
    EXPECT_NE(bad.code, 0) << n.says;
    EXPECT_NE(bad.err.find(n.says), std::string::npos) << bad.err;
  }
  // A flag the run would drop without a word is refused by name.
  expect_input_error({"--mode", "int8", "--lz", "1", "--max-bytes", "900"}, out,
                     "--lz, --max-bytes: for the split modes (qlio, rqrs) only, not --mode int8");
  expect_input_error({"--impair", "loss=0.5"}, out,
                     "--impair: only over a --link (--mode central without one runs in-process)");
  expect_input_error({"--mode", "qlio", "--link", ""}, out, "--link is empty");
  expect_input_error({"--source", "sim:day02", "--limit", "3"}, out,
                     "--limit bounds a bag: source; a sim: source takes --duration");
  expect_input_error({"--source", "bag:x.bag", "--duration", "3", "--no-noise"}, out,
                     "--duration, --no-noise: for a sim: source only, not a bag");
  for (const std::vector<std::string>& words :
       {std::vector<std::string>{"frobnicate"}, std::vector<std::string>{"capture", "analyse"}}) {
    const CliRun r = run_qlio(words);
    EXPECT_EQ(r.code, 2);
    EXPECT_NE(r.err.find("unknown command '" + words.back() + "' (commands: "), std::string::npos)
        << r.err;
  }
  const CliRun run = run_qlio({"run", "--mode", "split", "--out", out});
  EXPECT_NE(run.code, 0);
  EXPECT_NE(run.err.find("split"), std::string::npos) << run.err;
  EXPECT_FALSE(std::filesystem::exists(out)) << "nothing is written for a rejected command";
}

// A ground-truth file that cannot be read fails before the run starts (not after a long run).
TEST(RunCommand, BadGroundTruthFailsBeforeRunning) {
  TempDir dir;
  const auto sim_dir = dir.path() / "sim";
  ASSERT_EQ(run_qlio({"sim", "--sequence", "day02", "--sensor", "livox", "--duration", "1", "--out",
                      sim_dir.string()})
                .code,
            0);
  const auto out = dir.path() / "run";
  const CliRun run =
      run_qlio({"run", "--source", "bag:" + (sim_dir / "day02.bag").string(), "--profile",
                "mcd-livox", "--gt", (dir.path() / "none.tum").string(), "--out", out.string()});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("none.tum"), std::string::npos) << run.err;
  EXPECT_FALSE(std::filesystem::exists(out / "scans.csv"));
  // 10 ms of the 400 Hz IMU is 4-5 samples: too few to start on, which is said, not "never
  // rested".
  const CliRun short_run =
      run_qlio({"run", "--source", "bag:" + (sim_dir / "day02.bag").string(), "--profile",
                "mcd-livox", "--limit", "0.01", "--out", out.string(), "--quiet"});
  EXPECT_EQ(short_run.code, 2);
  EXPECT_NE(short_run.err.find("IMU samples, fewer than the 20 the filter starts on"),
            std::string::npos)
      << short_run.err;
}

// Data that never rests (here: a zero turn-rate limit no real gyro meets) cannot start the filter:
// the run says so instead of writing an empty trajectory.
TEST(RunCommand, NoStaticImuStartIsAClearError) {
  TempDir dir;
  const std::string yaml = edited_profile(
      "mcd-livox", {{"  init_samples: 20\n", "  init_samples: 20\n  init_max_gyro_radps: 0.0\n"}});
  const auto profile = dir.path() / "restless.yaml";
  std::ofstream(profile) << yaml;
  const CliRun run = run_qlio({"run", "--source", "sim:day02", "--profile", profile.string(),
                               "--duration", "2", "--out", (dir.path() / "x").string(), "--quiet"});
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.err.find("the IMU never rested for 20 consecutive samples"), std::string::npos)
      << run.err;
}

}  // namespace
}  // namespace qlio::test
