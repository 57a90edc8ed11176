#include "coprocessor/budget_select.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <random>
#include <set>

#include "protocol/codec.hpp"

namespace qlio::coprocessor {
namespace {

using Row = Eigen::Matrix<double, 6, 1>;
using Matrix6 = Eigen::Matrix<double, 6, 6>;

/// Candidates on planes around the sensor: buckets by normal, rows from pose_jacobian.
struct Candidates {
  std::vector<RqBucket> buckets;
  std::vector<Row> rows;
};

Candidates random_candidates(int n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> coord(-30.0, 30.0);
  std::uniform_int_distribution<int> axis(0, 2);
  std::normal_distribution<double> tilt(0.0, 0.1);
  Candidates c;
  c.buckets.resize(6);
  for (uint32_t b = 0; b < 6; ++b) c.buckets[b].key = 11 * b + 3;
  for (int i = 0; i < n; ++i) {
    const int a = axis(rng);
    Eigen::Vector3d normal(tilt(rng), tilt(rng), tilt(rng));
    normal[a] += 1.0;
    normal.normalize();
    const Eigen::Vector3d q(coord(rng), coord(rng), coord(rng) / 5.0);
    c.rows.push_back(pose_jacobian(normal, q));
    c.buckets[2 * a + (q.x() > 0 ? 1 : 0)].members.push_back(static_cast<uint32_t>(i));
  }
  return c;
}

/// The encoded MEASUREMENTS message of the selection (the codec, not the selector's count).
std::size_t encoded_bytes(const std::vector<RqBucket>& buckets,
                          const protocol::QuantizerParams& params) {
  protocol::Measurements m;
  for (const auto& b : buckets) {
    protocol::MeasurementGroup g;
    g.key = b.key;
    g.members.resize(b.members.size());
    m.groups.push_back(g);
  }
  return protocol::encode(protocol::make_message(m, 0, 1), params).size();
}

/// log det of the information the prior and the picked rows give (units of point_sigma^2).
double log_det_information(const std::vector<uint32_t>& picked, const std::vector<Row>& rows,
                           const BudgetSelectConfig& config) {
  Matrix6 information = Matrix6::Zero();
  const double t = config.point_sigma_m / config.prior_sigma_m;
  const double r = config.point_sigma_m / config.prior_sigma_rad;
  information.diagonal() << t * t, t * t, t * t, r * r, r * r, r * r;
  for (const uint32_t i : picked) information += rows[i] * rows[i].transpose();
  return std::log(information.determinant());
}

std::vector<uint32_t> all_members(const std::vector<RqBucket>& buckets) {
  std::vector<uint32_t> out;
  for (const auto& b : buckets) out.insert(out.end(), b.members.begin(), b.members.end());
  std::sort(out.begin(), out.end());
  return out;
}

TEST(BudgetSelect, PoseJacobianIsTheResidualsDerivative) {
  // r(t, theta) = u . (Exp(theta) q + t) + d, differentiated numerically at zero.
  const Eigen::Vector3d u = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  const Eigen::Vector3d q(12.0, -4.0, 2.5);
  const Row row = pose_jacobian(u, q);
  const double h = 1e-6;
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(row[k], u[k], 1e-12);
    Eigen::Vector3d theta = Eigen::Vector3d::Zero();
    theta[k] = h;
    const Eigen::Matrix3d R = Eigen::AngleAxisd(h, theta.normalized()).toRotationMatrix();
    EXPECT_NEAR(row[3 + k], (u.dot(R * q) - u.dot(q)) / h, 1e-5);
  }
}

TEST(BudgetSelect, NoCapOrEverythingFittingLeavesTheBucketsAlone) {
  const Candidates c = random_candidates(40, 1);
  const protocol::QuantizerParams params;
  const auto uncapped = select_to_budget(c.buckets, c.rows, params, {});
  ASSERT_EQ(uncapped.size(), c.buckets.size());
  for (std::size_t b = 0; b < c.buckets.size(); ++b) {
    EXPECT_EQ(uncapped[b].members, c.buckets[b].members);
  }
  const std::size_t size = encoded_bytes(c.buckets, params);
  const auto exact = select_to_budget(c.buckets, c.rows, params, {.max_message_bytes = size});
  EXPECT_EQ(all_members(exact), all_members(c.buckets));
}

TEST(BudgetSelect, TheEncodedMessageFillsTheCapWithoutExceedingIt) {
  const Candidates c = random_candidates(2000, 2);
  for (const protocol::QuantizerParams params :
       {protocol::QuantizerParams{}, protocol::QuantizerParams{.l_p = 6, .l_n = 2, .l_z = 1}}) {
    for (const std::size_t cap : {64u, 300u, 1500u, 4000u}) {
      const auto kept = select_to_budget(c.buckets, c.rows, params, {.max_message_bytes = cap});
      const std::size_t bytes = encoded_bytes(kept, params);
      EXPECT_LE(bytes, cap);
      // Within one member (plus a byte of padding) of the cap: the next pick did not fit.
      const std::size_t member_bytes = (params.l_z + 3 * params.l_p + 7) / 8 + 1;
      EXPECT_GT(bytes + member_bytes, cap) << "cap " << cap << " l_p " << params.l_p;
      // A subset of the input, buckets by key, members by index, no empty bucket.
      std::set<uint32_t> keys;
      for (const auto& b : kept) {
        EXPECT_FALSE(b.members.empty());
        EXPECT_TRUE(std::is_sorted(b.members.begin(), b.members.end()));
        const auto in = std::find_if(c.buckets.begin(), c.buckets.end(),
                                     [&](const RqBucket& x) { return x.key == b.key; });
        ASSERT_NE(in, c.buckets.end());
        for (const uint32_t i : b.members) {
          EXPECT_TRUE(std::binary_search(in->members.begin(), in->members.end(), i));
        }
        keys.insert(b.key);
      }
      EXPECT_EQ(keys.size(), kept.size());
      EXPECT_TRUE(std::is_sorted(kept.begin(), kept.end(),
                                 [](const auto& a, const auto& b) { return a.key < b.key; }));
    }
  }
}

TEST(BudgetSelect, PicksWhatAPlainGreedyOnLogDetPicks) {
  // Oracle: at each step, try every remaining candidate and keep the one whose information has
  // the largest log det (no lazy evaluation, no rank-one updates). One bucket, so every pick
  // costs the same and the cap is a pick count.
  const Candidates c = random_candidates(60, 3);
  std::vector<RqBucket> one(1);
  one[0].key = 5;
  one[0].members = all_members(c.buckets);
  const protocol::QuantizerParams params;
  const BudgetSelectConfig config{.max_message_bytes = 18 + (9 + 11 + 12 * 38 + 7) / 8};
  const auto kept = select_to_budget(one, c.rows, params, config);
  ASSERT_EQ(kept.size(), 1u);
  ASSERT_EQ(kept[0].members.size(), 12u);

  std::vector<uint32_t> greedy;
  std::set<uint32_t> left(one[0].members.begin(), one[0].members.end());
  for (int step = 0; step < 12; ++step) {
    uint32_t best = 0;
    double best_value = -1e300;
    for (const uint32_t i : left) {
      auto trial = greedy;
      trial.push_back(i);
      const double value = log_det_information(trial, c.rows, config);
      if (value > best_value) best_value = value, best = i;
    }
    greedy.push_back(best);
    left.erase(best);
  }
  std::sort(greedy.begin(), greedy.end());
  EXPECT_EQ(kept[0].members, greedy);
}

TEST(BudgetSelect, KeepsTheFewPlanesThatAloneObserveADirection) {
  // A corridor along x: 300 points on the floor (normal z) and the walls (normal y), and 3 on the
  // end wall (normal x), the only ones that observe translation along x. A cap for 20
  // measurements keeps the end wall; a random 20 of 303 would miss it four times in five.
  std::vector<Row> rows;
  RqBucket floor{1, {}}, walls{2, {}}, end{3, {}};
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> along(-40.0, 40.0), across(-1.5, 1.5);
  for (uint32_t i = 0; i < 300; ++i) {
    const bool on_floor = i % 2 == 0;
    const Eigen::Vector3d q(along(rng), on_floor ? across(rng) : (i % 4 == 1 ? 1.5 : -1.5),
                            on_floor ? -1.0 : across(rng));
    rows.push_back(
        pose_jacobian(on_floor ? Eigen::Vector3d::UnitZ() : Eigen::Vector3d::UnitY(), q));
    (on_floor ? floor : walls).members.push_back(i);
  }
  for (uint32_t i = 300; i < 303; ++i) {
    rows.push_back(pose_jacobian(Eigen::Vector3d::UnitX(), {40.0, across(rng), across(rng)}));
    end.members.push_back(i);
  }
  const protocol::QuantizerParams params;
  const std::vector<RqBucket> buckets{floor, walls, end};
  const auto kept = select_to_budget(buckets, rows, params,
                                     {.max_message_bytes = 18 + (3 * 12 + 20 * 38 + 40) / 8});
  const auto members = all_members(kept);
  EXPECT_GE(members.size(), 18u);
  EXPECT_LE(members.size(), 20u);
  EXPECT_TRUE(std::any_of(members.begin(), members.end(), [](uint32_t i) { return i >= 300; }));
}

TEST(BudgetSelect, IsDeterministicAndRejectsACapBelowTheFixedPart) {
  const Candidates c = random_candidates(500, 5);
  const protocol::QuantizerParams params;
  const BudgetSelectConfig config{.max_message_bytes = 700};
  const auto a = select_to_budget(c.buckets, c.rows, params, config);
  const auto b = select_to_budget(c.buckets, c.rows, params, config);
  EXPECT_EQ(all_members(a), all_members(b));
  EXPECT_THROW(select_to_budget(c.buckets, c.rows, params, {.max_message_bytes = 17}),
               std::invalid_argument);
}

}  // namespace
}  // namespace qlio::coprocessor
