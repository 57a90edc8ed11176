#include "dataset/metrics.hpp"

#include <fmt/format.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numbers>
#include <numeric>
#include <utility>

#include "common/error.hpp"

namespace qlio::dataset {
namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr std::size_t kMinPosesForAlignment = 3;  // Umeyama needs 3 non-collinear points
constexpr double kMinSim3Scale = 1e-12;           // below: degenerate (collapsed) sim3 alignment
constexpr double kDeltaRelRounding = 1e-9;        // "at least delta" forgives this much rounding
constexpr double kMaxAssociationTimeS = 1e8;      // bound on |offset| and max diff [s] (~3 years)

int64_t sec_to_ns(double sec) { return std::llround(sec * 1e9); }

/// Index of the ground-truth pose nearest in time to t_ns (the earlier on a tie).
std::size_t nearest_index(const common::Trajectory& gt, int64_t t_ns) {
  const auto after = std::lower_bound(
      gt.begin(), gt.end(), t_ns,
      [](const common::StampedPose& pose, int64_t t) { return pose.stamp.ns < t; });
  if (after == gt.begin()) return 0;
  if (after == gt.end()) return gt.size() - 1;
  const auto before = after - 1;
  const bool before_nearer = t_ns - before->stamp.ns <= after->stamp.ns - t_ns;
  return static_cast<std::size_t>((before_nearer ? before : after) - gt.begin());
}

/// Keeps t_est + offset inside int64 nanoseconds for any stamp a reader accepts.
void check_association_times(double max_diff_s, double offset_s) {
  if (!(max_diff_s >= 0.0 && max_diff_s <= kMaxAssociationTimeS)) {
    throw common::InputError(
        fmt::format("max diff must be in [0, {}] s, got {}", kMaxAssociationTimeS, max_diff_s));
  }
  if (!(std::abs(offset_s) <= kMaxAssociationTimeS)) {
    throw common::InputError(
        fmt::format("time offset must be within +-{} s, got {}", kMaxAssociationTimeS, offset_s));
  }
}

void validate(const MetricsConfig& config) {
  check_association_times(config.max_diff_s, config.offset_s);
  if (!std::isfinite(config.rpe_delta) || config.rpe_delta <= 0.0) {
    throw common::InputError(fmt::format("RPE delta must be > 0, got {}", config.rpe_delta));
  }
  if (config.rpe_unit == DeltaUnit::kFrames && config.rpe_delta != std::floor(config.rpe_delta)) {
    throw common::InputError(
        fmt::format("RPE delta in frames must be an integer, got {}", config.rpe_delta));
  }
  if (!(config.rpe_rel_tolerance >= 0.0)) {
    throw common::InputError("RPE relative tolerance must be >= 0");
  }
  const std::size_t needed = min_matched_poses(config.alignment);
  if (config.n_to_align != 0 && config.n_to_align < needed) {
    throw common::InputError(fmt::format("n_to_align = {} is too few for {} alignment (needs {})",
                                         config.n_to_align, to_string(config.alignment), needed));
  }
}

void require_enough_matches(std::size_t matched, const common::Trajectory& gt,
                            const common::Trajectory& est, const MetricsConfig& config) {
  const std::size_t needed = min_matched_poses(config.alignment);
  if (matched >= needed) return;
  throw common::InputError(fmt::format(
      "only {} of {} estimated poses matched one of {} ground-truth poses within max diff {} s "
      "at time offset {} s; {} alignment needs at least {}: check the time offset between the "
      "trajectories or raise the max diff",
      matched, est.size(), gt.size(), config.max_diff_s, config.offset_s,
      to_string(config.alignment), needed));
}

Eigen::Matrix3Xd positions_m(const common::Trajectory& trajectory, std::size_t count) {
  Eigen::Matrix3Xd p(3, static_cast<Eigen::Index>(count));
  for (std::size_t k = 0; k < count; ++k) {
    p.col(static_cast<Eigen::Index>(k)) = trajectory[k].T_world_body.translation();
  }
  return p;
}

/// Distance along the ground truth at each pose, in `unit` (frames: the index).
std::vector<double> distance_along(const common::Trajectory& gt, DeltaUnit unit) {
  std::vector<double> d(gt.size(), 0.0);
  for (std::size_t k = 1; k < gt.size(); ++k) {
    switch (unit) {
      case DeltaUnit::kFrames:
        d[k] = static_cast<double>(k);
        break;
      case DeltaUnit::kMeters:
        d[k] = d[k - 1] +
               (gt[k].T_world_body.translation() - gt[k - 1].T_world_body.translation()).norm();
        break;
      case DeltaUnit::kSeconds:
        d[k] = static_cast<double>(gt[k].stamp.ns - gt.front().stamp.ns) / 1e9;  // exact ns
        break;
    }
  }
  return d;
}

std::vector<PosePair> consecutive_pairs(const std::vector<double>& d, double delta) {
  std::vector<PosePair> pairs;
  for (std::size_t i = 0; i < d.size();) {
    const auto j =
        std::lower_bound(d.begin() + static_cast<std::ptrdiff_t>(i) + 1, d.end(), d[i] + delta);
    if (j == d.end()) break;
    pairs.push_back({i, static_cast<std::size_t>(j - d.begin())});
    i = pairs.back().j;
  }
  return pairs;
}

std::vector<PosePair> all_pairs_within(const std::vector<double>& d, double delta,
                                       double tolerance) {
  std::vector<PosePair> pairs;
  for (std::size_t i = 0; i + 1 < d.size(); ++i) {
    const auto first = d.begin() + static_cast<std::ptrdiff_t>(i) + 1;
    auto j = std::lower_bound(first, d.end(), d[i] + delta);
    const auto miss = [&](auto it) { return std::abs(*it - d[i] - delta); };
    if (j == d.end() || (j != first && miss(j - 1) <= miss(j))) --j;
    if (miss(j) <= tolerance) pairs.push_back({i, static_cast<std::size_t>(j - d.begin())});
  }
  return pairs;
}

std::size_t aligned_count(const MetricsConfig& config, std::size_t matched) {
  if (config.alignment == Alignment::kNone) return 0;
  return config.n_to_align == 0 ? matched : std::min(config.n_to_align, matched);
}

void fill_ate(const common::Trajectory& gt, const common::Trajectory& est_aligned,
              TrajectoryMetrics& metrics) {
  PoseErrors ape = absolute_pose_errors(gt, est_aligned);
  metrics.ate_trans_m = compute_stats(std::move(ape.trans_m));
  metrics.ate_rot_deg = compute_stats(std::move(ape.rot_deg));
}

void fill_rpe(const common::Trajectory& gt, const common::Trajectory& est_aligned,
              const MetricsConfig& config, TrajectoryMetrics& metrics) {
  metrics.rpe_delta = config.rpe_delta;
  metrics.rpe_unit = config.rpe_unit;
  metrics.rpe_all_pairs = config.rpe_all_pairs;
  const std::vector<PosePair> pairs = rpe_pairs(gt, config.rpe_delta, config.rpe_unit,
                                                config.rpe_all_pairs, config.rpe_rel_tolerance);
  PoseErrors rpe = relative_pose_errors(gt, est_aligned, pairs);
  metrics.rpe_trans_m = compute_stats(std::move(rpe.trans_m));
  metrics.rpe_rot_deg = compute_stats(std::move(rpe.rot_deg));
}

}  // namespace

