#include "pipeline/lio_profile.hpp"

#include <limits>
#include <stdexcept>

#include "dataset/yaml_section.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::pipeline {
namespace {

using dataset::YamlSection;

constexpr double kInf = std::numeric_limits<double>::infinity();

/// Calls read(key, node) for each present key of an optional section, rejecting unknown keys.
template <typename Reader>
void read_section(const YAML::Node& root, std::string_view source, const std::string& name,
                  const std::set<std::string>& keys, Reader read) {
  const YAML::Node node = root[name];
  if (!node) return;
  const YamlSection section(std::string(source), name);
  if (!node.IsMap()) section.fail_section("expected a map of settings");
  section.reject_unknown_keys("", node, keys);
  for (const auto& key : keys) {
    if (node[key]) read(section, key, node[key]);
  }
}

int positive_int(const YamlSection& s, std::string_view key, const YAML::Node& node, int max) {
  const auto value = s.scalar<int>(key, node);
  if (value < 1 || value > max) s.fail(key, fmt::format("must be in [1, {}] (got {})", max, value));
  return value;
}

void read_imu(const YAML::Node& root, std::string_view source, CentralConfig& c) {
  auto& noise = c.estimator.noise;
  auto& init = c.estimator.init;
  read_section(root, source, "imu",
               {"acc_cov", "gyr_cov", "b_acc_cov", "b_gyr_cov", "init_samples", "gravity_mps2",
                "init_max_gyro_radps", "init_max_acc_deviation_mps2", "init_velocity_cov"},
               [&](const YamlSection& s, const std::string& key, const YAML::Node& n) {
                 if (key == "acc_cov") noise.acc_cov = s.number_in(key, n, 0.0, kInf);
                 if (key == "gyr_cov") noise.gyr_cov = s.number_in(key, n, 0.0, kInf);
                 if (key == "b_acc_cov") noise.b_acc_cov = s.number_in(key, n, 0.0, kInf);
                 if (key == "b_gyr_cov") noise.b_gyr_cov = s.number_in(key, n, 0.0, kInf);
                 if (key == "init_samples") init.min_samples = positive_int(s, key, n, 100000);
                 if (key == "gravity_mps2") init.gravity_norm_mps2 = s.number_in(key, n, 1.0, 20.0);
                 if (key == "init_max_gyro_radps") {
                   init.max_gyro_norm_radps = s.number_in(key, n, 0.0, 100.0);
                 }
                 if (key == "init_velocity_cov") init.p0_velocity = s.number_in(key, n, 1e-12, 1e3);
                 if (key == "init_max_acc_deviation_mps2") {
                   init.max_acc_deviation_mps2 = s.number_in(key, n, 0.0, 100.0);
                 }
               });
}

void read_preprocess(const YAML::Node& root, std::string_view source, CentralConfig& c) {
  auto& pre = c.preprocess;
  read_section(root, source, "preprocess", {"blind_m", "det_range_m", "point_filter_num"},
               [&](const YamlSection& s, const std::string& key, const YAML::Node& n) {
                 if (key == "blind_m") pre.blind_m = s.number_in(key, n, 0.0, 1e3);
                 if (key == "det_range_m") pre.max_range_m = s.number_in(key, n, 0.1, 1e4);
                 if (key == "point_filter_num")
                   pre.point_filter_num = positive_int(s, key, n, 1000);
               });
  if (pre.max_range_m <= pre.blind_m) {
    YamlSection(std::string(source), "preprocess").fail("det_range_m", "must exceed blind_m");
  }
}

constexpr std::array<std::pair<std::string_view, coprocessor::MapNeighborhood>, 3> kNeighborhoods{{
    {"nearby7", coprocessor::MapNeighborhood::kNearby7},
    {"nearby19", coprocessor::MapNeighborhood::kNearby19},
    {"nearby27", coprocessor::MapNeighborhood::kNearby27},
}};

void read_mapping(const YAML::Node& root, std::string_view source, CentralConfig& c) {
  read_section(root, source, "mapping",
               {"scan_voxel_m", "map_voxel_m", "ivox_resolution_m", "ivox_capacity_voxels",
                "ivox_neighborhood", "knn_max_dist2_m2", "plane_threshold_m", "laser_point_cov_m2",
                "threads"},
               [&](const YamlSection& s, const std::string& key, const YAML::Node& n) {
                 if (key == "scan_voxel_m") c.scan_voxel_m = s.number_in(key, n, 0.01, 10.0);
                 if (key == "map_voxel_m") c.map.insert_leaf_m = s.number_in(key, n, 0.01, 10.0);
                 if (key == "ivox_resolution_m") {
                   c.map.resolution_m = s.number_in(key, n, 0.05, 20.0);
                 }
                 if (key == "ivox_capacity_voxels") {
                   c.map.capacity_voxels = positive_int(s, key, n, 100'000'000);
                 }
                 if (key == "ivox_neighborhood") {
                   c.map.neighborhood = s.parse_enum(key, n, kNeighborhoods);
                 }
                 if (key == "knn_max_dist2_m2") {
                   c.association.max_neighbor_dist2_m2 = s.number_in(key, n, 0.0, 1e4);
                 }
                 if (key == "plane_threshold_m") {
                   c.association.plane_threshold_m = s.number_in(key, n, 1e-4, 10.0);
                 }
                 if (key == "laser_point_cov_m2") {
                   c.laser_point_var_m2 = s.number_in(key, n, 1e-12, 1e3);
                 }
                 if (key == "threads") c.association.threads = positive_int(s, key, n, 256);
               });
}

void read_estimator(const YAML::Node& root, std::string_view source, CentralConfig& c) {
  auto& est = c.estimator;
  read_section(root, source, "estimator", {"max_iteration", "convergence_eps", "history_window_s"},
               [&](const YamlSection& s, const std::string& key, const YAML::Node& n) {
                 if (key == "max_iteration") {
                   est.update.max_iterations = positive_int(s, key, n, 100);
                 }
                 if (key == "convergence_eps") {
                   est.update.convergence_eps = s.number_in(key, n, 0.0, 1.0);
                 }
                 if (key == "history_window_s") {
                   est.history_window_s = s.number_in(key, n, 0.1, 3600.0);
                 }
               });
}

/// One key of the `qlio:` section into the profile.
void read_qlio_key(const YamlSection& s, const std::string& key, const YAML::Node& n,
                   LioProfile& profile) {
  auto& q = profile.quantizer;
  auto& rs = profile.resample;
  if (key == "l_p") q.l_p = positive_int(s, key, n, 16);
  if (key == "l_n") q.l_n = positive_int(s, key, n, 8);
  if (key == "l_z") q.l_z = positive_int(s, key, n, 8);
  if (key == "r_max_m") q.r_max_m = s.number_in(key, n, 1.0, 1e4);
  if (key == "r_thr_m") q.r_thr_m = s.number_in(key, n, 1e-4, 10.0);
  if (key == "r_gate_m") q.r_gate_m = s.number_in(key, n, 0.0, 10.0);
  if (key == "rq_mode") {
    q.mode = s.parse_enum(key, n, protocol::kRqModeNames);
  }
  if (key == "dither") q.dither = s.scalar<bool>(key, n);
  if (key == "ds0_m") rs.ds0_m = s.number_in(key, n, 0.0, 100.0);
  if (key == "alpha") rs.alpha = s.number_in(key, n, 0.0, 100.0);
  if (key == "seed") rs.seed = static_cast<uint64_t>(positive_int(s, key, n, 1 << 30));
  if (key == "refine_iterations") {
    profile.refine.iterations = s.scalar<int>(key, n);
    if (profile.refine.iterations < 0 || profile.refine.iterations > 20) {
      s.fail(key, "must be in [0, 20]");
    }
  }
  if (key == "residual_anchor") {
    profile.refine.anchor = s.parse_enum(key, n, coprocessor::kResidualAnchorNames);
  }
  if (key == "max_message_bytes") {
    const int bytes = s.scalar<int>(key, n);
    if (bytes != 0 && (bytes < 64 || bytes > 65535)) {
      s.fail(key, "must be 0 (no cap) or in [64, 65535]");
    }
    profile.budget.max_message_bytes = static_cast<std::size_t>(bytes);
  }
  if (key == "motion_samples") {
    profile.motion_samples = s.scalar<int>(key, n);
    if (profile.motion_samples < 0 ||
        profile.motion_samples > static_cast<int>(protocol::kMaxMotionSamples)) {
      s.fail(key, fmt::format("must be in [0, {}]", protocol::kMaxMotionSamples));
    }
  }
  if (key == "prior_spread") profile.prior_spread = s.scalar<bool>(key, n);
  if (key == "estimator") {
    profile.update_method = s.parse_enum(key, n, host::kQuantizedUpdateMethodNames);
  }
  if (key == "host_point_var_m2") profile.host_point_var_m2 = s.number_in(key, n, 1e-12, 1e3);
  if (key == "host_acc_cov") profile.host_acc_cov = s.number_in(key, n, 1e-12, 1e3);
  if (key == "plane_threshold_m") {
    profile.coprocessor_plane_threshold_m = s.number_in(key, n, 1e-4, 10.0);
  }
}

void read_qlio(const YAML::Node& root, std::string_view source, LioProfile& profile) {
  const std::set<std::string> keys = {"l_p",
                                      "l_n",
                                      "l_z",
                                      "r_max_m",
                                      "r_thr_m",
                                      "r_gate_m",
                                      "rq_mode",
                                      "dither",
                                      "ds0_m",
                                      "alpha",
                                      "seed",
                                      "refine_iterations",
                                      "residual_anchor",
                                      "estimator",
                                      "host_point_var_m2",
                                      "host_acc_cov",
                                      "max_message_bytes",
                                      "motion_samples",
                                      "prior_spread",
                                      "plane_threshold_m"};
  read_section(root, source, "qlio", keys,
               [&](const YamlSection& s, const std::string& key, const YAML::Node& n) {
                 read_qlio_key(s, key, n, profile);
               });
}

}  // namespace

