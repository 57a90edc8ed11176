#pragma once

#include <Eigen/Geometry>
#include <optional>
#include <vector>

#include "coprocessor/front_end_types.hpp"
#include "coprocessor/local_map.hpp"

namespace qlio::coprocessor {

/// A plane u . p + d = 0 with unit normal u.
struct Plane {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  double offset_m = 0.0;
};

/// Least-squares plane through the points (A n = -1, u = n / |n|, d = 1 / |n|, so d > 0 and
/// u . p + d is the signed distance of p along u); nullopt with fewer than 3 points, when the
/// system is degenerate (collinear points, or a plane through the origin, which this form cannot
/// represent) or when any point is farther than `max_point_distance_m` from the plane.
std::optional<Plane> fit_plane(const Neighbors& neighbors, double max_point_distance_m = 0.1);

struct AssociationConfig {
  int num_neighbors = 5;
  double search_order_cell_m = 1.0;    ///< cell of the Z-order the points are searched in [m]
  double max_neighbor_dist2_m2 = 5.0;  ///< the k-th neighbour must be this close [m^2]
  double plane_threshold_m = 0.1;      ///< every neighbour within this of the fitted plane
  int threads = 1;                     ///< worker threads for the search (1 = this thread)
};

/// FAST-LIO2's residual gate: accept when 1 - 0.9 |r| / sqrt(|p_L|) > 0.9, evaluated as the
/// equivalent |p_L| > 81 r^2 (so the boundary itself is rejected).
bool accept_residual(double residual_m, double range_m);

/// Point-to-plane association of one downsampled scan against the map, re-used across the
/// iterations of one update: the k-NN search runs only when asked (FAST-LIO2 re-searches after
/// converged iterations), the plane fit and residual run every time at the given pose.
class PlaneAssociator {
 public:
  explicit PlaneAssociator(const AssociationConfig& config = {});

  /// Starts a new scan (downsampled points, LiDAR frame at scan end).
  void reset(const std::vector<Eigen::Vector3f>& p_lidar);

  /// Associates every point at pose T_world_lidar; `search` re-runs the k-NN (neighbours valid
  /// when num_neighbors were found and the farthest is within max_neighbor_dist2_m2; points that
  /// fail stay rejected until the next search). Returns the accepted matches (ordered by point
  /// index), identical for any number of threads.
  std::vector<PlaneMatch> associate(const LocalMap& map, const Eigen::Isometry3d& T_world_lidar,
                                    bool search);

  /// The neighbours from the last search, one entry per point (for map insertion); entries keep
  /// whatever the search found, also for points that failed the neighbour test. Empty (count 0)
  /// before the first search after reset().
  const std::vector<Neighbors>& neighbors() const { return neighbors_; }

  const AssociationConfig& config() const { return config_; }

 private:
  AssociationConfig config_;
  std::vector<Eigen::Vector3f> p_lidar_;
  std::vector<Neighbors> neighbors_;
  std::vector<uint8_t> has_neighbors_;  ///< passed the neighbour test in the last search
  // The plane depends only on the neighbours, so it is fitted once per search and kept.
  std::vector<Plane> planes_;
  std::vector<uint8_t> has_plane_;
  // Per-point results of the last associate() (slots, so that threads never share a write).
  std::vector<double> residuals_m_;
  std::vector<uint8_t> accepted_;
  /// The order the points are searched in: along a Z-order curve of their positions, so that
  /// consecutive map queries touch the same cells (the search is bound by memory latency).
  std::vector<uint32_t> search_order_;
};

/// The measurement row of one match (FAST-LIO2 h_share_model): with p_B = T_body_lidar p_L,
/// H = [u^T, (hat(p_B) R^T u)^T], residual r = u . (R p_B + p) + d.
MeasurementRow measurement_row(const PlaneMatch& match, const Eigen::Isometry3d& T_world_body,
                               const Eigen::Isometry3d& T_body_lidar);

}  // namespace qlio::coprocessor
