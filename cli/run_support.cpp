#include "cli/run_support.hpp"

#include <fmt/format.h>
#include <sys/resource.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iostream>

#include "common/error.hpp"
#include "common/steady_clock.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/limited_source.hpp"
#include "dataset/metrics.hpp"
#include "dataset/trajectory_io.hpp"
#include "protocol/codec.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"

namespace qlio::cli {

Input open_input(const RunOptions& o, const pipeline::LioProfile& profile) {
  const auto colon = o.source.find(':');
  const std::string kind = o.source.substr(0, colon);
  const std::string arg = colon == std::string::npos ? "" : o.source.substr(colon + 1);
  if (colon == std::string::npos || arg.empty() || (kind != "sim" && kind != "bag")) {
    throw common::InputError(
        fmt::format("--source '{}': expected sim:SEQUENCE (one of {}) or bag:PATH[,PATH...]",
                    o.source, fmt::join(dataset::sequence_names(), ", ")));
  }
  Input input;
  if (kind == "sim") {
    const auto names = dataset::sequence_names();
    if (std::find(names.begin(), names.end(), arg) == names.end()) {
      throw common::InputError(fmt::format("--source sim:{}: unknown sequence (valid: {})", arg,
                                           fmt::join(names, ", ")));
    }
    dataset::SimConfig c = dataset::sim_config_for(profile.dataset, arg);
    c.seed = o.seed;
    c.noise_seed = o.noise_seed;
    c.duration_s = o.duration_s;
    if (o.columns > 0) c.ouster.columns = o.columns;
    c.noise = o.noise;
    auto sim = std::make_unique<dataset::SimSource>(c);
    input.sim = sim.get();
    input.duration_s = o.duration_s;
    input.source = std::move(sim);
  } else {
    std::vector<std::filesystem::path> paths;
    size_t begin = 0;
    while (begin <= arg.size()) {
      const size_t end = std::min(arg.find(',', begin), arg.size());
      if (end > begin) paths.emplace_back(arg.substr(begin, end - begin));
      begin = end + 1;
    }
    input.source = std::make_unique<dataset::BagSource>(paths, profile.dataset);
    if (o.limit_s > 0) {
      input.source = std::make_unique<dataset::LimitedSource>(std::move(input.source), o.limit_s);
      input.duration_s = o.limit_s;
    }
  }
  input.description = input.source->describe();
  return input;
}

bool diverged(const host::NavState& x) {
  constexpr double kMaxSpeed_mps = 100.0;
  return !x.p_world_m.allFinite() || !x.R_world_body.allFinite() ||
         !(x.v_world_mps.norm() < kMaxSpeed_mps);
}

double percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const double pos = q * static_cast<double>(values.size() - 1);
  const auto lo = static_cast<size_t>(std::floor(pos));
  const auto hi = std::min(lo + 1, values.size() - 1);
  return values[lo] + (pos - static_cast<double>(lo)) * (values[hi] - values[lo]);
}

void Progress::update(double data_s, int64_t scans) {
  const auto now = Clock::now();
  if (quiet_ || now - last_ < std::chrono::seconds(2)) return;
  last_ = now;
  if (total_s_ > 0) {
    std::cerr << fmt::format("qlio run: {:.1f}/{:.1f} s of data, {} scans ({:.0f}%)\n", data_s,
                             total_s_, scans, 100.0 * data_s / total_s_);
  } else {
    std::cerr << fmt::format("qlio run: {:.1f} s of data, {} scans\n", data_s, scans);
  }
}

nlohmann::json distribution_json(const std::vector<double>& values_ms) {
  return {
      {"median_ms", percentile(values_ms, 0.5)},
      {"p99_ms", percentile(values_ms, 0.99)},
      {"max_ms", values_ms.empty() ? 0.0 : *std::max_element(values_ms.begin(), values_ms.end())}};
}

std::optional<common::Trajectory> load_ground_truth(const RunOptions& o, const Input& input) {
  if (input.sim) return input.sim->ground_truth_at_scans();
  if (!o.gt_path.empty()) return dataset::read_trajectory(o.gt_path);
  return std::nullopt;
}

nlohmann::json accuracy_json(const common::Trajectory& gt, const common::Trajectory& est) {
  dataset::MetricsConfig config;
  const auto m = dataset::evaluate_trajectory(gt, est, config);
  nlohmann::json j = {{"poses_matched", m.poses_matched},
                      {"path_length_m", m.path_length_m},
                      {"ate_trans_rmse_m", m.ate_trans_m.rmse},
                      {"ate_trans_max_m", m.ate_trans_m.max},
                      {"ate_trans_percent_of_path",
                       m.path_length_m > 0 ? 100.0 * m.ate_trans_m.rmse / m.path_length_m : 0.0},
                      {"ate_rot_rmse_deg", m.ate_rot_deg.rmse},
                      {"ate_rot_max_deg", m.ate_rot_deg.max},
                      {"rpe_trans_rmse_m", m.rpe_trans_m.rmse},
                      {"rpe_rot_rmse_deg", m.rpe_rot_deg.rmse},
                      {"rpe_delta_m", m.rpe_delta},
                      {"alignment_spread_m", m.alignment_spread_m}};
  if (const std::string w = dataset::alignment_warning(m); !w.empty()) j["warning"] = w;
  return j;
}

nlohmann::json final_state_json(const host::NavState& x) {
  auto vec = [](const Eigen::Vector3d& v) { return std::vector<double>{v.x(), v.y(), v.z()}; };
  return {{"gravity_norm_mps2", x.gravity_mps2.norm()},
          {"bias_gyro_radps", vec(x.bias_gyro_radps)},
          {"bias_acc_mps2", vec(x.bias_acc_mps2)},
          {"speed_mps", x.v_world_mps.norm()}};
}