LioProfile parse_lio_profile(std::string_view yaml_text, std::string_view source,
                             std::string_view default_name) {
  LioProfile profile;
  const YAML::Node root = dataset::parse_yaml_document(yaml_text, source);  // parsed once
  profile.dataset = dataset::parse_dataset_profile(root, source, default_name);
  CentralConfig& c = profile.central;
  c.T_body_lidar = profile.dataset.T_body_lidar;
  // A misspelled section would silently leave all of its settings at their defaults.
  YamlSection(std::string(source), "profile")
      .reject_unknown_top_level(root,
                                {"dataset", "imu", "preprocess", "mapping", "estimator", "qlio"});
  try {
    read_imu(root, source, c);
    read_preprocess(root, source, c);
    read_mapping(root, source, c);
    read_estimator(root, source, c);
    read_qlio(root, source, profile);
  } catch (const YAML::Exception& e) {
    throw common::InputError(fmt::format("{}: {}", source, e.what()));
  }
  try {
    protocol::validate(profile.quantizer);  // the fields together (r_gate_m against r_thr_m)
  } catch (const std::invalid_argument& e) {
    throw common::InputError(fmt::format("{}: qlio: {}", source, e.what()));
  }
  return profile;
}

LioProfile load_lio_profile(std::string_view name_or_path) {
  const auto path = dataset::resolve_profile_path(name_or_path);
  return parse_lio_profile(dataset::read_profile_text(path), path.string(), path.stem().string());
}

}  // namespace qlio::pipeline
