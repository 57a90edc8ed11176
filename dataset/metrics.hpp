#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include "common/geometry.hpp"

// Trajectory accuracy metrics following the conventions of evo (github.com/MichaelGrupp/evo):
// timestamp association, Umeyama alignment of the estimate onto the ground truth, APE (here
// "ATE") and RPE. Pure functions, no I/O. See docs/metrics.md for the definitions.
namespace qlio::dataset {

/// How the estimate is aligned onto the ground truth before the errors are taken.
enum class Alignment {
  kSe3,   ///< rotation + translation (evo -a)
  kSim3,  ///< rotation + translation + scale (evo -as)
  kNone,  ///< as it is (evo's default)
};

/// The unit of the RPE pair distance `delta`.
enum class DeltaUnit {
  kFrames,   ///< matched-pose index distance (evo "f")
  kMeters,   ///< path length along the ground truth (evo "m" with --pairs_from_reference)
  kSeconds,  ///< time along the ground truth (not in evo)
};

std::string_view to_string(Alignment alignment);  ///< "se3", "sim3", "none"
std::string_view to_string(DeltaUnit unit);       ///< "frames", "m", "s"

struct MetricsConfig {
  double max_diff_s = 0.01;  ///< association: max |t_gt - (t_est + offset_s)| [s] (evo default)
  double offset_s = 0.0;     ///< added to the estimate's stamps before association [s]
  Alignment alignment = Alignment::kSe3;
  std::size_t n_to_align = 0;  ///< align on the first N matched poses only; 0 = all of them
  double rpe_delta = 10.0;     ///< RPE pair distance, in rpe_unit (integer for frames)
  DeltaUnit rpe_unit = DeltaUnit::kMeters;
  bool rpe_all_pairs = false;      ///< every pose starts a pair, not only consecutive ones
  double rpe_rel_tolerance = 0.1;  ///< all pairs in m/s: accept |d - delta| <= tol * delta
};

/// Indices of one ground-truth pose and the estimated pose associated with it.
struct MatchedPair {
  std::size_t gt_index = 0;
  std::size_t est_index = 0;
};

/// evo-style association: each estimated pose takes the ground-truth pose nearest in time to
/// t_est + offset_s if within max_diff_s; a ground-truth pose claimed twice keeps the nearer one
/// (the earlier on a tie). Both inputs sorted by stamp; the result increases in both indices.
/// Throws common::InputError unless 0 <= max_diff_s <= 1e8 and |offset_s| <= 1e8.
std::vector<MatchedPair> associate(const common::Trajectory& gt, const common::Trajectory& est,
                                   double max_diff_s = 0.01, double offset_s = 0.0);

/// The two trajectories reduced to their matched poses, in matching order.
struct MatchedTrajectories {
  common::Trajectory gt;
  common::Trajectory est;
};

MatchedTrajectories select_matched(const common::Trajectory& gt, const common::Trajectory& est,
                                   const std::vector<MatchedPair>& pairs);

/// p_gt = scale * R_gt_est * p_est + t_gt_est (evo aligns the estimate onto the reference).
struct SimilarityTransform {
  Eigen::Matrix3d R_gt_est = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t_gt_est_m = Eigen::Vector3d::Zero();
  double scale = 1.0;
};

/// The fewest matched poses each alignment needs (3 for se3/sim3, 1 for none).
std::size_t min_matched_poses(Alignment alignment);

/// Umeyama (Eigen::umeyama) on the positions of the first n_to_align matched poses (0 = all).
/// `gt` and `est` are matched pose for pose. Identity for Alignment::kNone.
SimilarityTransform align(const common::Trajectory& gt, const common::Trajectory& est,
                          Alignment alignment, std::size_t n_to_align = 0);

/// Applies the alignment to every pose: R -> R_gt_est R, p -> scale R_gt_est p + t_gt_est.
common::Trajectory apply_alignment(const SimilarityTransform& S_gt_est,
                                   const common::Trajectory& est);

/// Summary of a list of errors (numpy conventions: median of an even count is the mean of the
/// two middle values, std is the population std). All NaN when count == 0.
struct ErrorStats {
  std::size_t count = 0;
  double rmse = 0.0;
  double mean = 0.0;
  double median = 0.0;
  double stddev = 0.0;
  double min = 0.0;
  double max = 0.0;
};

ErrorStats compute_stats(std::vector<double> errors);

/// Per-pose (APE) or per-pair (RPE) translation [m] and rotation [deg] errors.
struct PoseErrors {
  std::vector<double> trans_m;
  std::vector<double> rot_deg;
};

/// APE: |p_est - p_gt| and the angle of R_gt^-1 R_est, for matched (and aligned) poses.
PoseErrors absolute_pose_errors(const common::Trajectory& gt, const common::Trajectory& est);

/// Index pair (i, j), i < j, of matched poses compared by the RPE.
struct PosePair {
  std::size_t i = 0;
  std::size_t j = 0;
};

/// The RPE pairs `delta` apart along the ground truth (frames, path length [m] or time [s]).
/// Consecutive: pairs chained from pose 0, each j the first pose at least delta after i.
/// All pairs: from every i, the j nearest to delta, kept if within rel_tolerance * delta.
std::vector<PosePair> rpe_pairs(const common::Trajectory& gt, double delta, DeltaUnit unit,
                                bool all_pairs, double rel_tolerance = 0.1);

/// RPE: E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with Q the ground truth and P the estimate;
/// |t_E| [m] and the angle of R_E [deg] for each pair.
PoseErrors relative_pose_errors(const common::Trajectory& gt, const common::Trajectory& est,
                                const std::vector<PosePair>& pairs);

/// Sum of the distances between consecutive positions [m].
double path_length_m(const common::Trajectory& trajectory);

struct TrajectoryMetrics {
  std::size_t poses_gt = 0;
  std::size_t poses_est = 0;
  std::size_t poses_matched = 0;
  std::size_t poses_aligned = 0;  ///< matched poses the alignment was estimated on
  Alignment alignment = Alignment::kSe3;
  SimilarityTransform S_gt_est;  ///< the alignment applied (scale is 1 unless sim3)
  ErrorStats ate_trans_m;        ///< APE translation part [m]
  ErrorStats ate_rot_deg;        ///< APE rotation angle [deg]
  double rpe_delta = 0.0;
  DeltaUnit rpe_unit = DeltaUnit::kMeters;
  bool rpe_all_pairs = false;
  ErrorStats rpe_trans_m;      ///< RPE translation part [m]; count is the number of pairs
  ErrorStats rpe_rot_deg;      ///< RPE rotation angle [deg]
  double path_length_m = 0.0;  ///< along the matched ground-truth poses
  /// RMS distance of the ground-truth positions the alignment used from their best-fit line [m]
  /// (0 without alignment): the alignment's rotation about that line rests on this spread alone.
  double alignment_spread_m = 0.0;
};

/// RMS distance of the first `count` positions (0: all) from their best-fit line [m]: the
/// square root of the two smaller eigenvalues' sum of the positions' covariance.
double spread_off_line_m(const common::Trajectory& trajectory, std::size_t count = 0);

/// A warning when the positions the alignment used lie so near a line (alignment_spread_m below
/// 10 x the translation ATE) that its rotation about the line, and so the rotation ATE, is not
/// determined (a short, straight run); empty otherwise.
std::string alignment_warning(const TrajectoryMetrics& m);

/// The whole pipeline: associate, align, ATE, RPE, path length. Throws common::InputError for
/// a bad config or too few matched poses (see min_matched_poses).
TrajectoryMetrics evaluate_trajectory(const common::Trajectory& gt, const common::Trajectory& est,
                                      const MetricsConfig& config);

}  // namespace qlio::dataset