long peak_rss_kib() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss;
}

std::ofstream open_output(const std::filesystem::path& path) {
  std::ofstream stream(path);
  if (!stream) throw common::InputError(fmt::format("cannot write {}", path.string()));
  return stream;
}

void apply_impairments(sim_link::LinkConfig& link, const RunOptions& o) {
  try {
    link.impairments = sim_link::parse_impairment_spec(o.impair);
    link.can_background = sim_link::parse_can_background_spec(o.background);
    sim_link::validate(link);
    if (link.kind == sim_link::LinkKind::kCan || link.kind == sim_link::LinkKind::kCanFd) {
      sim_link::validate(sim_link::can_bus_config(link));
    }
  } catch (const std::invalid_argument& e) {
    throw common::InputError(fmt::format("--impair/--background: {}", e.what()));
  }
}

namespace {

/// Link time of one scan's cycle, whose messages follow one another: POSE_REQUEST, POSE_RESPONSE
/// (with the configured motion samples and prior spread), MEASUREMENTS at the cap, STATE_UPDATE.
/// Sizes from the encoder, times from the link's bit-time model.
double cycle_link_s(const pipeline::LinkedRunConfig& c) {
  const auto delivery_s = [&](std::size_t bytes) {
    return sim_link::message_timing(c.link, bytes).delivery_s;
  };
  const auto encoded_bytes = [&](protocol::Body body) {
    return protocol::encode(protocol::make_message(std::move(body), 0, 1), c.quantizer).size();
  };
  protocol::PoseResponse response;  // a sweep of 100 ms, the samples inside it
  response.t_prev = common::Stamp::from_ns(0);
  response.t_k = common::Stamp::from_ns(100'000'000);
  for (int i = c.motion_samples; i > 0; --i) {
    response.motion.push_back({.before_us = static_cast<uint32_t>(1000 * i)});
  }
  if (c.prior_spread) response.prior_pose_sqrt_cov = protocol::Matrix6f::Identity();
  return delivery_s(encoded_bytes(protocol::PoseRequest{})) + delivery_s(encoded_bytes(response)) +
         delivery_s(static_cast<std::size_t>(c.budget.max_message_bytes)) +
         delivery_s(encoded_bytes(protocol::StateUpdate{}));
}

}  // namespace

std::string scan_cycle_warning(const pipeline::LinkedRunConfig& c, std::string_view link_spec,
                               double scan_period_s) {
  if (c.mode != pipeline::RunMode::kQlio || c.budget.max_message_bytes <= 0 ||
      c.link.kind == sim_link::LinkKind::kIdeal) {
    return {};
  }
  const double link_s = cycle_link_s(c);
  if (link_s <= kCycleLinkShareWarned * scan_period_s) return {};
  return fmt::format(
      "warning: one scan's messages, MEASUREMENTS at the cap of {} B, take {:.0f} ms on {}, "
      "{:.0f}% of the {:.0f} ms scan period: with both ends' compute the cycle may not fit, and "
      "scans then queue and time out. A copy of the profile with a smaller "
      "qlio.max_message_bytes fits (docs/daemons.md)",
      c.budget.max_message_bytes, 1e3 * link_s, link_spec, 100.0 * link_s / scan_period_s,
      1e3 * scan_period_s);
}

nlohmann::json read_json_file(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw common::InputError(fmt::format("missing {}", path.string()));
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw common::InputError(fmt::format("{}: {}", path.string(), e.what()));
  }
}

sim_link::LinkConfig parse_link_option(std::string_view option, std::string_view spec) {
  try {
    sim_link::LinkConfig link = sim_link::parse_link_spec(spec);
    sim_link::validate(link);
    return link;
  } catch (const std::invalid_argument& e) {
    throw common::InputError(fmt::format("{}: {}", option, e.what()));
  }
}

double wall_seconds() { return common::steady_now_s(); }

void add_accuracy(nlohmann::json& summary, const std::optional<common::Trajectory>& gt,
                  const Input& input, const common::Trajectory& estimate,
                  const std::filesystem::path& out) {
  if (!gt) return;
  if (input.sim) dataset::write_tum(out / "groundtruth.tum", *gt);
  try {
    if (estimate.size() >= dataset::min_matched_poses(dataset::Alignment::kSe3)) {
      summary["accuracy"] = accuracy_json(*gt, estimate);
    }
  } catch (const common::InputError& e) {
    summary["accuracy_error"] = e.what();
  }
}

void print_accuracy(const nlohmann::json& j) {
  if (!j.contains("accuracy")) return;
  const auto& a = j["accuracy"];
  if (const std::string w = a.value("warning", std::string()); !w.empty()) {
    std::cerr << "qlio run: warning: " << w << "\n";
  }
  std::cout << fmt::format(
      "  ATE            {:.3f} m ({:.3f}% of {:.1f} m), {:.3f} deg  [RPE {:.3f} m / {:.3f} deg "
      "per {} m]\n",
      a["ate_trans_rmse_m"].get<double>(), a["ate_trans_percent_of_path"].get<double>(),
      a["path_length_m"].get<double>(), a["ate_rot_rmse_deg"].get<double>(),
      a["rpe_trans_rmse_m"].get<double>(), a["rpe_rot_rmse_deg"].get<double>(),
      a["rpe_delta_m"].get<double>());
}

}  // namespace qlio::cli
