#include "pipeline/lio_profile.hpp"

#include <gtest/gtest.h>

#include <string>

#include "common/error.hpp"

namespace qlio::pipeline {
namespace {

constexpr const char* kDataset = R"(dataset:
  lidar: livox
  lidar_topic: /livox/lidar
  imu_topic: /vn100/imu
  lidar_stamp: sweep_start
  T_body_lidar:
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_m: [0.1, 0.2, 0.3]
)";

TEST(LioProfile, ShippedProfilesCarryThePaperValues) {
  for (const char* name : {"mcd-ouster", "mcd-livox"}) {
    const LioProfile p = load_lio_profile(name);
    const CentralConfig& c = p.central;
    EXPECT_DOUBLE_EQ(c.estimator.noise.acc_cov, 6e-2) << name;
    EXPECT_DOUBLE_EQ(c.estimator.noise.gyr_cov, 5e-3) << name;
    EXPECT_DOUBLE_EQ(c.estimator.noise.b_acc_cov, 8e-5) << name;
    EXPECT_DOUBLE_EQ(c.estimator.noise.b_gyr_cov, 3e-6) << name;
    EXPECT_DOUBLE_EQ(c.preprocess.blind_m, 0.5) << name;
    EXPECT_EQ(c.estimator.update.max_iterations, 3) << name;
    EXPECT_TRUE(c.T_body_lidar.isApprox(p.dataset.T_body_lidar)) << name;
  }
  const LioProfile os = load_lio_profile("mcd-ouster");
  EXPECT_DOUBLE_EQ(os.central.preprocess.max_range_m, 150.0);
  EXPECT_DOUBLE_EQ(os.central.scan_voxel_m, 0.4);
  EXPECT_DOUBLE_EQ(os.central.map.insert_leaf_m, 0.4);
  const LioProfile mid = load_lio_profile("mcd-livox");
  EXPECT_DOUBLE_EQ(mid.central.preprocess.max_range_m, 100.0);
  EXPECT_DOUBLE_EQ(mid.central.scan_voxel_m, 0.2);
  EXPECT_DOUBLE_EQ(mid.central.map.insert_leaf_m, 0.2);
}

TEST(LioProfile, AbsentSectionsKeepDefaults) {
  const LioProfile p = parse_lio_profile(kDataset, "inline", "x");
  const CentralConfig defaults;
  EXPECT_EQ(p.central.estimator.init.p0_velocity, 1.0) << "FAST-LIO2's initial covariance";
  EXPECT_EQ(p.refine.iterations, 0) << "the paper's single association unless asked";
  EXPECT_EQ(p.host_point_var_m2, 0.0);
  EXPECT_EQ(p.host_acc_cov, 0.0) << "unset: the central imu.acc_cov";
  EXPECT_FALSE(p.quantizer.dither) << "the paper codes without dither";
  EXPECT_EQ(p.coprocessor_plane_threshold_m, 0.0) << "unset: the central mapping's";
  EXPECT_FALSE(p.prior_spread) << "the paper sends no covariance unless asked";
  EXPECT_EQ(p.refine.anchor, coprocessor::ResidualAnchor::kPrior);
  EXPECT_EQ(p.update_method, host::QuantizedUpdateMethod::kQmap) << "the paper's batch pass";
  EXPECT_EQ(p.central.scan_voxel_m, defaults.scan_voxel_m);
  EXPECT_EQ(p.central.association.threads, 1);
  EXPECT_TRUE(p.central.T_body_lidar.translation().isApprox(Eigen::Vector3d(0.1, 0.2, 0.3)));
}

TEST(LioProfile, SettingsAreRead) {
  const std::string text = std::string(kDataset) + R"(
imu:
  init_velocity_cov: 1.0e-4
mapping:
  ivox_neighborhood: nearby19
  threads: 2
  scan_voxel_m: 0.3
estimator:
  max_iteration: 4
qlio:
  refine_iterations: 2
  residual_anchor: refined
  estimator: qmap-seq
  host_point_var_m2: 0.0005
  host_acc_cov: 0.02
  r_thr_m: 0.03
  r_gate_m: 0.12
  dither: true
  prior_spread: true
  plane_threshold_m: 0.05
)";
  const LioProfile p = parse_lio_profile(text, "inline", "x");
  EXPECT_DOUBLE_EQ(p.central.estimator.init.p0_velocity, 1e-4);
  EXPECT_EQ(p.refine.iterations, 2);
  EXPECT_EQ(p.refine.anchor, coprocessor::ResidualAnchor::kRefined);
  EXPECT_DOUBLE_EQ(p.host_point_var_m2, 5e-4);
  EXPECT_DOUBLE_EQ(p.host_acc_cov, 0.02);
  EXPECT_EQ(p.update_method, host::QuantizedUpdateMethod::kQmapSequential);
  EXPECT_DOUBLE_EQ(p.quantizer.r_thr_m, 0.03);
  EXPECT_DOUBLE_EQ(p.quantizer.r_gate_m, 0.12);
  EXPECT_TRUE(p.quantizer.dither);
  EXPECT_TRUE(p.prior_spread);
  EXPECT_DOUBLE_EQ(p.coprocessor_plane_threshold_m, 0.05);
  EXPECT_DOUBLE_EQ(p.central.association.plane_threshold_m, 0.1) << "central keeps its own";
  EXPECT_EQ(p.central.map.neighborhood, coprocessor::MapNeighborhood::kNearby19);
  EXPECT_EQ(p.central.association.threads, 2);
  EXPECT_DOUBLE_EQ(p.central.scan_voxel_m, 0.3);
  EXPECT_EQ(p.central.estimator.update.max_iterations, 4);
}

