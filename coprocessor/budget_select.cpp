#include "coprocessor/budget_select.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <queue>
#include <stdexcept>

#include "protocol/codec.hpp"

namespace qlio::coprocessor {
namespace {

using Row = Eigen::Matrix<double, 6, 1>;
using Matrix6 = Eigen::Matrix<double, 6, 6>;

/// A candidate's gain, valid when computed at the current pick count (lazy greedy: gains only
/// shrink as the information grows, so a stale gain is an upper bound).
struct Candidate {
  double gain = 0.0;
  std::size_t picks_seen = 0;
  uint32_t bucket = 0;  ///< into the input buckets
  uint32_t index = 0;   ///< the measurement
  bool operator<(const Candidate& o) const {
    return gain != o.gain ? gain < o.gain : index > o.index;  // ties: the lower index first
  }
};

std::size_t stream_bits(const std::vector<RqBucket>& buckets,
                        const protocol::QuantizerParams& params) {
  std::size_t bits = 0;
  for (const auto& b : buckets) {
    if (!b.members.empty()) bits += protocol::group_bits(b.members.size(), params);
  }
  return bits;
}

/// The bits that adding one member to a group of `members` members costs.
std::size_t added_bits(std::size_t members, const protocol::QuantizerParams& params) {
  return protocol::group_bits(members + 1, params) -
         (members == 0 ? 0 : protocol::group_bits(members, params));
}

Matrix6 prior_covariance(const BudgetSelectConfig& config) {
  Row diag;
  const double t = config.prior_sigma_m / config.point_sigma_m;
  const double r = config.prior_sigma_rad / config.point_sigma_m;
  diag << t * t, t * t, t * t, r * r, r * r, r * r;
  return diag.asDiagonal();
}

}  // namespace

Row pose_jacobian(const Eigen::Vector3d& normal_world, const Eigen::Vector3d& q_world) {
  Row row;
  row << normal_world, q_world.cross(normal_world);
  return row;
}

std::vector<RqBucket> select_to_budget(const std::vector<RqBucket>& buckets,
                                       const std::vector<Row>& rows,
                                       const protocol::QuantizerParams& params,
                                       const BudgetSelectConfig& config) {
  if (config.max_message_bytes == 0) return buckets;
  if (config.max_message_bytes < protocol::kMeasurementsFixedBytes) {
    throw std::invalid_argument(
        "select_to_budget: max_message_bytes below the message's fixed part");
  }
  const std::size_t budget_bits =
      8 * (config.max_message_bytes - protocol::kMeasurementsFixedBytes);
  if (stream_bits(buckets, params) <= budget_bits) return buckets;

  // The covariance is kept in units of point_sigma^2, so a pick adds J J^T.
  Matrix6 P = prior_covariance(config);
  std::priority_queue<Candidate> queue;
  for (uint32_t b = 0; b < buckets.size(); ++b) {
    for (const uint32_t i : buckets[b].members) {
      if (i >= rows.size()) throw std::invalid_argument("select_to_budget: a member has no row");
      queue.push({rows[i].dot(P * rows[i]), 0, b, i});
    }
  }
  std::vector<RqBucket> kept(buckets.size());
  for (uint32_t b = 0; b < buckets.size(); ++b) kept[b].key = buckets[b].key;
  const std::size_t min_member_bits = static_cast<std::size_t>(params.l_z + 3 * params.l_p);
  std::size_t bits = 0, picks = 0;
  while (!queue.empty() && bits + min_member_bits <= budget_bits) {
    Candidate top = queue.top();
    queue.pop();
    if (top.picks_seen != picks) {
      top.gain = rows[top.index].dot(P * rows[top.index]);
      top.picks_seen = picks;
      queue.push(top);
      continue;
    }
    const std::size_t cost = added_bits(kept[top.bucket].members.size(), params);
    if (bits + cost > budget_bits) continue;  // a new group's header does not fit: skip it
    bits += cost;
    ++picks;
    kept[top.bucket].members.push_back(top.index);
    const Row v = P * rows[top.index];
    P -= v * v.transpose() / (1.0 + rows[top.index].dot(v));  // Sherman-Morrison
  }
  std::vector<RqBucket> out;
  for (auto& bucket : kept) {
    if (bucket.members.empty()) continue;
    std::sort(bucket.members.begin(), bucket.members.end());
    out.push_back(std::move(bucket));
  }
  return out;
}

}  // namespace qlio::coprocessor
