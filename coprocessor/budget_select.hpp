#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <vector>

#include "coprocessor/rq_resample.hpp"
#include "protocol/messages.hpp"

namespace qlio::coprocessor {

/// Keeps a MEASUREMENTS message within a byte budget. When the rQ buckets hold more than fits,
/// the measurements are chosen greedily by the information they add about the scan's pose
/// (D-optimal design): each pick is the candidate that most increases log det of the 6x6 pose
/// information, which starts from a prior and gains J J^T / sigma^2 per pick. What is dropped is
/// what the kept measurements already tell the host; a direction only few planes observe keeps
/// them. Deterministic: the same candidates give the same picks.
struct BudgetSelectConfig {
  /// Cap on the whole MEASUREMENTS message, header included [bytes]; 0: no cap.
  std::size_t max_message_bytes = 0;
  double prior_sigma_m = 0.02;    ///< pose prior per translation axis [m]
  double prior_sigma_rad = 1e-3;  ///< pose prior per rotation axis [rad]
  double point_sigma_m = 0.02;    ///< point-to-plane noise the information assumes [m]
};

/// The Jacobian of a point-to-plane residual u . p_world + d with respect to a world-frame
/// perturbation of the LiDAR pose (translation, then rotation about the LiDAR origin):
/// [u; q x u], q = R_world_lidar p_lidar the point's offset from the LiDAR in the world frame.
Eigen::Matrix<double, 6, 1> pose_jacobian(const Eigen::Vector3d& normal_world,
                                          const Eigen::Vector3d& q_world);

/// The buckets' members that fit `config.max_message_bytes` (quantized encoding, `params`' bit
/// widths, exact group headers), chosen by information; rows[i] is measurement i's
/// pose_jacobian. Buckets left empty are dropped; buckets stay sorted by key, members by index.
/// No cap, or everything fits: the buckets unchanged.
std::vector<RqBucket> select_to_budget(const std::vector<RqBucket>& buckets,
                                       const std::vector<Eigen::Matrix<double, 6, 1>>& rows,
                                       const protocol::QuantizerParams& params,
                                       const BudgetSelectConfig& config);

}  // namespace qlio::coprocessor
