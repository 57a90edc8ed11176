// FingerprintedSource: the same data gives the same fingerprint by either path (a sim sequence or
// the bag written from it), other data another one, and the replay is unchanged by the read-ahead.

#include "dataset/replay_fingerprint.hpp"

#include <gtest/gtest.h>

#include <limits>
#include <memory>
#include <set>
#include <string>
#include <variant>
#include <vector>

#include "bag_test_util.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/profile.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::dataset {
namespace {

using common::ImuSample;
using common::LidarScan;
using common::SensorEvent;

std::unique_ptr<SimSource> sim(const std::string& profile_name, const std::string& sequence,
                               double duration_s = 0.5, uint64_t seed = 0) {
  SimConfig config = sim_config_for(load_dataset_profile(profile_name), sequence);
  config.duration_s = duration_s;
  config.seed = seed;
  return std::make_unique<SimSource>(config);
}

uint64_t fingerprint_of(std::unique_ptr<common::SensorSource> source) {
  return FingerprintedSource(std::move(source)).fingerprint();
}

/// A source of given events, to feed hand-made data; counts the events read from it.
class EventList final : public common::SensorSource {
 public:
  explicit EventList(std::vector<SensorEvent> events) : events_(std::move(events)) {}
  std::optional<SensorEvent> next() override {
    if (next_ == events_.size()) return std::nullopt;
    return events_[next_++];
  }
  std::string describe() const override { return "events"; }
  std::size_t read() const { return next_; }