std::string_view to_string(Alignment alignment) {
  switch (alignment) {
    case Alignment::kSe3:
      return "se3";
    case Alignment::kSim3:
      return "sim3";
    case Alignment::kNone:
      return "none";
  }
  return "?";
}

std::string_view to_string(DeltaUnit unit) {
  switch (unit) {
    case DeltaUnit::kFrames:
      return "frames";
    case DeltaUnit::kMeters:
      return "m";
    case DeltaUnit::kSeconds:
      return "s";
  }
  return "?";
}

std::vector<MatchedPair> associate(const common::Trajectory& gt, const common::Trajectory& est,
                                   double max_diff_s, double offset_s) {
  check_association_times(max_diff_s, offset_s);
  std::vector<MatchedPair> pairs;
  if (gt.empty()) return pairs;
  const int64_t offset_ns = sec_to_ns(offset_s);
  const int64_t max_diff_ns = sec_to_ns(max_diff_s);
  const auto diff_ns = [&](const MatchedPair& pair) {
    return std::abs(gt[pair.gt_index].stamp.ns - (est[pair.est_index].stamp.ns + offset_ns));
  };
  for (std::size_t est_index = 0; est_index < est.size(); ++est_index) {
    const MatchedPair pair{nearest_index(gt, est[est_index].stamp.ns + offset_ns), est_index};
    if (diff_ns(pair) > max_diff_ns) continue;
    // Nearest indices increase with time, so a ground-truth pose claimed twice is claimed by
    // consecutive estimated poses: keep the nearer.
    if (!pairs.empty() && pairs.back().gt_index == pair.gt_index) {
      if (diff_ns(pair) < diff_ns(pairs.back())) pairs.back() = pair;
      continue;
    }
    pairs.push_back(pair);
  }
  return pairs;
}

