// Co-processor front end speed on simulated OS1-128 sweeps (day02, exact ranges): voxel
// downsampling, k-NN in the local map, and point-to-plane association at 1 and 2 threads.
#include <benchmark/benchmark.h>

#include <memory>

#include "common/geometry.hpp"
#include "coprocessor/local_map.hpp"
#include "coprocessor/plane_association.hpp"
#include "coprocessor/preprocess.hpp"
#include "coprocessor/undistort.hpp"
#include "coprocessor/voxel_downsample.hpp"
#include "dataset/sim_scene.hpp"
#include "dataset/sim_sensors.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::coprocessor {
namespace {

constexpr double kPeriod_s = 0.1;
constexpr double kLeaf_m = 0.4;

/// A simulated day02 world and OS1-128 sweeps of it, undistorted with the true motion.
class SimWorld {
 public:
  explicit SimWorld(int columns)
      : spec_(dataset::make_sequence_spec("day02")),
        trajectory_(spec_, 30.0),
        scene_(dataset::generate_scene(trajectory_, spec_.seed, {})) {
    dataset::OusterConfig ouster;
    ouster.columns = columns;
    ouster.range_noise_m = 0.0;
    lidar_ = std::make_unique<dataset::OusterSimulator>(scene_, trajectory_,
                                                        Eigen::Isometry3d::Identity(), 1, ouster);
  }

  Eigen::Isometry3d pose(double t_s) const {
    const dataset::KinematicState st = trajectory_.state(t_s);
    return common::make_pose(st.R_world_body, st.p_world_m);
  }

  /// Sweep k preprocessed and undistorted to the LiDAR frame at its end (LiDAR = body here).
  TimedCloud sweep(int64_t k, int point_filter_num = 1) {
    const common::LidarScan scan = lidar_->scan(k, t0_);
    PreprocessConfig config;
    config.point_filter_num = point_filter_num;
    TimedCloud cloud = preprocess(scan, config);
    const double t_end_s = scan.end.sec_since(t0_);
    const Eigen::Isometry3d T_world_end = pose(t_end_s);
    IntraScanMotion motion;
    for (int i = 0; i <= 40; ++i) {
      const double t_rel_s = -kPeriod_s + 0.0025 * i;
      motion.push_back({t_rel_s, T_world_end.inverse() * pose(t_end_s + t_rel_s)});
    }
    undistort(cloud, motion, Eigen::Isometry3d::Identity());
    return cloud;
  }

  Eigen::Isometry3d pose_at_end(int64_t k) const {
    return pose(static_cast<double>(k + 1) * kPeriod_s);
  }

 private:
  dataset::SequenceSpec spec_;
  dataset::SimTrajectory trajectory_;
  dataset::Scene scene_;
  std::unique_ptr<dataset::OusterSimulator> lidar_;
  common::Stamp t0_ = common::Stamp::from_sec(1644822000.0);
};

std::vector<Eigen::Vector3f> to_world(const TimedCloud& cloud, const Eigen::Isometry3d& T) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(cloud.size());
  for (const TimedPoint& p : cloud) out.push_back((T * p.p_lidar.cast<double>()).cast<float>());
  return out;
}

std::vector<Eigen::Vector3f> points_of(const TimedCloud& cloud) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(cloud.size());
  for (const TimedPoint& p : cloud) out.push_back(p.p_lidar);
  return out;
}

/// A map of sweeps 50..59 (downsampled, inserted with the voxel-centre rule) and sweep 60.
struct MapFixture {
  MapFixture() : world(1024) {
    constexpr int64_t kFirst = 50, kQuery = 60;
    for (int64_t k = kFirst; k < kQuery; ++k) {
      const std::vector<Eigen::Vector3f> p_world =
          to_world(voxel_downsample(world.sweep(k), kLeaf_m), world.pose_at_end(k));
      if (k == kFirst)
        map.add_points(p_world);
      else
        map.insert(p_world, {});
    }
    const TimedCloud downsampled = voxel_downsample(world.sweep(kQuery), kLeaf_m);
    scan = points_of(downsampled);
    T_world_lidar = world.pose_at_end(kQuery);
    query_world = to_world(downsampled, T_world_lidar);
  }
  SimWorld world;
  LocalMap map;
  std::vector<Eigen::Vector3f> scan, query_world;
  Eigen::Isometry3d T_world_lidar;
};

MapFixture& map_fixture() {
  static MapFixture fixture;
  return fixture;
}

