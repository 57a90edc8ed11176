#include "coprocessor/plane_association.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <span>

#include "common/geometry.hpp"

namespace qlio::coprocessor {
namespace {

/// Normal equations whose smallest pivot is below this fraction of the largest are treated as
/// singular (collinear points, a plane through the origin). A 0.3 m patch 100 m away is ~1e-6.
constexpr double kMinRelativePivot = 1e-12;
/// FAST-LIO2's gate 1 - 0.9 |r| / sqrt(|p|) > 0.9 is |p| > (0.9 / 0.1)^2 r^2.
constexpr double kResidualGateFactor = 81.0;
/// Points are searched in chunks of this many (in search order): one knn_batch call each, and
/// the unit of work a thread takes.
constexpr int64_t kSearchChunk = 256;

/// Spreads the low 21 bits of v so that two zero bits separate each (for a 63-bit Morton code).
uint64_t spread_bits(uint64_t v) {
  v &= 0x1fffff;
  v = (v | v << 32) & 0x1f00000000ffffull;
  v = (v | v << 16) & 0x1f0000ff0000ffull;
  v = (v | v << 8) & 0x100f00f00f00f00full;
  v = (v | v << 4) & 0x10c30c30c30c30c3ull;
  v = (v | v << 2) & 0x1249249249249249ull;
  return v;
}

/// Indices of the points sorted by the Morton code of their cell (ties keep index order).
std::vector<uint32_t> z_order(const std::vector<Eigen::Vector3f>& points, double cell_m) {
  constexpr int64_t kOffset = int64_t{1} << 20;  // cells are centred on the sensor
  std::vector<std::pair<uint64_t, uint32_t>> keyed(points.size());
  const double inv_cell = cell_m > 0.0 ? 1.0 / cell_m : 1.0;
  for (size_t i = 0; i < points.size(); ++i) {
    uint64_t code = 0;
    for (int axis = 0; axis < 3; ++axis) {
      const double c = std::floor(static_cast<double>(points[i][axis]) * inv_cell);
      const auto cell = static_cast<int64_t>(std::clamp(c, -1e6, 1e6)) + kOffset;
      code |= spread_bits(static_cast<uint64_t>(cell)) << axis;
    }
    keyed[i] = {code, static_cast<uint32_t>(i)};
  }
  std::sort(keyed.begin(), keyed.end());
  std::vector<uint32_t> order(points.size());
  for (size_t i = 0; i < keyed.size(); ++i) order[i] = keyed[i].second;
  return order;
}

}  // namespace

std::optional<Plane> fit_plane(const Neighbors& neighbors, double max_point_distance_m) {
  if (neighbors.count < 3) return std::nullopt;
  // Least squares A n = -1 through the normal equations (A^T A) n = -A^T 1.
  Eigen::Matrix3d AtA = Eigen::Matrix3d::Zero();
  Eigen::Vector3d Atb = Eigen::Vector3d::Zero();
  for (int i = 0; i < neighbors.count; ++i) {
    const Eigen::Vector3d q = neighbors.points[static_cast<size_t>(i)].cast<double>();
    AtA.noalias() += q * q.transpose();
    Atb -= q;
  }
  const Eigen::LDLT<Eigen::Matrix3d> ldlt(AtA);
  if (ldlt.info() != Eigen::Success) return std::nullopt;
  const Eigen::Vector3d pivots = ldlt.vectorD();
  if (!(pivots.minCoeff() > kMinRelativePivot * pivots.maxCoeff())) return std::nullopt;
  const Eigen::Vector3d n = ldlt.solve(Atb);
  const double norm = n.norm();
  if (!std::isfinite(norm) || !(norm > 0.0)) return std::nullopt;
  Plane plane;
  plane.normal = n / norm;
  plane.offset_m = 1.0 / norm;
  for (int i = 0; i < neighbors.count; ++i) {
    const Eigen::Vector3d q = neighbors.points[static_cast<size_t>(i)].cast<double>();
    if (!(std::abs(plane.normal.dot(q) + plane.offset_m) <= max_point_distance_m)) {
      return std::nullopt;
    }
  }
  return plane;
}

bool accept_residual(double residual_m, double range_m) {
  return range_m > kResidualGateFactor * residual_m * residual_m;
}

PlaneAssociator::PlaneAssociator(const AssociationConfig& config) : config_(config) {}

void PlaneAssociator::reset(const std::vector<Eigen::Vector3f>& p_lidar) {
  p_lidar_ = p_lidar;
  const size_t n = p_lidar_.size();
  neighbors_.assign(n, Neighbors{});
  has_neighbors_.assign(n, 0);
  planes_.assign(n, Plane{});
  has_plane_.assign(n, 0);
  residuals_m_.assign(n, 0.0);
  accepted_.assign(n, 0);
  search_order_ = z_order(p_lidar_, config_.search_order_cell_m);
}

std::vector<PlaneMatch> PlaneAssociator::associate(const LocalMap& map,
                                                   const Eigen::Isometry3d& T_world_lidar,
                                                   bool search) {
  const int k = std::clamp(config_.num_neighbors, 1, Neighbors::kMaxNeighbors);
  const Eigen::Matrix3d R = T_world_lidar.linear();
  const Eigen::Vector3d t = T_world_lidar.translation();
  const auto n = static_cast<int64_t>(p_lidar_.size());
  const int threads = std::max(config_.threads, 1);
  // Only the search is worth threads: without it the loop is a transform and a dot product per
  // point, cheaper than waking a team. Every chunk writes only its own points' slots, so the
  // result does not depend on the schedule.
  const bool parallel = threads > 1 && search;
  const int64_t chunks = (n + kSearchChunk - 1) / kSearchChunk;
#pragma omp parallel for num_threads(threads) schedule(dynamic, 1) if (parallel)
  for (int64_t chunk = 0; chunk < chunks; ++chunk) {
    const auto begin = static_cast<size_t>(chunk * kSearchChunk);
    const size_t end = std::min(begin + static_cast<size_t>(kSearchChunk), p_lidar_.size());
    std::array<Eigen::Vector3f, kSearchChunk> q_world;
    std::array<Neighbors, kSearchChunk> found;
    if (search) {
      for (size_t i = begin; i < end; ++i) {
        const Eigen::Vector3d p_lidar = p_lidar_[search_order_[i]].cast<double>();
        q_world[i - begin] = (R * p_lidar + t).cast<float>();
      }
      map.knn_batch(std::span(q_world.data(), end - begin), k,
                    std::span(found.data(), end - begin));
    }
    for (size_t i = begin; i < end; ++i) {
      const size_t s = search_order_[i];
      const Eigen::Vector3d p_lidar = p_lidar_[s].cast<double>();
      const Eigen::Vector3d p_world = R * p_lidar + t;
      if (search) {
        Neighbors& nb = neighbors_[s];
        nb = found[i - begin];
        has_neighbors_[s] = nb.count == k && nb.dist2_m2[static_cast<size_t>(k - 1)] <=
                                                 config_.max_neighbor_dist2_m2;
        has_plane_[s] = 0;
        if (has_neighbors_[s]) {
          if (const std::optional<Plane> plane = fit_plane(nb, config_.plane_threshold_m)) {
            planes_[s] = *plane;
            has_plane_[s] = 1;
          }
        }
      }
      accepted_[s] = 0;
      if (!has_plane_[s]) continue;
      const double r = planes_[s].normal.dot(p_world) + planes_[s].offset_m;
      residuals_m_[s] = r;
      accepted_[s] = accept_residual(r, p_lidar.norm());
    }
  }

  std::vector<PlaneMatch> matches;
  matches.reserve(static_cast<size_t>(std::count(accepted_.begin(), accepted_.end(), 1)));
  for (size_t s = 0; s < p_lidar_.size(); ++s) {
    if (!accepted_[s]) continue;
    PlaneMatch m;
    m.index = static_cast<uint32_t>(s);
    m.p_lidar = p_lidar_[s].cast<double>();
    m.normal_world = planes_[s].normal;
    m.offset_m = planes_[s].offset_m;
    m.residual_m = residuals_m_[s];
    matches.push_back(m);
  }
  return matches;
}

MeasurementRow measurement_row(const PlaneMatch& match, const Eigen::Isometry3d& T_world_body,
                               const Eigen::Isometry3d& T_body_lidar) {
  const Eigen::Vector3d p_body = T_body_lidar * match.p_lidar;
  const Eigen::Matrix3d R = T_world_body.linear();
  const Eigen::Vector3d& u = match.normal_world;
  MeasurementRow row;
  // r = u . (R p_B + p) + d; with R -> R Exp(dtheta): dr = -u^T R [p_B]x dtheta
  //   = (hat(p_B) R^T u)^T dtheta, since hat(p_B)^T = -hat(p_B).
  row.H.head<3>() = u.transpose();
  row.H.tail<3>() = (common::hat(p_body) * R.transpose() * u).transpose();
  row.residual_m = u.dot(R * p_body + T_world_body.translation()) + match.offset_m;
  return row;
}

}  // namespace qlio::coprocessor