MatchedTrajectories select_matched(const common::Trajectory& gt, const common::Trajectory& est,
                                   const std::vector<MatchedPair>& pairs) {
  MatchedTrajectories matched;
  matched.gt.reserve(pairs.size());
  matched.est.reserve(pairs.size());
  for (const MatchedPair& pair : pairs) {
    matched.gt.push_back(gt[pair.gt_index]);
    matched.est.push_back(est[pair.est_index]);
  }
  return matched;
}

std::size_t min_matched_poses(Alignment alignment) {
  return alignment == Alignment::kNone ? 1 : kMinPosesForAlignment;
}

SimilarityTransform align(const common::Trajectory& gt, const common::Trajectory& est,
                          Alignment alignment, std::size_t n_to_align) {
  SimilarityTransform S_gt_est;
  if (alignment == Alignment::kNone) return S_gt_est;
  const std::size_t n = n_to_align == 0 ? est.size() : std::min(n_to_align, est.size());
  const bool with_scale = alignment == Alignment::kSim3;
  const Eigen::Matrix4d T = Eigen::umeyama(positions_m(est, n), positions_m(gt, n), with_scale);
  const Eigen::Matrix3d sR = T.topLeftCorner<3, 3>();
  S_gt_est.scale = with_scale ? std::cbrt(sR.determinant()) : 1.0;
  if (!std::isfinite(S_gt_est.scale) || S_gt_est.scale < kMinSim3Scale) {
    throw common::InputError(fmt::format(
        "sim3 alignment is degenerate (scale {}): the positions do not spread", S_gt_est.scale));
  }
  S_gt_est.R_gt_est = sR / S_gt_est.scale;
  S_gt_est.t_gt_est_m = T.topRightCorner<3, 1>();
  return S_gt_est;
}

common::Trajectory apply_alignment(const SimilarityTransform& S_gt_est,
                                   const common::Trajectory& est) {
  common::Trajectory aligned = est;
  for (common::StampedPose& pose : aligned) {
    const Eigen::Vector3d p_gt =
        S_gt_est.scale * (S_gt_est.R_gt_est * pose.T_world_body.translation()) +
        S_gt_est.t_gt_est_m;
    pose.T_world_body = common::make_pose(S_gt_est.R_gt_est * pose.T_world_body.linear(), p_gt);
  }
  return aligned;
}

ErrorStats compute_stats(std::vector<double> errors) {
  ErrorStats stats;
  stats.count = errors.size();
  if (errors.empty()) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    stats.rmse = stats.mean = stats.median = stats.stddev = stats.min = stats.max = nan;
    return stats;
  }
  const double n = static_cast<double>(errors.size());
  std::sort(errors.begin(), errors.end());
  const std::size_t mid = errors.size() / 2;
  stats.median = errors.size() % 2 == 1 ? errors[mid] : 0.5 * (errors[mid - 1] + errors[mid]);
  stats.min = errors.front();
  stats.max = errors.back();
  stats.mean = std::accumulate(errors.begin(), errors.end(), 0.0) / n;
  double sum_sq = 0.0;
  double sum_dev_sq = 0.0;
  for (const double e : errors) {
    sum_sq += e * e;
    sum_dev_sq += (e - stats.mean) * (e - stats.mean);
  }
  stats.rmse = std::sqrt(sum_sq / n);
  stats.stddev = std::sqrt(sum_dev_sq / n);
  return stats;
}

PoseErrors absolute_pose_errors(const common::Trajectory& gt, const common::Trajectory& est) {
  PoseErrors errors;
  for (std::size_t k = 0; k < std::min(gt.size(), est.size()); ++k) {
    const Eigen::Isometry3d& T_gt = gt[k].T_world_body;
    const Eigen::Isometry3d& T_est = est[k].T_world_body;
    errors.trans_m.push_back((T_est.translation() - T_gt.translation()).norm());
    const Eigen::Matrix3d R_gt_est = T_gt.linear().transpose() * T_est.linear();
    errors.rot_deg.push_back(common::rotation_angle(R_gt_est) * kRadToDeg);
  }
  return errors;
}