void expect_error(const std::string& extra, const std::string& needle) {
  try {
    parse_lio_profile(std::string(kDataset) + extra, "bad.yaml", "bad");
    ADD_FAILURE() << "accepted: " << extra;
  } catch (const common::InputError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(LioProfile, BadValuesAreNamedErrors) {
  expect_error("imu:\n  acc_cov: lots\n", "bad.yaml: imu.acc_cov: cannot read 'lots'");
  expect_error("imu:\n  acc_cov: -1\n", "imu.acc_cov: must be in");
  expect_error("imu:\n  acc_covv: 1\n", "imu.acc_covv: unknown key");
  expect_error("imu:\n  init_velocity_cov: 0\n", "imu.init_velocity_cov: must be in");
  expect_error("mapping:\n  ivox_neighborhood: 7\n",
               "mapping.ivox_neighborhood: unknown value '7'");
  expect_error("mapping:\n  threads: 0\n", "mapping.threads: must be in [1, 256]");
  expect_error("preprocess:\n  blind_m: 5\n  det_range_m: 2\n", "det_range_m: must exceed blind_m");
  expect_error("estimator: 3\n", "estimator: expected a map");
  expect_error("qlio:\n  refine_iterations: 21\n", "qlio.refine_iterations: must be in [0, 20]");
  expect_error("qlio:\n  refine_iterations: 1.5\n", "qlio.refine_iterations: cannot read");
  expect_error("qlio:\n  prior_spread: 1\n", "qlio.prior_spread: cannot read '1' as true or false");
  expect_error("qlio:\n  residual_anchor: posterior\n",
               "qlio.residual_anchor: unknown value 'posterior'");
  expect_error("qlio:\n  estimator: gaussian\n",
               "qlio.estimator: unknown value 'gaussian' (valid: qmap, qmap-seq, midpoint)");
  expect_error("qlio:\n  host_point_var_m2: 0\n", "qlio.host_point_var_m2: must be in");
  expect_error("qlio:\n  host_acc_cov: -0.01\n", "qlio.host_acc_cov: must be in");
  expect_error("qlio:\n  dither: yes please\n", "qlio.dither: cannot read");
  expect_error("qlio:\n  dither: true\n  rq_mode: residual\n",
               "qlio: QuantizerParams.dither needs mode kNormal");
  expect_error("qlio:\n  plane_threshold_m: 0\n", "qlio.plane_threshold_m: must be in");
  expect_error("mapping:\n  plane_threshold_m: 0\n",
               "mapping.plane_threshold_m: must be in [0.0001, 10] (got 0)");
  expect_error("qlo:\n  l_z: 2\n",
               "bad.yaml: unknown top-level section 'qlo' (valid: dataset, estimator, imu, "
               "mapping, preprocess, qlio)");
  expect_error("qlio:\n  l_z: 2\n  l_z: 7\n", "bad.yaml: qlio.l_z: the key is given twice (line");
  expect_error("qlio:\n  r_thr_m: 0.05\n  r_gate_m: 0.04\n",
               "bad.yaml: qlio: QuantizerParams.r_gate_m = 0.040000 must be 0");
}

}  // namespace
}  // namespace qlio::pipeline