void BM_VoxelDownsample(benchmark::State& state) {
  // 131k points: the 2048-column sweep's returns (truncated); 33k: every 2nd return at 1024.
  static const TimedCloud cloud_131k = [] {
    SimWorld world(2048);
    TimedCloud c = world.sweep(60);
    c.resize(std::min<size_t>(c.size(), 131072));
    return c;
  }();
  static const TimedCloud cloud_33k = [] {
    SimWorld world(1024);
    TimedCloud c = world.sweep(60, 2);
    c.resize(std::min<size_t>(c.size(), 33000));
    return c;
  }();
  const TimedCloud& cloud = state.range(0) == 131072 ? cloud_131k : cloud_33k;
  size_t voxels = 0;
  for (auto _ : state) {
    const TimedCloud out = voxel_downsample(cloud, kLeaf_m);
    voxels = out.size();
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["points"] = static_cast<double>(cloud.size());
  state.counters["voxels"] = static_cast<double>(voxels);
}
BENCHMARK(BM_VoxelDownsample)->Arg(131072)->Arg(33000)->Unit(benchmark::kMicrosecond);

void BM_LocalMapKnn(benchmark::State& state) {
  MapFixture& f = map_fixture();
  size_t i = 0, found = 0;
  for (auto _ : state) {
    const Neighbors nb = f.map.knn(f.query_world[i], 5);
    found += static_cast<size_t>(nb.count);
    benchmark::DoNotOptimize(nb.dist2_m2.data());
    if (++i == f.query_world.size()) i = 0;
  }
  state.counters["map_points"] = static_cast<double>(f.map.point_count());
  state.counters["map_voxels"] = static_cast<double>(f.map.voxel_count());
  state.counters["map_MB"] = static_cast<double>(f.map.memory_bytes()) / 1e6;
  state.counters["mean_found"] =
      static_cast<double>(found) / static_cast<double>(state.iterations());
}
BENCHMARK(BM_LocalMapKnn)->Unit(benchmark::kNanosecond);

/// knn_batch over the first range(0) queries again and again (so cached after the first pass),
/// per query.
void BM_LocalMapKnnBatchCached(benchmark::State& state) {
  MapFixture& f = map_fixture();
  const auto n = static_cast<size_t>(state.range(0));
  std::vector<Neighbors> out(n);
  for (auto _ : state) {
    f.map.knn_batch(std::span(f.query_world.data(), n), 5, out);
    benchmark::DoNotOptimize(out.data());
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * n));
}
BENCHMARK(BM_LocalMapKnnBatchCached)->Arg(256)->Unit(benchmark::kMicrosecond);

void BM_Associate(benchmark::State& state) {
  MapFixture& f = map_fixture();
  AssociationConfig config;
  config.threads = static_cast<int>(state.range(0));
  PlaneAssociator assoc(config);
  const bool search = state.range(1) != 0;
  assoc.reset(f.scan);
  assoc.associate(f.map, f.T_world_lidar, true);
  size_t matches = 0;
  for (auto _ : state) matches = assoc.associate(f.map, f.T_world_lidar, search).size();
  state.counters["points"] = static_cast<double>(f.scan.size());
  state.counters["matches"] = static_cast<double>(matches);
}
BENCHMARK(BM_Associate)
    ->ArgsProduct({{1, 2}, {1, 0}})
    ->ArgNames({"threads", "search"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

void BM_Undistort(benchmark::State& state) {
  static SimWorld world(1024);
  static const TimedCloud cloud = world.sweep(60);
  IntraScanMotion motion;
  for (int i = 0; i <= 40; ++i) {
    const double t = -kPeriod_s + 0.0025 * i;
    motion.push_back({t, common::make_pose(common::so3_exp(Eigen::Vector3d(0.0, 0.0, 2.0 * t)),
                                           Eigen::Vector3d(5.0 * t, 0.0, 0.0))});
  }
  for (auto _ : state) {
    TimedCloud copy = cloud;
    undistort(copy, motion, Eigen::Isometry3d::Identity());
    benchmark::DoNotOptimize(copy.data());
  }
  state.counters["points"] = static_cast<double>(cloud.size());
}
BENCHMARK(BM_Undistort)->Unit(benchmark::kMicrosecond);

void BM_Preprocess(benchmark::State& state) {
  static const common::LidarScan scan = [] {
    const dataset::SequenceSpec spec = dataset::make_sequence_spec("day02");
    const dataset::SimTrajectory trajectory(spec, 30.0);
    const dataset::Scene scene = dataset::generate_scene(trajectory, spec.seed, {});
    dataset::OusterSimulator lidar(scene, trajectory, Eigen::Isometry3d::Identity(), 1, {});
    return lidar.scan(60, common::Stamp::from_sec(1644822000.0));
  }();
  PreprocessConfig config;
  config.point_filter_num = static_cast<int>(state.range(0));
  size_t kept = 0;
  for (auto _ : state) {
    const TimedCloud cloud = preprocess(scan, config);
    kept = cloud.size();
    benchmark::DoNotOptimize(cloud.data());
  }
  state.counters["points"] = static_cast<double>(scan.points.size());
  state.counters["kept"] = static_cast<double>(kept);
}
BENCHMARK(BM_Preprocess)->Arg(1)->Arg(4)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace qlio::coprocessor

BENCHMARK_MAIN();