std::vector<PosePair> rpe_pairs(const common::Trajectory& gt, double delta, DeltaUnit unit,
                                bool all_pairs, double rel_tolerance) {
  const std::vector<double> d = distance_along(gt, unit);
  if (!all_pairs) return consecutive_pairs(d, delta);
  // Frames are exact (evo: j = i + delta); path and time accept evo's relative tolerance.
  const double tolerance = unit == DeltaUnit::kFrames ? 0.0 : rel_tolerance * delta;
  return all_pairs_within(d, delta, tolerance);
}

PoseErrors relative_pose_errors(const common::Trajectory& gt, const common::Trajectory& est,
                                const std::vector<PosePair>& pairs) {
  PoseErrors errors;
  for (const PosePair& pair : pairs) {
    const Eigen::Isometry3d Q_i_j = gt[pair.i].T_world_body.inverse() * gt[pair.j].T_world_body;
    const Eigen::Isometry3d P_i_j = est[pair.i].T_world_body.inverse() * est[pair.j].T_world_body;
    const Eigen::Isometry3d E = Q_i_j.inverse() * P_i_j;
    errors.trans_m.push_back(E.translation().norm());
    errors.rot_deg.push_back(common::rotation_angle(E.linear()) * kRadToDeg);
  }
  return errors;
}

double path_length_m(const common::Trajectory& trajectory) {
  double length_m = 0.0;
  for (std::size_t k = 1; k < trajectory.size(); ++k) {
    length_m +=
        (trajectory[k].T_world_body.translation() - trajectory[k - 1].T_world_body.translation())
            .norm();
  }
  return length_m;
}

double spread_off_line_m(const common::Trajectory& trajectory, std::size_t count) {
  const std::size_t n = count == 0 ? trajectory.size() : std::min(count, trajectory.size());
  if (n == 0) return 0.0;
  const Eigen::Matrix3Xd p = positions_m(trajectory, n);
  const Eigen::Matrix3Xd centered = p.colwise() - p.rowwise().mean();
  const Eigen::Matrix3d covariance = centered * centered.transpose() / static_cast<double>(n);
  const Eigen::Vector3d eigenvalues =
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(covariance, Eigen::EigenvaluesOnly)
          .eigenvalues();  // ascending
  return std::sqrt(std::max(0.0, eigenvalues(0) + eigenvalues(1)));
}

std::string alignment_warning(const TrajectoryMetrics& m) {
  constexpr double kMinSpreadPerAte = 10.0;  // roll about the line good to ~ ATE / spread rad
  if (m.alignment == Alignment::kNone || !std::isfinite(m.ate_trans_m.rmse)) return {};
  if (m.alignment_spread_m >= kMinSpreadPerAte * m.ate_trans_m.rmse) return {};
  return fmt::format(
      "the ground truth the alignment used lies within {:.3f} m (RMS) of a line, under 10x the "
      "translation ATE ({:.3f} m): the alignment's rotation about that line is not determined, so "
      "the rotation ATE ({:.2f} deg) means little (a longer run, or one that turns)",
      m.alignment_spread_m, m.ate_trans_m.rmse, m.ate_rot_deg.rmse);
}

TrajectoryMetrics evaluate_trajectory(const common::Trajectory& gt, const common::Trajectory& est,
                                      const MetricsConfig& config) {
  validate(config);
  const std::vector<MatchedPair> matches = associate(gt, est, config.max_diff_s, config.offset_s);
  require_enough_matches(matches.size(), gt, est, config);
  const MatchedTrajectories matched = select_matched(gt, est, matches);

  TrajectoryMetrics metrics;
  metrics.poses_gt = gt.size();
  metrics.poses_est = est.size();
  metrics.poses_matched = matched.gt.size();
  metrics.alignment = config.alignment;
  metrics.poses_aligned = aligned_count(config, metrics.poses_matched);
  metrics.S_gt_est = align(matched.gt, matched.est, config.alignment, config.n_to_align);
  const common::Trajectory est_aligned = apply_alignment(metrics.S_gt_est, matched.est);
  fill_ate(matched.gt, est_aligned, metrics);
  fill_rpe(matched.gt, est_aligned, config, metrics);
  metrics.path_length_m = path_length_m(matched.gt);
  if (config.alignment != Alignment::kNone) {
    metrics.alignment_spread_m = spread_off_line_m(matched.gt, metrics.poses_aligned);
  }
  return metrics;
}

}  // namespace qlio::dataset
