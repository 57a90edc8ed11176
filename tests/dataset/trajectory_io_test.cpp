#include "dataset/trajectory_io.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>
#include <functional>
#include <numbers>
#include <random>
#include <sstream>
#include <string>

#include "common/error.hpp"
#include "common/geometry.hpp"
#include "tests/test_util.hpp"

namespace qlio::dataset {
namespace {

using ::testing::HasSubstr;

std::filesystem::path temp_path(const std::string& file_name) {
  return test::scratch_path("qlio_trajectory_io", file_name);
}

std::filesystem::path write_text(const std::string& file_name, const std::string& text) {
  const std::filesystem::path path = temp_path(file_name);
  std::ofstream(path) << text;
  return path;
}

std::string read_text(const std::filesystem::path& path) {
  std::ostringstream text;
  text << std::ifstream(path).rdbuf();
  return text.str();
}

/// Random poses at irregular, nanosecond-exact stamps around an epoch time.
common::Trajectory random_trajectory(std::size_t count) {
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  common::Trajectory trajectory;
  int64_t t_ns = 1'644'822'915'000'000'007;
  for (std::size_t k = 0; k < count; ++k) {
    t_ns += 100'000'000 + static_cast<int64_t>(k) * 13;
    const Eigen::Vector3d omega(3.0 * u(rng), 3.0 * u(rng), 3.0 * u(rng));
    const Eigen::Vector3d p(100.0 * u(rng), 100.0 * u(rng), 1e-7 * u(rng));
    trajectory.push_back(
        {common::Stamp::from_ns(t_ns), common::make_pose(common::so3_exp(omega), p)});
  }
  return trajectory;
}

void expect_same_trajectory(const common::Trajectory& a, const common::Trajectory& b) {
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].stamp.ns, b[k].stamp.ns) << "pose " << k;
    EXPECT_EQ(a[k].T_world_body.translation(), b[k].T_world_body.translation()) << "pose " << k;
    EXPECT_NEAR((a[k].T_world_body.linear() - b[k].T_world_body.linear()).norm(), 0.0, 1e-14)
        << "pose " << k;
  }
}

/// Expects `read` to throw an InputError whose message names file:line and contains `what`.
void expect_input_error(const std::function<void()>& read, const std::filesystem::path& path,
                        int line, const std::string& what) {
  try {
    read();
    ADD_FAILURE() << "no InputError for " << path;
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path.string() + ":" + std::to_string(line) + ": "));
    EXPECT_THAT(e.what(), HasSubstr(what));
  }
}

TEST(TrajectoryIo, TumRoundTripKeepsStampsExactAndPoses) {
  const common::Trajectory trajectory = random_trajectory(200);
  const auto path = temp_path("traj.tum");
  write_tum(path, trajectory);
  expect_same_trajectory(read_tum(path), trajectory);
  expect_same_trajectory(read_trajectory(path), trajectory);
}

TEST(TrajectoryIo, TumWritesNineDecimalStampsAndUnitQuaternions) {
  common::Trajectory trajectory(1);
  trajectory[0].stamp = common::Stamp::from_ns(1'644'822'915'000'000'050);
  trajectory[0].T_world_body = common::make_pose(
      Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitZ()).toRotationMatrix(), {1.5, -2.0, 0.25});
  const auto path = temp_path("one.tum");
  write_tum(path, trajectory);
  const std::string text = read_text(path);
  EXPECT_THAT(text, HasSubstr("\n1644822915.000000050 1.5 -2 0.25 0 0 "));
  std::istringstream line(text.substr(text.find('\n') + 1));
  std::string t;
  double x, y, z, qx, qy, qz, qw;
  line >> t >> x >> y >> z >> qx >> qy >> qz >> qw;
  EXPECT_NEAR(qz, std::sin(0.25), 1e-15);
  EXPECT_NEAR(qw, std::cos(0.25), 1e-15);
}