 private:
  std::vector<SensorEvent> events_;
  std::size_t next_ = 0;
};

std::vector<SensorEvent> imu_run(int samples, int64_t start_ns = 1'000'000'000) {
  std::vector<SensorEvent> events;
  for (int i = 0; i < samples; ++i) {
    ImuSample imu;
    imu.stamp = common::Stamp{start_ns + i * 2'500'000};
    imu.acc_mps2 = Eigen::Vector3d(0.1 * i, -0.2, 9.81);
    imu.gyro_radps = Eigen::Vector3d(0.01, 0.002 * i, -0.03);
    events.push_back(imu);
  }
  return events;
}

TEST(ReplayFingerprint, EverySimSequenceAndSeedHasItsOwnAndARerunTheSame) {
  for (const std::string profile : {"mcd-ouster", "mcd-livox"}) {
    std::set<uint64_t> seen;
    for (const std::string& sequence : sequence_names()) {
      const uint64_t f = fingerprint_of(sim(profile, sequence));
      EXPECT_NE(f, 0u) << profile << " " << sequence;
      EXPECT_EQ(fingerprint_of(sim(profile, sequence)), f) << profile << " " << sequence;
      EXPECT_TRUE(seen.insert(f).second) << profile << " " << sequence << " repeats a fingerprint";
    }
    // Another noise realization of one sequence is other data.
    EXPECT_NE(fingerprint_of(sim(profile, "day02", 0.5, 7)), fingerprint_of(sim(profile, "day02")));
    // The length replayed is not part of the data's identity.
    EXPECT_EQ(fingerprint_of(sim(profile, "day02", 2.0)), fingerprint_of(sim(profile, "day02")));
  }
}

TEST(ReplayFingerprint, TheReplayIsUnchangedByTheReadAhead) {
  FingerprintedSource wrapped(sim("mcd-livox", "day10", 0.35));
  auto plain = sim("mcd-livox", "day10", 0.35);
  std::size_t events = 0, scans = 0;
  while (auto want = plain->next()) {
    auto got = wrapped.next();
    ASSERT_TRUE(got) << "event " << events;
    ASSERT_EQ(got->index(), want->index()) << "event " << events;
    EXPECT_EQ(common::available_at(*got), common::available_at(*want)) << "event " << events;
    if (const auto* scan = std::get_if<LidarScan>(&*want)) {
      EXPECT_EQ(std::get<LidarScan>(*got).points, scan->points) << "event " << events;
      ++scans;
    } else {
      const auto& g = std::get<ImuSample>(*got);
      const auto& w = std::get<ImuSample>(*want);
      EXPECT_EQ(g.acc_mps2, w.acc_mps2) << "event " << events;
      EXPECT_EQ(g.gyro_radps, w.gyro_radps) << "event " << events;
    }
    ++events;
  }
  EXPECT_FALSE(wrapped.next());
  EXPECT_GE(scans, 3u);
  EXPECT_GT(events, 16u + scans) << "more than the read-ahead";
}

TEST(ReplayFingerprint, TheBagOfASequenceMatchesTheSequence) {
  const DatasetProfile profile = load_dataset_profile("mcd-ouster");
  bag_test::TempDir dir;
  {
    BagWriter writer(dir.file("night04.bag"), profile);
    auto source = sim("mcd-ouster", "night04", 0.25);
    while (auto event = source->next()) std::visit([&](const auto& e) { writer.write(e); }, *event);
    writer.close();
  }
  FingerprintedSource bag(std::make_unique<BagSource>(
      std::vector<std::filesystem::path>{dir.file("night04.bag")}, profile));
  EXPECT_EQ(bag.fingerprint(), fingerprint_of(sim("mcd-ouster", "night04")))
      << "through the ROS messages' f64";
  EXPECT_NE(bag.fingerprint(), fingerprint_of(sim("mcd-ouster", "day01")));
}

TEST(ReplayFingerprint, CoversStampsExactlyAndReadingsToAMillionth) {
  const uint64_t f = fingerprint_of(std::make_unique<EventList>(imu_run(20)));
  EXPECT_NE(f, 0u);
  auto shifted = imu_run(20, 1'000'000'001);
  EXPECT_NE(fingerprint_of(std::make_unique<EventList>(shifted)), f) << "1 ns later";
  auto nudged = imu_run(20);
  std::get<ImuSample>(nudged[3]).acc_mps2.x() += 1e-9;  // another libm's last bits
  std::get<ImuSample>(nudged[4]).gyro_radps.z() -= 1e-9;
  EXPECT_EQ(fingerprint_of(std::make_unique<EventList>(nudged)), f);
  auto changed = imu_run(20);
  std::get<ImuSample>(changed[15]).gyro_radps.y() += 2e-6;  // the 16th sample: still covered
  EXPECT_NE(fingerprint_of(std::make_unique<EventList>(changed)), f);
  auto odd = imu_run(20);  // values no int64 of millionths holds count by their bits
  std::get<ImuSample>(odd[2]).acc_mps2.x() = std::numeric_limits<double>::quiet_NaN();
  std::get<ImuSample>(odd[3]).gyro_radps.y() = 1e300;
  const uint64_t f_odd = fingerprint_of(std::make_unique<EventList>(odd));
  EXPECT_EQ(fingerprint_of(std::make_unique<EventList>(odd)), f_odd);
  EXPECT_NE(f_odd, f);
  std::get<ImuSample>(odd[3]).gyro_radps.y() = -1e300;
  EXPECT_NE(fingerprint_of(std::make_unique<EventList>(odd)), f_odd);
  auto beyond = imu_run(20);
  std::get<ImuSample>(beyond[16]).gyro_radps.y() += 1.0;  // the 17th: not covered
  EXPECT_EQ(fingerprint_of(std::make_unique<EventList>(beyond)), f);
}

TEST(ReplayFingerprint, NoImuWithinTheReadLimitIsZeroAndTheReadStopsThere) {
  std::vector<SensorEvent> events;
  for (int64_t i = 0; i < 30; ++i) {  // 3 s of scans, then IMU samples
    LidarScan scan;
    scan.start = common::Stamp{1'000'000'000 + i * 100'000'000};
    scan.end = scan.start.plus_ns(100'000'000);
    events.push_back(scan);
  }
  for (auto& imu : imu_run(20, 4'200'000'000)) events.push_back(imu);
  auto list = std::make_unique<EventList>(events);
  const EventList& inner = *list;
  FingerprintedSource source(std::move(list));
  EXPECT_EQ(source.fingerprint(), 0u);
  // Scans end at 1.1 .. 4.0 s: the 12th (2.2 s) is the first more than 1 s after the first.
  EXPECT_EQ(inner.read(), 12u) << "the read-ahead stops at the limit";
  std::size_t n = 0;
  while (source.next()) ++n;
  EXPECT_EQ(n, events.size()) << "every event still replayed";

  FingerprintedSource short_source(std::make_unique<EventList>(imu_run(5)));
  EXPECT_NE(short_source.fingerprint(), 0u) << "a source shorter than 16 samples has one too";
  n = 0;
  while (short_source.next()) ++n;
  EXPECT_EQ(n, 5u);
}

}  // namespace
}  // namespace qlio::dataset
