#include "dataset/profile.hpp"

#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>
#include <utility>
#include <vector>

#include "common/error.hpp"
#include "common/geometry.hpp"
#include "dataset/yaml_section.hpp"

#ifndef QLIO_DEFAULT_CONFIG_DIR
#error "QLIO_DEFAULT_CONFIG_DIR must be defined by the build (dataset/CMakeLists.txt)"
#endif

namespace qlio::dataset {
namespace {

/// A rotation further than this from its nearest rotation is a typo, not rounding.
constexpr double kMaxRotationDeviation = 1e-3;
constexpr double kMaxScanPeriodS = 1.0;

using common::InputError;

/// Parsing context: the document name, for error messages in the `dataset:` section.
struct Context : YamlSection {
  explicit Context(std::string source) : YamlSection(std::move(source), "dataset") {}
};

Eigen::Matrix3d parse_rotation(const Context& ctx, const YAML::Node& node) {
  constexpr std::string_view kKey = "T_body_lidar.rotation";
  if (!node.IsSequence() || node.size() != 3) ctx.fail(kKey, "expected 3 rows of 3 numbers");
  Eigen::Matrix3d M;
  for (int r = 0; r < 3; ++r) {
    const auto row = ctx.number_list(kKey, node[r], 3);
    for (int c = 0; c < 3; ++c) M(r, c) = row[c];
  }
  const Eigen::Matrix3d R = common::nearest_rotation(M);
  const double deviation = (R - M).cwiseAbs().maxCoeff();
  if (!std::isfinite(deviation) || deviation > kMaxRotationDeviation || M.determinant() <= 0.0) {
    ctx.fail(kKey, fmt::format("not a rotation matrix (max deviation from the nearest rotation "
                               "{:.3g}, determinant {:.6g})",
                               deviation, M.determinant()));
  }
  return R;
}

Eigen::Isometry3d parse_extrinsic(const Context& ctx, const YAML::Node& node) {
  if (!node.IsMap()) ctx.fail("T_body_lidar", "expected a map with rotation and translation_m");
  ctx.reject_unknown_keys("T_body_lidar", node, {"rotation", "translation_m"});
  if (!node["rotation"] || !node["translation_m"]) {
    ctx.fail("T_body_lidar", "needs both rotation and translation_m");
  }
  const auto t = ctx.number_list("T_body_lidar.translation_m", node["translation_m"], 3);
  return common::make_pose(parse_rotation(ctx, node["rotation"]), {t[0], t[1], t[2]});
}

uint32_t positive_count(const Context& ctx, std::string_view key, const YAML::Node& node) {
  const auto value = ctx.scalar<uint32_t>(key, node);
  if (value == 0) ctx.fail(key, "must be positive");
  return value;
}

std::string non_empty(const Context& ctx, std::string_view key, const YAML::Node& node) {
  auto value = ctx.scalar<std::string>(key, node);
  if (value.empty()) ctx.fail(key, "must not be empty");
  return value;
}

constexpr std::array<std::pair<std::string_view, common::LidarKind>, 2> kLidarNames{{
    {"ouster", common::LidarKind::kOuster},
    {"livox", common::LidarKind::kLivox},
}};
constexpr std::array<std::pair<std::string_view, LidarStamp>, 2> kStampNames{{
    {"sweep_end", LidarStamp::kSweepEnd},
    {"sweep_start", LidarStamp::kSweepStart},
}};

const std::set<std::string> kDatasetKeys = {"name",           "lidar",          "lidar_topic",
                                            "imu_topic",      "lidar_frame_id", "imu_frame_id",
                                            "lidar_stamp",    "scan_period_s",  "T_body_lidar",
                                            "ouster_columns", "ouster_rings"};
const std::vector<std::string> kRequiredKeys = {"lidar", "lidar_topic", "imu_topic", "lidar_stamp",
                                                "T_body_lidar"};

void parse_strings(const Context& ctx, const YAML::Node& d, DatasetProfile& p) {
  if (d["name"]) p.name = non_empty(ctx, "name", d["name"]);
  p.lidar_topic = non_empty(ctx, "lidar_topic", d["lidar_topic"]);
  p.imu_topic = non_empty(ctx, "imu_topic", d["imu_topic"]);
  if (d["lidar_frame_id"]) p.lidar_frame_id = non_empty(ctx, "lidar_frame_id", d["lidar_frame_id"]);
  if (d["imu_frame_id"]) p.imu_frame_id = non_empty(ctx, "imu_frame_id", d["imu_frame_id"]);
  if (p.lidar_topic == p.imu_topic) ctx.fail("imu_topic", "must differ from lidar_topic");
}

void parse_sensor(const Context& ctx, const YAML::Node& d, DatasetProfile& p) {
  p.lidar = ctx.parse_enum("lidar", d["lidar"], kLidarNames);
  p.lidar_stamp = ctx.parse_enum("lidar_stamp", d["lidar_stamp"], kStampNames);
  if (d["scan_period_s"]) {
    p.scan_period_s = ctx.scalar<double>("scan_period_s", d["scan_period_s"]);
    if (!(p.scan_period_s > 0.0 && p.scan_period_s <= kMaxScanPeriodS)) {
      ctx.fail("scan_period_s", fmt::format("must be in (0, {}] s", kMaxScanPeriodS));
    }
  }
  for (const char* key : {"ouster_columns", "ouster_rings"}) {
    if (d[key] && p.lidar != common::LidarKind::kOuster) {
      ctx.fail(key, "only applies to lidar: ouster");
    }
  }
  if (d["ouster_columns"])
    p.ouster_columns = positive_count(ctx, "ouster_columns", d["ouster_columns"]);
  if (d["ouster_rings"]) p.ouster_rings = positive_count(ctx, "ouster_rings", d["ouster_rings"]);
  p.T_body_lidar = parse_extrinsic(ctx, d["T_body_lidar"]);
}

DatasetProfile parse_section(const Context& ctx, const YAML::Node& d, std::string_view name) {
  if (!d.IsMap()) ctx.fail_section("expected a map of settings");
  ctx.reject_unknown_keys("", d, kDatasetKeys);
  for (const auto& key : kRequiredKeys) {
    if (!d[key]) ctx.fail(key, "missing (required)");
  }
  DatasetProfile p;
  p.name = std::string(name);
  parse_strings(ctx, d, p);
  parse_sensor(ctx, d, p);
  return p;
}

}  // namespace

std::string_view to_string(LidarStamp stamp) {
  return stamp == LidarStamp::kSweepEnd ? "sweep_end" : "sweep_start";
}

int64_t DatasetProfile::scan_period_ns() const { return std::llround(scan_period_s * 1e9); }

std::filesystem::path dataset_config_dir() {
  const char* env = std::getenv("QLIO_CONFIG_DIR");
  if (env != nullptr && *env != '\0') return env;
  return QLIO_DEFAULT_CONFIG_DIR;
}

DatasetProfile parse_dataset_profile(std::string_view yaml_text, std::string_view source,
                                     std::string_view default_name) {
  return parse_dataset_profile(parse_yaml_document(yaml_text, source), source, default_name);
}

DatasetProfile parse_dataset_profile(const YAML::Node& root, std::string_view source,
                                     std::string_view default_name) {
  const Context ctx{std::string(source)};
  if (!root.IsMap() || !root["dataset"]) {
    throw InputError(fmt::format("{}: no top-level 'dataset:' section", source));
  }
  try {
    return parse_section(ctx, root["dataset"], default_name);
  } catch (const YAML::Exception& e) {
    throw InputError(fmt::format("{}: dataset: {}", source, e.what()));
  }
}

DatasetProfile load_dataset_profile(std::string_view name_or_path) {
  const std::filesystem::path path = resolve_profile_path(name_or_path);
  return parse_dataset_profile(read_profile_text(path), path.string(), path.stem().string());
}

namespace {

void reject_duplicate_keys(const YAML::Node& node, std::string_view source,
                           const std::string& where) {
  if (node.IsSequence()) {
    for (size_t i = 0; i < node.size(); ++i) {
      reject_duplicate_keys(node[i], source, fmt::format("{}[{}]", where, i));
    }
    return;
  }
  if (!node.IsMap()) return;
  std::set<std::string> seen;
  for (const auto& entry : node) {
    const std::string key = entry.first.IsScalar() ? entry.first.Scalar() : "(complex key)";
    const std::string path = where.empty() ? key : where + "." + key;
    if (!seen.insert(key).second) {
      throw InputError(fmt::format("{}: {}: the key is given twice (line {})", source, path,
                                   entry.first.Mark().line + 1));
    }
    reject_duplicate_keys(entry.second, source, path);
  }
}

}  // namespace

YAML::Node parse_yaml_document(std::string_view yaml_text, std::string_view source) {
  YAML::Node root;
  try {
    root = YAML::Load(std::string(yaml_text));
  } catch (const YAML::Exception& e) {
    throw InputError(fmt::format("{}: invalid YAML: {}", source, e.what()));
  }
  reject_duplicate_keys(root, source, "");
  return root;
}

namespace {
bool is_bare_name(std::string_view arg) {
  const std::filesystem::path path{std::string(arg)};
  return arg.find('/') == std::string_view::npos && path.extension() != ".yaml" &&
         path.extension() != ".yml";
}

std::string available_profiles(const std::filesystem::path& dir) {
  std::vector<std::string> names;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator(dir, ec)) {
    if (entry.path().extension() == ".yaml") names.push_back(entry.path().stem().string());
  }
  std::sort(names.begin(), names.end());
  std::string list;
  for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
  return list.empty() ? "none" : list;
}

}  // namespace

std::string read_profile_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(fmt::format("{}: cannot open the profile file", path.string()));
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::filesystem::path resolve_profile_path(std::string_view name_or_path) {
  if (name_or_path.empty()) throw InputError("profile: empty name");
  std::filesystem::path path{std::string(name_or_path)};
  if (is_bare_name(name_or_path)) {
    const auto dir = dataset_config_dir();
    path = dir / (std::string(name_or_path) + ".yaml");
    if (!std::filesystem::is_regular_file(path)) {
      throw InputError(fmt::format("profile '{}': no {} (profiles in {}: {})", name_or_path,
                                   path.string(), dir.string(), available_profiles(dir)));
    }
  } else if (!std::filesystem::is_regular_file(path)) {
    throw InputError(fmt::format("{}: profile file not found", path.string()));
  }
  return path;
}

}  // namespace qlio::dataset