TEST(TrajectoryIo, McdCsvRoundTripWithHeaderAndIndex) {
  const common::Trajectory trajectory = random_trajectory(50);
  const auto path = temp_path("pose_inW.csv");
  write_mcd_csv(path, trajectory);
  const std::string text = read_text(path);
  EXPECT_EQ(text.substr(0, text.find('\n')), "num,t,x,y,z,qx,qy,qz,qw");
  EXPECT_THAT(text, HasSubstr("\n0,1644822915.100000007,"));
  EXPECT_THAT(text, HasSubstr("\n49,"));
  expect_same_trajectory(read_mcd_csv(path), trajectory);
  expect_same_trajectory(read_trajectory(path), trajectory);
}

TEST(TrajectoryIo, McdCsvReadsWithoutHeaderAndWithWhitespace) {
  const auto with_commas = write_text("a.csv",
                                      "0,10.5,1,2,3,0,0,0,1\n"
                                      "1, 10.6, 4, 5, 6, 0, 0, 1, 0\n");
  const auto with_spaces = write_text("b.csv", "0 10.5 1 2 3 0 0 0 1\n1\t10.6 4 5 6 0 0 1 0\n");
  for (const auto& path : {with_commas, with_spaces}) {
    const common::Trajectory trajectory = read_mcd_csv(path);
    ASSERT_EQ(trajectory.size(), 2u) << path;
    EXPECT_EQ(trajectory[1].stamp.ns, 10'600'000'000);
    EXPECT_EQ(trajectory[1].T_world_body.translation(), Eigen::Vector3d(4, 5, 6));
    EXPECT_NEAR(common::rotation_angle(trajectory[1].T_world_body.linear()), std::numbers::pi,
                1e-12);
    expect_same_trajectory(read_trajectory(path), trajectory);
  }
}

TEST(TrajectoryIo, ReadTrajectorySniffsTheFormatByColumnCount) {
  const auto tum = write_text("x.txt", "# comment\n\n1.0 1 2 3 0 0 0 1\n2.0 1 2 3 0 0 0 1\n");
  const auto csv = write_text("y.txt", "7 1.0 1 2 3 0 0 0 1\n8 2.0 1 2 3 0 0 0 1\n");
  const common::Trajectory from_tum = read_trajectory(tum);
  const common::Trajectory from_csv = read_trajectory(csv);
  ASSERT_EQ(from_tum.size(), 2u);
  expect_same_trajectory(from_tum, from_csv);
  EXPECT_EQ(from_tum[0].T_world_body.translation(), Eigen::Vector3d(1, 2, 3));
  expect_input_error([&] { read_trajectory(write_text("z.txt", "# c\n1 2 3 4 5 6 7\n")); },
                     temp_path("z.txt"), 2, "cannot tell the trajectory format");
}

TEST(TrajectoryIo, StampsParseExactlyToTheNanosecond) {
  const auto path = write_text("ns.tum",
                               "1644822915.123456789 0 0 0 0 0 0 1\n"
                               "1644822915.9999999996 0 0 0 0 0 0 1\n"
                               "1644822917 0 0 0 0 0 0 1\n"
                               "1.644822918e9 0 0 0 0 0 0 1\n");
  const common::Trajectory trajectory = read_tum(path);
  ASSERT_EQ(trajectory.size(), 4u);
  EXPECT_EQ(trajectory[0].stamp.ns, 1'644'822'915'123'456'789);
  EXPECT_EQ(trajectory[1].stamp.ns, 1'644'822'916'000'000'000);
  EXPECT_EQ(trajectory[2].stamp.ns, 1'644'822'917'000'000'000);
  EXPECT_EQ(trajectory[3].stamp.ns, 1'644'822'918'000'000'000);
}

TEST(TrajectoryIo, NearlyUnitQuaternionIsNormalized) {
  const auto path = write_text("q.tum", "1 0 0 0 0 0 0.0001 1.0005\n");
  const Eigen::Matrix3d R = read_tum(path)[0].T_world_body.linear();
  EXPECT_NEAR((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-14);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
}

TEST(TrajectoryIo, MalformedLinesNameFileAndLine) {
  struct Case {
    std::string text;
    int line;
    std::string what;
  };
  const std::string ok = "1.0 0 0 0 0 0 0 1\n";
  const std::vector<Case> cases = {
      {"# header comment\n" + ok + "2.0 0 0 0 0 0 1\n", 3, "expected 8 columns"},
      {ok + "2.0 0 zero 0 0 0 0 1\n", 2, "y is not a number: 'zero'"},
      {ok + "2.0 0 0 nan 0 0 0 1\n", 2, "z is not finite"},
      {ok + "2.0 inf 0 0 0 0 0 1\n", 2, "x is not finite"},
      {ok + "abc 0 0 0 0 0 0 1\n", 2, "timestamp t is not a number"},
      {ok + "2.0 0 0 0 0 0 0 1.1\n", 2, "has norm 1.100000"},
      {ok + "2.0 0 0 0 0 0 0 0\n", 2, "has norm 0.000000"},
      {ok + "\n" + ok, 3, "duplicate timestamp 1.000000000 s"},
      {ok + "0.999999999 0 0 0 0 0 0 1\n", 2, "is not after the previous pose's 1.000000000 s"},
      {ok + "0.5 0 0 0 0 0 0 1\n", 2, "stamps must strictly increase"},
  };
  for (std::size_t k = 0; k < cases.size(); ++k) {
    SCOPED_TRACE(cases[k].text);
    const auto path = write_text("bad" + std::to_string(k) + ".tum", cases[k].text);
    expect_input_error([&] { read_tum(path); }, path, cases[k].line, cases[k].what);
    expect_input_error([&] { read_trajectory(path); }, path, cases[k].line, cases[k].what);
  }
}

TEST(TrajectoryIo, MalformedMcdCsvNamesFileAndLine) {
  const std::string header = "num,t,x,y,z,qx,qy,qz,qw\n";
  const auto short_row = write_text("short.csv", header + "0,1.0,0,0,0,0,0,0,1\n1,2.0,0,0,0\n");
  expect_input_error([&] { read_mcd_csv(short_row); }, short_row, 3, "expected 9 columns");
  const auto empty_field = write_text("empty.csv", header + "0,1.0,0,,0,0,0,0,1\n");
  expect_input_error([&] { read_mcd_csv(empty_field); }, empty_field, 2, "y is not a number: ''");
  const auto bad_header = write_text("hdr.csv", "num,t,x,y,z,qw,qx,qy,qz\n0,1.0,0,0,0,1,0,0,0\n");
  expect_input_error([&] { read_mcd_csv(bad_header); }, bad_header, 1, "unexpected header");
  const auto late_header = write_text("late.csv", "0,1.0,0,0,0,0,0,0,1\n" + header);
  expect_input_error([&] { read_trajectory(late_header); }, late_header, 2,
                     "num is not a number: 'num'");
}

TEST(TrajectoryIo, MissingOrEmptyFileNamesThePath) {
  const auto missing = temp_path("does_not_exist.tum");
  try {
    read_trajectory(missing);
    ADD_FAILURE() << "no InputError";
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot open trajectory file '" + missing.string() + "'"));
  }
  const auto empty = write_text("empty.tum", "# only a comment\n\n");
  try {
    read_tum(empty);
    ADD_FAILURE() << "no InputError";
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("'" + empty.string() + "' contains no poses"));
  }
}

TEST(TrajectoryIo, BinaryFileOrDirectoryIsRefusedByName) {
  // 100 kB without a newline (a binary file, /dev/zero): refused at the first 64 KiB, not read
  // whole; the last line of a file may lack its newline.
  const auto binary = write_text("zeros.tum", "1.0 0 0 0 0 0 0 1\n" + std::string(100'000, '\0'));
  expect_input_error([&] { read_trajectory(binary); }, binary, 2,
                     "line longer than 65536 bytes: not a trajectory file");
  EXPECT_EQ(read_tum(write_text("last.tum", "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1")).size(), 2u);
  const auto dir = temp_path("a_directory");
  std::filesystem::create_directories(dir);
  try {
    read_trajectory(dir);
    ADD_FAILURE() << "no InputError";
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("'" + dir.string() + "' is a directory"));
  }
}

}  // namespace
}  // namespace qlio::dataset
